"""`rotorloc demo --airframe`: the airframe's microphones and encoders drawn within their build
tolerances, a calibration flight first (companion/demo_field.py), then the calibrated flight — which
must publish at the model world's accuracy bound (tests/test_demo_loop.py: 15 cm)."""

from __future__ import annotations

import asyncio
import os

import pytest
from rotorloc.companion.calibration_flight import AIRFRAME, AIRFRAME_GROUPS, field_airframe
from rotorloc.companion.cli import main
from rotorloc.companion.demo import DemoOptions, run_demo
from rotorloc.companion.demo_field import FIELD_ROOM, WORLDS, demo_room, field_problem, fitted_groups
from rotorloc.companion.exit_codes import ExitCode
from rotorloc.sim.demo import DEMO_ROOM, ROOM_3D

_LOAD = os.getloadavg()[0] / (os.cpu_count() or 1)
MAX_LOAD_PER_CORE = 2.5  # beyond it the loop is not real time (test_demo_loop.MAX_LOAD_PER_CORE_3D)


def test_a_calibrated_world_flies_the_room_its_calibration_is_fitted_in():
    assert DemoOptions().world == "airframe" and WORLDS["airframe"] == AIRFRAME
    assert fitted_groups("airframe") == AIRFRAME_GROUPS and fitted_groups("field") is None  # all of them
    assert demo_room(None, "airframe") == DEMO_ROOM and demo_room(None, "nominal") == DEMO_ROOM
    assert demo_room(None, "field") == FIELD_ROOM  # where that world's calibration converges
    assert demo_room(ROOM_3D, "airframe") == ROOM_3D  # as asked
    truth, _, world = field_airframe(FIELD_ROOM, seed=0, kinds=AIRFRAME)
    assert 0.2 < abs(truth.mic_gain_db).max() <= 1.0 and abs(truth.rotor_phase_rad).max() > 0.01
    assert not truth.source_gain_db.any() and not truth.room_scale.any() and not truth.mic_offset_m.any()


def test_the_field_world_in_a_3d_room_is_refused_in_one_line(capsys):
    assert main(["demo", "--field", "--room", ROOM_3D, "--view", "none"]) == ExitCode.USAGE
    err = capsys.readouterr().err
    assert f"--room '{ROOM_3D}': the calibration with every field tolerance free does not converge" in err, err
    assert "--airframe" in err and len(err.strip().splitlines()) == 1
    assert field_problem(ROOM_3D, "airframe") is None and field_problem(FIELD_ROOM, "field") is None


@pytest.mark.field
@pytest.mark.skipif(_LOAD > MAX_LOAD_PER_CORE, reason=f"load {_LOAD:.1f} per core: not real time")
def test_the_airframe_demo_calibrates_first_and_then_estimates_with_it(tmp_path):
    """`--airframe` and a hover: the in-loop fit must converge to the drawn airframe, and the
    calibrated companion, its drift tracked, publish at the model world's bound (15 cm)."""
    opts = DemoOptions(
        duration_s=20.0, flight_script="hover:600", room=FIELD_ROOM, audio="inprocess", view="none", world="airframe"
    )
    opts.record = str(tmp_path / "demo.h5")
    s = asyncio.run(run_demo(opts))
    cal = s["calibration"]
    assert s["room"] == FIELD_ROOM and s["world"] == "airframe, seed 0"
    assert cal["converged"] and cal["chi2_per_dof"] < 1.5, cal
    assert cal["mic_gain_db_max"] < 0.5 and cal["encoder_deg_max"] < 2.0, cal  # at load 27–30: 0.05 dB, 1.6°
    assert "estimator error" not in s["windows_rejected"], s
    assert s["estimates_published"] >= 3 and s["rms_error_xy_m"] < 0.15, s
