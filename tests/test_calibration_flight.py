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


def _window(fc_s: float, yaw_rate_deg_s: float = 0.0, speed_m_s: float = 0.0):
    from rotorloc.companion.windows import Window

    sig, ph = np.zeros((8, 4)), np.zeros((4, 4))
    return Window(fc_s, sig, ph, 0.0, 0.0, fc_s, 0.0, 0.0, math.radians(yaw_rate_deg_s), speed_m_s)


def test_the_fit_takes_windows_from_inside_each_hold_never_at_a_transition():
    """A hover of 8 windows, a turn, a hover whose last window already moves (the drone leaving:
    the hover condition's 5 cm/s is not yet exceeded), the plan stopped (no windows), a hover of
    5: the fit's windows are the holds' middles — never the turn, never a moving window, never a
    window next to one or next to the stop (there what was heard need not be what the telemetry
    says: the truth's own model explains such a window at χ²/dof 20–25, an inner one at ≈ 1)."""
    from rotorloc.companion.calibration_flight import calibration_windows, holds

    period = 0.34
    fc = iter(np.arange(100) * period)
    hover_a = [_window(next(fc)) for _ in range(8)]
    turn = [_window(next(fc), yaw_rate_deg_s=40.0) for _ in range(3)]
    hover_b = [_window(next(fc)) for _ in range(5)] + [_window(next(fc), speed_m_s=0.04)]
    for _ in range(6):
        next(fc)  # the move: the plan stopped, no windows
    hover_c = [_window(next(fc)) for _ in range(5)]
    flown = hover_a + turn + hover_b + hover_c
    found = holds(flown, period)
    assert [len(h) for h in found] == [6, 3, 3]  # each hold without its edges
    assert found[0][0] is hover_a[1] and found[1][-1] is hover_b[3] and found[2][0] is hover_c[1]

    def times(ws: list) -> list[float]:
        return [round(float(w.fc_start_s), 2) for w in ws]

    chosen = calibration_windows(flown, period, 3)
    assert times(chosen) == times([hover_a[4], hover_b[2], hover_c[2]])  # one from the middle of each hold
    six = calibration_windows(flown, period, 6)
    assert [sum(t in times(h) for t in times(six)) for h in found] == [2, 2, 2]
    assert times(calibration_windows(flown, period, 2)) == times([hover_a[4], hover_c[2]])  # spread over the flight


def test_a_window_without_position_telemetry_is_not_still():
    """No LOCAL_POSITION_NED over a window: its motion is unknown, and the fit leaves it out."""
    from rotorloc.companion.calibration_flight import is_still

    assert is_still(_window(1.0)) and not is_still(_window(1.0, speed_m_s=math.nan))
    assert not is_still(_window(1.0, speed_m_s=0.03)) and not is_still(_window(1.0, yaw_rate_deg_s=6.0))


def test_a_window_s_speed_is_the_largest_local_position_ned_reported_over_it():
    """LOCAL_POSITION_NED at 30 Hz; the drone starts to move 0.2 s into a 0.34 s window."""
    from types import SimpleNamespace

    from rotorloc.companion.telemetry import Telemetry

    telem = Telemetry()
    for k in range(40):
        t = 10.0 + k / 30
        v = 0.0 if t < 10.2 else 0.5 * (t - 10.2)  # accelerating at 0.5 m/s²
        telem.on_local_position(SimpleNamespace(time_boot_ms=int(t * 1e3), x=0, y=0, z=-1.2, vx=v, vy=0.0, vz=0))
    assert telem.max_speed(10.0, 10.19) == 0.0
    assert abs(telem.max_speed(10.0, 10.34) - 0.5 * (10.3333 - 10.2)) < 1e-3  # the last sample inside
    assert telem.max_speed(11.5, 11.6) == telem.speed[-1][1]  # after the history: the last sample held
    assert telem.max_speed(5.0, 6.0) is None  # before it (no sample at or before the window): unknown
    assert Telemetry().max_speed(10.0, 10.34) is None
