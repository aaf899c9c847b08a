"""The calibration flight (companion/calibration_flight.py): the script hovers at each spot at three
azimuths and turns between them too fast to be fitted; the field airframe is drawn within the
tolerances and handed to the world as its microphones' gains and encoders' offsets."""

from __future__ import annotations

import math

import numpy as np
from rotorloc.companion.calibration_flight import (
    CALIBRATION_HOVER_S,
    CALIBRATION_SPOTS,
    MAX_YAW_RATE_DEG_S,
    calibration_script,
    field_airframe,
    script_duration_s,
)
from rotorloc.models.physics.calibration import Calibration
from rotorloc.sim.config import load_scene
from rotorloc.sim.demo import PAPER_ROOM
from rotorloc.sim.mock_fc.flight import FlightScript


def test_the_calibration_flight_hovers_at_each_spot_at_three_azimuths():
    script = calibration_script()
    flight = FlightScript(script, room=load_scene(PAPER_ROOM).room)
    times = np.arange(0.0, script_duration_s(script), 0.05)
    poses = [flight.pose(float(t)) for t in times]
    still = [p for p in poses if math.hypot(p.vx_m_s, p.vy_m_s) < 1e-9 and abs(p.yaw_rate_rad_s) < 1e-9]
    spots = {(round(p.x_m, 3), round(p.y_m, 3), round(math.degrees(p.azimuth_rad) % 360)) for p in still}
    want = {(x, y, a) for x, y in CALIBRATION_SPOTS for a in (0, 120, 240)}
    assert want <= spots, sorted(spots)
    assert len(still) * 0.05 >= 0.95 * len(want) * CALIBRATION_HOVER_S  # each hover's windows
    turning = [math.degrees(abs(p.yaw_rate_rad_s)) for p in poses if abs(p.yaw_rate_rad_s) > 1e-9]
    assert np.median(turning) > MAX_YAW_RATE_DEG_S  # the turns are left out of the fit


def test_the_field_airframe_is_drawn_within_the_tolerances_and_reaches_the_world():
    truth, scene, world = field_airframe(PAPER_ROOM, seed=4)
    nominal = Calibration.nominal(load_scene(PAPER_ROOM))
    assert 0.2 < np.abs(truth.mic_gain_db).max() <= 1.0 and np.degrees(np.abs(truth.rotor_phase_rad)).max() <= 5.0
    assert not np.allclose(truth.wall_gamma, nominal.wall_gamma)
    np.testing.assert_allclose(np.abs(world["mic_gains"]), 10 ** (truth.mic_gain_db / 20))
    np.testing.assert_allclose(world["encoder_offset_rad"], truth.rotor_phase_rad)
    assert scene.room.reflection == tuple(truth.wall_gamma)
