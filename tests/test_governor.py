"""The governor and the streamed setpoint clamp: nothing that leaves them breaks a limit."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from rotorloc.sim.constants import HOVER_SHAFT_RATE_RAD_S as OMEGA
from rotorloc.sim.constants import PERIOD_S
from rotorloc.sim.governor import SetpointClamp, govern
from rotorloc.sim.limits import RPM_PER_RAD_S, PhysicalLimits, check_plan
from rotorloc.sim.phase_plan import PhasePlan
from rotorloc.sim.presets import preset

LIMITS = PhysicalLimits()
ANY_FLOAT = st.floats(allow_nan=True, allow_infinity=True, width=64)
WILD_BETA = arrays(
    np.float64,
    (4, 10),
    elements=st.one_of(ANY_FLOAT, st.floats(-200.0, 200.0), st.sampled_from([0.0, 1e308, -1e308, 5e-324])),
)
WILD_PERIOD = st.one_of(
    st.just(PERIOD_S),
    ANY_FLOAT,
    st.floats(1e-3, 100.0),
    st.sampled_from([5e-324, 1e-310, 1e-300, 1e300, 1.7e308, 0.05, 60.0]),
)


@pytest.mark.parametrize("name", ["constant", "slow_sine", "fast_sine", "gradual_frequency", "offset"])
def test_feasible_plan_is_returned_unchanged(name: str) -> None:
    plan = preset(name)
    out, report = govern(plan, LIMITS)
    assert out is plan
    assert not report.changed and report.summary() == "plan is feasible; unchanged"


def test_too_deep_sine_is_scaled_exactly_to_the_thrust_limit() -> None:
    # Slow sine × 20 breaks the ESC slew, the idle speed and the thrust correction, which binds
    # first on the way down, so the largest feasible β_1 solves ½β² = Ω²(1 − 0.98²).
    plan = preset("slow_sine")
    plan.beta = plan.beta * 20.0
    out, report = govern(plan, LIMITS)
    boundary = math.sqrt(2 * OMEGA**2 * (1 - 0.98**2))
    np.testing.assert_allclose(out.beta[:, 0], boundary, rtol=1e-9)
    assert np.count_nonzero(out.beta[:, 1:]) == 0  # shape kept: only the depth changed
    assert {v.code for v in report.violations_before} == {
        "mean_thrust",
        "motor_slew",
        "motor_rpm_low",
    }
    assert report.violations_after == []
    np.testing.assert_allclose(report.rotor_scale, boundary / plan.beta[0, 0], rtol=1e-9)
    assert "rotor 0: scaled by" in report.summary() and "mean_thrust" in report.summary()


def test_only_offending_rotor_is_scaled() -> None:
    beta = preset("gradual_frequency").beta.copy()
    beta[3, 3] *= 8.0  # rotor 3: peak φ̈ 3794 rad/s², above the ESC's 2094
    no_yaw_limit = PhysicalLimits(max_yaw_imbalance_fraction=0.5)
    out, report = govern(PhasePlan(beta), no_yaw_limit)
    np.testing.assert_array_equal(out.beta[:3], beta[:3])
    expected_scale = (20000.0 / RPM_PER_RAD_S) / (8.0 * 474.297)
    assert report.rotor_scale[3] == pytest.approx(expected_scale, rel=1e-4)
    assert report.common_scale == 1.0
    assert check_plan(out, no_yaw_limit) == []


def test_yaw_imbalance_is_fixed_by_a_common_scale() -> None:
    beta = np.zeros((4, 10))
    beta[[0, 3], 0] = 10.0  # clockwise pair only: peak yaw imbalance 0.0713
    limits = PhysicalLimits(max_yaw_imbalance_fraction=0.05)
    out, report = govern(PhasePlan(beta), limits)
    assert report.common_scale < 1.0
    np.testing.assert_array_equal(report.rotor_scale, 1.0)
    yaw = next(v for v in check_plan(PhasePlan(out.beta * 1.001), limits) if v.code == "yaw_balance")
    assert yaw.value == pytest.approx(0.05, rel=2e-3)  # minimal: just inside the limit


def test_nan_rotor_flies_unmodulated_and_the_rest_is_kept() -> None:
    beta = preset("slow_sine").beta.copy()
    beta[2, 4] = np.nan
    offset = np.array([0.0, np.inf, 0.0, 0.0])
    out, report = govern(PhasePlan(beta, offset_rad=offset, period_s=float("nan")), LIMITS)
    np.testing.assert_array_equal(out.beta[2], 0.0)
    np.testing.assert_array_equal(out.beta[[0, 1, 3]], beta[[0, 1, 3]])
    assert out.offset_rad[1] == 0.0 and out.period_s == PERIOD_S
    assert "rotor 2: β has NaN/inf" in report.summary()


def test_excess_harmonics_are_dropped() -> None:
    beta = np.zeros((4, 80))
    beta[:, 0] = 1.0
    beta[:, 70] = np.nan
    out, report = govern(PhasePlan(beta), LIMITS)
    assert out.beta.shape == (4, 64)
    np.testing.assert_array_equal(out.beta[:, 0], 1.0)
    assert "80 harmonics: kept the first 64" in report.summary()


@pytest.mark.parametrize("period", [5e-324, 1e-310, 1e-300, 0.01, 100.0, 1e300, 1.7e308])
def test_extreme_periods_are_replaced_by_the_nominal(period: float) -> None:
    assert {v.code for v in check_plan(PhasePlan(np.ones((4, 10)), period_s=period))} == {"period_range"}
    out, report = govern(PhasePlan(np.ones((4, 10)), period_s=period), LIMITS)
    assert out.period_s == PERIOD_S and check_plan(out, LIMITS) == []
    assert "set to nominal" in report.summary()


def test_rotor_count_mismatch_is_an_error() -> None:
    with pytest.raises(ValueError, match="plan for 3 rotors with limits for 4"):
        govern(PhasePlan(np.zeros((3, 10))), LIMITS)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(beta=WILD_BETA, period=WILD_PERIOD)
def test_governed_plan_never_violates_a_limit(beta: np.ndarray, period: float) -> None:
    out, report = govern(PhasePlan(beta, period_s=period), LIMITS)
    assert check_plan(out, LIMITS) == []
    assert report.violations_after == []
    assert np.all(np.isfinite(out.beta)) and math.isfinite(out.period_s)
    again, second = govern(out, LIMITS)  # idempotent: a governed plan is feasible
    assert again is out and not second.changed


@settings(max_examples=15, deadline=None)
@given(scale=st.floats(1.0, 1e6), k=st.integers(1, 10))
def test_governor_scales_no_more_than_needed(scale: float, k: int) -> None:
    beta = np.zeros((4, 10))
    beta[:, k - 1] = 5.0 * scale
    out, _ = govern(PhasePlan(beta), LIMITS)
    assert check_plan(out, LIMITS) == []
    if scale > 1.0 and check_plan(PhasePlan(beta), LIMITS):
        bigger = PhasePlan(out.beta * (1 + 1e-6))
        assert check_plan(bigger, LIMITS) != []  # 1 ppm deeper would break a limit


# --- streamed setpoints -------------------------------------------------------------------

SETPOINTS = arrays(np.float64, (4,), elements=st.one_of(ANY_FLOAT, st.floats(0.0, 5000.0)))
DTS = st.one_of(ANY_FLOAT, st.floats(1e-5, 0.05))


@settings(max_examples=40, deadline=None)
@given(steps=st.lists(st.tuples(SETPOINTS, DTS), min_size=1, max_size=30))
def test_clamped_setpoints_stay_in_range_and_within_slew(steps) -> None:
    clamp = SetpointClamp(LIMITS)
    low, high = LIMITS.rate_range_rad_s
    slew = LIMITS.max_accel_rad_s2 * RPM_PER_RAD_S  # rpm/s
    previous = clamp.rpm
    for setpoint, dt in steps:
        out = clamp.step(setpoint, dt)
        assert np.all(np.isfinite(out))
        assert np.all(out >= low * RPM_PER_RAD_S) and np.all(out <= high * RPM_PER_RAD_S)
        allowed = slew * dt if (math.isfinite(dt) and dt > 0) else 0.0
        assert np.all(np.abs(out - previous) <= allowed * (1 + 1e-12) + 1e-9)
        previous = out


def test_clamp_ramps_at_the_esc_slew_rate_and_settles_on_the_range_edge() -> None:
    clamp = SetpointClamp(LIMITS)
    hover_rpm = OMEGA * RPM_PER_RAD_S
    first = clamp.step(np.full(4, 1e9), 1e-3)
    np.testing.assert_allclose(first, hover_rpm + 20.0)  # 20 000 rpm/s × 1 ms
    for _ in range(100):
        out = clamp.step(np.array([1e9, np.nan, 0.0, 1500.0]), 1e-2)
    np.testing.assert_allclose(out, [2400.0, hover_rpm + 20.0, 700.0, 1500.0])


def test_clamp_rejects_the_wrong_number_of_rotors() -> None:
    with pytest.raises(ValueError, match=r"one RPM setpoint per rotor, shape \(4,\)"):
        SetpointClamp(LIMITS).step(np.zeros(3), 1e-3)
