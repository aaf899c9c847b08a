"""The shaft angle the mock FC reports is measured (an encoder or integrated DShot eRPM
through the firmware core's tracker), not the simulator's true angle."""

from __future__ import annotations

import math

import numpy as np
import pytest
from rotorloc.sim.mock_fc.angle_sensor import AngleSensorConfig, bdshot_erpm
from rotorloc.sim.mock_fc.clock import WorldClock
from rotorloc.sim.mock_fc.server import MockFcConfig, MockFlightController

OFFSET = (0.3, -0.2, 0.0, 1.0)


def _wrap_pi(a: np.ndarray) -> np.ndarray:
    return np.remainder(np.asarray(a) + math.pi, 2 * math.pi) - math.pi


def _stepped_fc(sensor: AngleSensorConfig) -> tuple[MockFlightController, WorldClock]:
    clock = WorldClock(real_time=False)
    return MockFlightController(MockFcConfig(angle_sensor=sensor), clock), clock


def _phase_message(fc: MockFlightController, clock: WorldClock, dt_s: float):
    clock.advance(dt_s)
    fc.rotors.advance_to(clock.now())
    return fc.build_message("ROTORLOC_ROTOR_PHASE"), fc.rotors.state()


def test_the_reported_angle_is_the_encoder_count_with_its_offset_and_quantization() -> None:
    cpr = 64  # coarse on purpose: one count is 0.098 rad, far above float32 and loop noise
    fc, clock = _stepped_fc(AngleSensorConfig(counts_per_rev=cpr, zero_offset_rad=OFFSET))
    for _ in range(6):
        msg, state = _phase_message(fc, clock, 0.137)
        counts = np.floor((state.angle_rad + OFFSET) / (2 * math.pi) * cpr)
        expected = np.remainder(counts, cpr) * 2 * math.pi / cpr
        assert np.allclose(msg.angle, expected, atol=1e-5)
        error = _wrap_pi(expected - state.angle_rad)  # offset minus up to one count
        assert np.all(error <= np.array(OFFSET) + 1e-9) and np.all(error > np.array(OFFSET) - 2 * math.pi / cpr)
        assert np.allclose(_wrap_pi(np.array(msg.phase) - state.phase_rad - error), 0.0, atol=1e-5)
        assert np.allclose(msg.angular_velocity, state.rate_rad_s, rtol=1e-6)
        assert msg.time_usec == clock.fc_time_us(state.t) and msg.valid == 0b1111


def test_a_message_built_after_a_stall_is_stamped_with_its_latch_not_the_send_time() -> None:
    fc, clock = _stepped_fc(AngleSensorConfig(counts_per_rev=64))
    msg, state = _phase_message(fc, clock, 0.1)
    clock.advance(0.05)  # the control loop did not step: the newest latch is 50 ms old
    late = fc.build_message("ROTORLOC_ROTOR_PHASE")
    assert late.time_usec == msg.time_usec == clock.fc_time_us(state.t)
    assert list(late.angle) == list(msg.angle) and late.valid == 0b1111


def test_bdshot_erpm_is_the_truncated_electrical_period() -> None:
    # 147.445 rad/s, 7 pole pairs: period 6087.7 µs → 6087 = 380 << 4 + 7 → 6080 µs.
    assert bdshot_erpm(np.array([147.445]), 7)[0] == pytest.approx(60e6 / 6080)
    assert bdshot_erpm(np.array([0.0]), 7)[0] == 0.0


def test_a_dshot_only_board_reports_an_angle_with_an_unknown_drifting_constant() -> None:
    fc, clock = _stepped_fc(AngleSensorConfig(kind="erpm"))
    omega = fc.config.limits.shaft_rate_rad_s
    errors, times = [], []
    for _ in range(10):
        msg, state = _phase_message(fc, clock, 0.25)
        errors.append(_wrap_pi(np.array(msg.angle) - state.angle_rad))
        times.append(state.t)
        assert msg.valid == 0b1111
        # eRPM quantized by truncating the period: the rate reads high by up to 1/256.
        excess = (np.array(msg.angular_velocity) - state.rate_rad_s) / omega
        assert np.all(excess > -1e-3) and np.all(excess < 1 / 256 + 1e-3)
    drift = np.polyfit(times, np.unwrap(np.array(errors), axis=0), 1)[0]  # rad/s per rotor
    assert np.all(drift > 0.01) and np.all(drift < omega / 256), drift
    # The constant is where the first latch left it (angle 0), not the true angle.
    assert np.all(np.abs(errors[0]) > 0.01)


def test_the_erpm_integral_runs_while_the_rotor_phase_stream_is_off() -> None:
    """The module integrates every control step: an FC that streamed nothing for 3 s (longer
    than the rotor bank's 2 s history) reports what one that streamed all along reports."""
    streamed, _ = _stepped_fc(AngleSensorConfig(kind="erpm"))
    silent, _ = _stepped_fc(AngleSensorConfig(kind="erpm"))
    for _ in range(150):  # 3 s of 20 ms physics ticks
        for fc in (streamed, silent):
            fc.clock.advance(0.02)
            fc.physics_tick()
        streamed.build_message("ROTORLOC_ROTOR_PHASE")
    a, b = streamed.build_message("ROTORLOC_ROTOR_PHASE"), silent.build_message("ROTORLOC_ROTOR_PHASE")
    assert a.time_usec == b.time_usec
    assert np.allclose(a.angle, b.angle, atol=1e-5) and np.allclose(a.angular_velocity, b.angular_velocity)


def test_the_rotor_bank_steps_the_same_in_one_call_or_many():
    """The bank steps a stretch of world time in bulk: how the stretch is cut into calls
    (a loaded event loop calls less often) changes no step, its shaft rate window included."""
    (bulk, _), (fine, _) = (_stepped_fc(AngleSensorConfig()) for _ in range(2))
    bulk.rotors.advance_to(0.5)
    for t in np.arange(1, 501) * 1e-3:
        fine.rotors.advance_to(float(t))
    a, b = list(bulk.rotors.history), list(fine.rotors.history)
    assert len(a) == len(b) == 500
    for s, u in zip(a, b, strict=True):
        assert s.t == pytest.approx(u.t, abs=1e-12)
        for name in ("angle_rad", "rate_rad_s", "phase_rad", "phase_cmd_rad"):
            np.testing.assert_allclose(getattr(s, name), getattr(u, name), rtol=1e-12, atol=1e-12)
