"""Hard limits of a phase plan and the training penalties (paper §VI-B, §VIII-C)."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import torch
from rotorloc.sim.constants import HOVER_SHAFT_RATE_RAD_S as OMEGA
from rotorloc.sim.constants import PERIOD_S
from rotorloc.sim.limits import (
    RPM_PER_RAD_S,
    PenaltyConfig,
    PhysicalLimits,
    acceleration_penalty,
    check_plan,
    check_waveform,
    mean_thrust_penalty,
    physical_penalty,
    plan_bounds,
    plan_kinematics,
    thrust_kernel,
    thrust_penalty,
    velocity_penalty,
    yaw_penalty,
)
from rotorloc.sim.phase_plan import PhasePlan
from rotorloc.sim.presets import preset
from rotorloc.sim.waveform import SampledModulation

K_OMEGA = 2 * math.pi / PERIOD_S  # rad/s per harmonic index


def plan_with(k: int, beta_k: float, rotors: tuple[int, ...] = (0, 1, 2, 3)) -> PhasePlan:
    beta = np.zeros((4, 10))
    beta[list(rotors), k - 1] = beta_k
    return PhasePlan(beta)


def codes(plan: PhasePlan, limits: PhysicalLimits | None = None) -> set[str]:
    return {v.code for v in check_plan(plan, limits or PhysicalLimits())}


@pytest.mark.parametrize("name", ["constant", "slow_sine", "fast_sine", "gradual_frequency", "offset"])
def test_paper_presets_satisfy_every_default_limit(name: str) -> None:
    # Paper §VIII-D: "All learned, handcrafted, and constant modulations fully satisfied the
    # physical constraints."
    assert check_plan(preset(name)) == []


def test_explicit_waveform_is_checked_like_the_plan_it_samples() -> None:
    # A sampled copy of an infeasible plan breaks the same limits with the same values.
    plan = plan_with(10, 15.0)  # ESC slew only
    sampled = SampledModulation(plan.phase_samples(1024).numpy())
    from_plan, from_samples = check_plan(plan), check_waveform(sampled)
    assert [v.code for v in from_samples] == [v.code for v in from_plan] == ["motor_slew"] * 4
    for a, b in zip(from_plan, from_samples, strict=True):
        # the plan's bound is the true peak of one harmonic; the samples' maximum is below it
        assert b.value <= a.value * (1 + 1e-12) and b.value == pytest.approx(a.value, rel=1e-3)
    assert check_waveform(preset("offset_quadrature")) == []
    broken = SampledModulation(np.where(np.arange(1024) == 5, np.nan, 0.0)[None].repeat(4, 0))
    assert {v.code for v in check_waveform(broken)} == {"non_finite"}


def test_mean_thrust_limit_sits_where_the_hover_correction_reaches_two_percent() -> None:
    # Correction 2 %: Ω_c = 0.98 Ω ⇔ ½β² = Ω²(1 − 0.98²) ⇔ β = 41.50 rad/s.
    boundary = math.sqrt(2 * OMEGA**2 * (1 - 0.98**2))
    assert boundary == pytest.approx(41.50, abs=0.01)
    assert codes(plan_with(1, boundary * 0.999)) == set()
    violations = check_plan(plan_with(1, boundary * 1.001))
    assert {v.code for v in violations} == {"mean_thrust"}
    assert violations[0].value == pytest.approx(1 - math.sqrt(1 - 0.5 * (boundary * 1.001) ** 2 / OMEGA**2))


def test_acceleration_limit_is_the_paper_alpha_max() -> None:
    wide_esc = PhysicalLimits(max_motor_slew_rpm_per_s=1e9)
    at_limit = 4000.0 / (10 * K_OMEGA)  # β_10 with peak φ̈ = 4000 rad/s² (21.7 rad/s)
    assert codes(plan_with(10, at_limit * 0.999), wide_esc) == set()
    assert codes(plan_with(10, at_limit * 1.001), wide_esc) == {"phase_accel"}


def test_esc_slew_limit_binds_before_alpha_max() -> None:
    at_slew = 20000.0 / RPM_PER_RAD_S / (10 * K_OMEGA)  # 20 000 rpm/s = 2094 rad/s²
    assert codes(plan_with(10, at_slew * 0.999)) == set()
    assert codes(plan_with(10, at_slew * 1.001)) == {"motor_slew"}


def test_motor_speed_range_is_checked_on_the_corrected_hover_rate() -> None:
    relaxed = PhysicalLimits(max_hover_correction_fraction=0.5, max_motor_slew_rpm_per_s=1e6, max_motor_rpm=2200.0)
    violations = check_plan(plan_with(1, 120.0), relaxed)  # 147 ± 120 rad/s
    found = {v.code: v for v in violations}
    assert set(found) == {"motor_rpm_high", "motor_rpm_low"}
    hover = math.sqrt(OMEGA**2 - 0.5 * 120.0**2)
    assert found["motor_rpm_high"].value == pytest.approx((hover + 120.0) * RPM_PER_RAD_S, rel=1e-6)
    assert found["motor_rpm_low"].value == pytest.approx((hover - 120.0) * RPM_PER_RAD_S, rel=1e-6)


def test_paper_shaft_rate_limit_on_omega_plus_phi_dot() -> None:
    huge_motor = PhysicalLimits(max_motor_rpm=1e6, max_hover_correction_fraction=1e3)
    assert "shaft_rate" in codes(plan_with(1, 8100.0, rotors=(0,)), huge_motor)
    assert "shaft_rate" not in codes(plan_with(1, 7000.0, rotors=(0,)), huge_motor)


def test_yaw_balance_catches_counter_rotating_pairs_out_of_step() -> None:
    # Rotors 0, 3 clockwise; 1, 2 counter-clockwise. Modulating only the clockwise pair:
    # y = |Ω² − (Ω_c + φ̇)²| / (Ω² + (Ω_c + φ̇)²), largest at φ̇ = −β.
    beta = 10.0
    limits = PhysicalLimits(max_yaw_imbalance_fraction=0.05)
    violations = check_plan(plan_with(1, beta, rotors=(0, 3)), limits)
    assert [v.code for v in violations] == ["yaw_balance"]
    hover = math.sqrt(OMEGA**2 - 0.5 * beta**2)
    low = hover - beta
    true_peak = (OMEGA**2 - low**2) / (OMEGA**2 + low**2)
    assert true_peak == pytest.approx(0.0713, abs=1e-4)
    # The check's bound: Σ s ω² has cosine coefficients (0, −4Ω_cβ, −β²), and Σ ω² is at
    # least 2Ω² + 2(Ω_c − β)²: within β/2Ω_c ≈ 3.4 % above the true peak, never below it.
    bound = (4 * hover * beta + beta**2) / (2 * OMEGA**2 + 2 * low**2)
    assert violations[0].value == pytest.approx(bound, rel=1e-9)
    assert true_peak < bound < true_peak * (1 + beta / hover)
    # The same modulation on all four rotors is balanced at every instant.
    assert codes(plan_with(1, beta)) == set()


@pytest.mark.parametrize(
    ("beta_value", "offset_value", "period", "code"),
    [
        (np.nan, 0.0, PERIOD_S, "non_finite"),
        (np.inf, 0.0, PERIOD_S, "non_finite"),
        (0.0, np.nan, PERIOD_S, "non_finite"),
        (0.0, 0.0, np.nan, "non_finite"),
        (0.0, 0.0, -1.0, "non_finite"),
        (1e308, 0.0, PERIOD_S, "mean_thrust"),
        (-1e200, 0.0, 1e-300, "period_range"),
        (-1e200, 0.0, 0.05, "phase_accel"),
        (1e-300, 0.0, 1e308, "period_range"),
    ],
)
def test_bad_numbers_are_violations_not_exceptions(beta_value, offset_value, period, code) -> None:
    beta = np.zeros((4, 10))
    beta[2, :] = beta_value
    plan = PhasePlan(beta, period_s=period, offset_rad=np.array([0.0, 0.0, offset_value, 0.0]))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        violations = check_plan(plan)
    assert code in {v.code for v in violations}
    assert all(v.reason for v in violations)


def test_feasible_means_feasible_between_grid_points_too() -> None:
    # The grid check passed plans whose φ̈ exceeded α between grid points (by up to
    # 0.083 %). Two harmonics whose peaks fall between the samples of a 2048-point grid: on
    # a fine grid the peak exceeds the limit, so the check must refuse what the grid passes.
    limits = PhysicalLimits(check_grid_samples=2048)
    beta = np.zeros((4, 40))
    beta[:, 38], beta[:, 39] = 1.0, 1.0  # k = 39, 40
    plan = PhasePlan(beta)
    coarse = np.max(np.abs(plan_kinematics(plan, limits).accel_rad_s2))
    fine_limits = PhysicalLimits(check_grid_samples=2048 * 64)
    fine = np.max(np.abs(plan_kinematics(plan, fine_limits).accel_rad_s2))
    assert fine > coarse * (1 + 1e-4)  # the grid misses the peak
    at_grid_limit = PhysicalLimits(max_motor_slew_rpm_per_s=(coarse * 1.00001) * RPM_PER_RAD_S)
    assert "motor_slew" in codes(plan, at_grid_limit)  # the bound sees it
    bound = plan_bounds(plan, limits).accel_rad_s2.max()
    assert bound >= fine and bound == pytest.approx((39 + 40) * K_OMEGA, rel=1e-12)


def test_too_many_harmonics_is_a_violation_before_any_grid_is_built() -> None:
    violations = check_plan(PhasePlan(np.zeros((4, 100_000))))
    assert [(v.code, v.value, v.limit) for v in violations] == [("harmonic_count", 1e5, 64.0)]


def test_rotor_count_mismatch_is_a_violation() -> None:
    violations = check_plan(PhasePlan(np.zeros((3, 10))))
    assert [v.code for v in violations] == ["rotor_count"]
    assert "3 rotors but the limits describe 4" in violations[0].reason


def test_limits_reject_an_envelope_without_the_hover_speed() -> None:
    with pytest.raises(ValueError, match="hover speed 1408.0 rpm must lie strictly inside"):
        PhysicalLimits(min_motor_rpm=1500.0)
    with pytest.raises(ValueError, match="spin .* is unbalanced"):
        PhysicalLimits(spin=(1, 1, 1, -1))
    with pytest.raises(ValueError, match="max_phase_accel_rad_s2 must be a positive finite"):
        PhysicalLimits(max_phase_accel_rad_s2=float("nan"))


def test_limits_round_trip_through_a_dict() -> None:
    limits = PhysicalLimits(max_motor_rpm=2100.0, spin=(1, -1, -1, 1))
    assert PhysicalLimits.from_dict(limits.to_dict()) == limits


# --- soft penalties -----------------------------------------------------------------------


def test_velocity_hinge_sums_the_excess_over_the_grid() -> None:
    # Grid of 4 samples: φ̇ = (B, 0, −B, 0) for β_1 = B. Excess only at t = 0: Ω + B − ω_max.
    beta = torch.zeros(4, 10, dtype=torch.float64)
    beta[0, 0] = 8100.0
    value = velocity_penalty(beta, PhysicalLimits(), grid_samples=4)
    assert value.item() == pytest.approx(OMEGA + 8100.0 - 8000.0, rel=1e-12)


def test_acceleration_hinge_is_zero_inside_and_linear_outside() -> None:
    beta = torch.zeros(4, 10, dtype=torch.float64)
    beta[1, 9] = 4000.0 / (10 * K_OMEGA)  # peak φ̈ exactly α_max
    assert acceleration_penalty(beta).item() == pytest.approx(0.0, abs=1e-9)
    # Grid of 40 samples: φ̈ = −1.5 α_max sin(2π·10 n/40) = ∓1.5 α_max at n ≡ 1, 3 (mod 4):
    # 20 samples each 0.5 α_max over the limit.
    value = acceleration_penalty(1.5 * beta, grid_samples=40)
    assert value.item() == pytest.approx(20 * 0.5 * 4000.0, rel=1e-9)


def test_thrust_kernel_is_a_low_pass_not_flat() -> None:
    g = thrust_kernel(10)
    assert torch.all(g[1:] < g[:-1])
    assert g[0] / g[-1] > 50.0  # a flattened kernel (the authors' unit error) gives ≈ 1
    expected_g1 = np.mean([math.exp(-1 / (2 * s**2)) for s in (1.0, 2.0, 4.0)])
    assert g[0].item() == pytest.approx(expected_g1, rel=1e-12)


def test_thrust_penalty_weights_each_squared_coefficient_by_g() -> None:
    beta = torch.zeros(2, 4, 10, dtype=torch.float64)
    beta[0, 2, 0] = 3.0
    beta[1, 1, 9] = 3.0
    values = thrust_penalty(beta)  # batched: (2,)
    g = thrust_kernel(10)
    torch.testing.assert_close(values, 9.0 * torch.stack([g[0], g[9]]))


def test_physical_penalty_uses_the_paper_weights_and_is_differentiable() -> None:
    beta = torch.zeros(4, 10, dtype=torch.float64)
    beta[0, 0], beta[1, 9] = 8200.0, 40.0
    beta.requires_grad_()
    terms = physical_penalty(beta)
    assert terms.velocity.item() > 0 and terms.acceleration.item() > 0 and terms.thrust.item() > 0
    expected = 0.1 * terms.velocity + 0.1 * terms.acceleration + 1.0 * terms.thrust
    assert terms.total.item() == pytest.approx(expected.item(), rel=1e-12)
    terms.total.backward()
    assert beta.grad[0, 0] > 0 and beta.grad[1, 9] > 0  # descent shrinks the offenders
    assert PenaltyConfig().velocity_weight == 0.1 and PenaltyConfig().thrust_weight == 1.0


def test_presets_have_no_hinge_penalty() -> None:
    for name in ("slow_sine", "fast_sine", "gradual_frequency"):
        terms = physical_penalty(preset(name).beta_tensor())
        assert terms.velocity.item() == 0.0 and terms.acceleration.item() == 0.0, name


def test_mean_thrust_penalty_is_the_excess_mean_square_rate() -> None:
    boundary = math.sqrt(2 * OMEGA**2 * (1 - 0.98**2))  # hover correction exactly 2 %
    inside = torch.from_numpy(plan_with(1, 0.999 * boundary).beta)
    outside = torch.from_numpy(plan_with(1, 1.01 * boundary).beta)
    assert mean_thrust_penalty(inside).item() == 0.0
    expected = 4 * 0.5 * boundary**2 * (1.01**2 - 1)
    assert mean_thrust_penalty(outside).item() == pytest.approx(expected, rel=1e-9)


def test_yaw_penalty_agrees_with_the_hard_yaw_check() -> None:
    limits = PhysicalLimits(max_yaw_imbalance_fraction=0.05)
    pair = plan_with(1, 10.0, rotors=(0, 3))  # peak imbalance 0.0713 (see above)
    assert yaw_penalty(torch.from_numpy(pair.beta), limits).item() > 0
    assert yaw_penalty(torch.from_numpy(plan_with(1, 10.0).beta), limits).item() == 0.0
    beta = torch.from_numpy(pair.beta).requires_grad_()
    before = yaw_penalty(beta, limits)
    before.backward()
    after = yaw_penalty(beta.detach() - 1e-3 * beta.grad / beta.grad.norm(), limits)
    assert after.item() < before.item()  # the gradient points out of the violation


def test_motor_limits_make_the_velocity_and_accel_hinges_tighter() -> None:
    beta = torch.from_numpy(plan_with(1, 120.0).beta)  # 147 ± 120 rad/s: below idle
    assert velocity_penalty(beta).item() == 0.0
    assert velocity_penalty(beta, use_motor_limits=True).item() > 0
    fast = torch.from_numpy(plan_with(10, 15.0).beta)  # φ̈ 2765 rad/s²: ESC slew only
    assert acceleration_penalty(fast).item() == 0.0
    assert acceleration_penalty(fast, use_motor_limits=True).item() > 0
    terms = physical_penalty(beta, config=PenaltyConfig(use_motor_limits=True, mean_thrust_weight=1.0))
    assert terms.mean_thrust.item() > 0 and terms.yaw.item() == 0.0
