"""`rotorloc localize`: a recording of a simulated flight (written in simulated time, so the
result does not depend on this machine's speed) replayed through the companion's localizer.

The bound on the error is the in-the-loop demo's (tests/test_demo_loop.py: 15 cm; the demo
measures ≈ 4 cm at the same ≈ 20 dB): replay must localize as the daemon does in flight.
"""

from __future__ import annotations

import asyncio
import json

import h5py
import numpy as np
import pytest
import torch
from rotorloc.companion import offline
from rotorloc.companion.cli import main
from rotorloc.companion.estimator import load_estimator
from rotorloc.companion.estimator_worker import ThreadEstimator
from rotorloc.companion.recording import RecordingError, load
from rotorloc.companion.simulated_recording import SimulatedFlight, simulate_recording
from rotorloc.sim.config import load_scene

pytestmark = pytest.mark.slow
# a calibration flight in brief: one hover spot, three azimuths, turns between them (refused windows)
FLIGHT = SimulatedFlight(
    flight_script="move:1.8,3.1,1.2:0.5;hover:1.5;yaw:120:0.8;hover:1.5;yaw:240:0.8;hover:600",
    duration_s=6.8,
    plan_start_s=0.6,
)


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    return simulate_recording(tmp_path_factory.mktemp("rec") / "flight.h5", FLIGHT)


def test_the_simulated_recording_holds_the_flight(recording):
    r = load(recording)
    assert r.channels == 8 and r.duration_s == pytest.approx(FLIGHT.duration_s, abs=0.1)
    assert len(r.plans) == 1 and json.loads(r.plans[0])["name"] == "slow_sine"
    assert len(r.timesync) >= 8 and len(r.frames) > 500
    np.testing.assert_allclose(r.truth_pose[-1, :3], [1.8, 3.1, 1.2])


def test_replay_localizes_the_recording_as_the_daemon_would(recording):
    scene = load_scene("reference")
    est = ThreadEstimator(load_estimator("physics", scene), scene.tensors(torch.float64))
    rows, summary = asyncio.run(offline.replay(load(recording), est))
    assert summary["windows"] >= 9, summary
    assert summary["published"] >= 6, summary
    assert summary["aggregated_rms_xy_m"] < 0.15, summary
    assert summary["single_window_rms_xy_m"] < 0.15, summary
    assert all(r["truth_m"] is not None for r in rows)
    # Replayed answers are never late, whatever this machine's speed: no window is tracked
    # because the estimator fell behind (the live daemon's reason to track).
    assert summary["estimates_by_mode"] == {"search": sum(r.get("window_m") is not None for r in rows)}, summary


def test_replay_uses_the_calibration_it_is_given_not_the_one_the_flight_named(recording, tmp_path):
    """The recorded configuration may name a calibration file of the vehicle's (here: one that does
    not exist on this machine); the replay's localizer takes the one `rotorloc localize` is given
    (its capture latency starts the alignment), or none."""
    import shutil

    copy = tmp_path / "named.h5"
    shutil.copy(recording, copy)
    with h5py.File(copy, "a") as f:
        toml = f.attrs["config_toml"]
        f.attrs["config_toml"] = toml.replace("[localizer]", '[localizer]\ncalibration = "/vehicle/only/cal.json"', 1)
    assert offline.config_of(load(copy)).localizer.calibration == "/vehicle/only/cal.json"
    scene = load_scene("reference")
    est = ThreadEstimator(load_estimator("physics", scene), scene.tensors(torch.float64))
    _, summary = asyncio.run(offline.replay(load(copy), est))
    assert summary["published"] >= 6, summary


def test_the_localize_command_writes_windows_and_a_summary(recording, tmp_path, capsys):
    assert main(["localize", str(recording), "--out", str(tmp_path / "loc")]) == 0
    out = capsys.readouterr().out
    assert "published" in out and "RMS xy against the recorded truth" in out
    rows = [json.loads(line) for line in (tmp_path / "loc" / "windows.jsonl").read_text().splitlines()]
    summary = json.loads((tmp_path / "loc" / "summary.json").read_text())
    assert len(rows) == summary["windows"] and summary["published"] >= 6


def test_a_recording_cut_short_is_refused_by_the_command(recording, tmp_path, capsys):
    cut = tmp_path / "cut.h5"
    cut.write_bytes(recording.read_bytes())
    with h5py.File(cut, "a") as f:
        f["audio/samples"].resize(f["audio/samples"].shape[0] - 100, axis=0)
    assert main(["localize", str(cut), "--out", str(tmp_path / "loc")]) == 2
    assert "truncated while writing" in capsys.readouterr().err
    with pytest.raises(RecordingError):
        load(cut)


def test_calibrate_fits_a_recording_and_localize_applies_it(recording, tmp_path, capsys):
    """On the nominal world the calibration must converge to a model that explains the windows
    (χ²/dof ≈ 1), find the microphones as they are, and leave the replay publishing as before.
    (Six windows at one spot determine the walls poorly, and the shaft phases absorb what the
    capture path's alignment leaves: neither is asserted here. With the microphones' positions
    and the room's size free too, they leave the gains to ≈ 0.4–0.7 dB — measured 0.415 with 6
    windows by index over the flight, 0.671 with the 6 inside its holds (calibration_flight.holds):
    a draw, not a bias; the README's flight of several spots is what resolves them.)"""
    cal_path = tmp_path / "cal.json"
    assert main(["calibrate", str(recording), "--out", str(cal_path), "--max-windows", "6"]) == 0
    assert "converged" in capsys.readouterr().out
    from rotorloc.models.physics.calibration import Calibration

    cal = Calibration.load(cal_path)
    assert cal.fit["joint"]["chi2_per_dof"] < 1.3, cal.fit
    assert np.abs(cal.mic_gain_db).max() < 0.8
    out = tmp_path / "loc"
    assert main(["localize", str(recording), "--out", str(out), "--calibration", str(cal_path)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["published"] >= 6 and summary["aggregated_rms_xy_m"] < 0.15, summary
