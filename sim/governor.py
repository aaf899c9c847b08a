"""The governor: whatever plan arrives, what leaves satisfies every hard limit.

`govern(plan, limits)` returns a plan that `sim.limits.check_plan` accepts:

1. a feasible plan is returned as is (the same object, report.changed = False);
2. harmonics beyond `limits.max_harmonics` are dropped, and non-numbers are replaced by
   the nominal: a rotor with a NaN/inf coefficient flies the unmodulated hover (β_r = 0),
   a NaN/inf offset becomes 0, a period that is not a number or outside
   [min_period_s, max_period_s] becomes the nominal T_p;
3. each rotor r is scaled, β_r → s_r β_r, by the largest s_r ∈ [0, 1] that satisfies that
   rotor's own limits (rate, motor range, acceleration, slew, thrust correction) —
   scaling keeps the waveform's shape and timing and only lowers its depth;
4. if the coupled yaw-balance limit still fails, all rotors are scaled by a common
   c ∈ [0, 1], again the largest that satisfies it.

s = 0 (no modulation) is feasible for any valid `PhysicalLimits`, so a feasible scale
always exists; the search is a bisection whose lower end is always feasible, so the
output is feasible by construction, not by tolerance. Enormous coefficients are first
normalised by their largest magnitude so that no intermediate overflows.

`SetpointClamp` is the streamed counterpart for per-sample RPM setpoints: range clip and
slew limit, per rotor.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from rotorloc.sim.constants import PERIOD_S
from rotorloc.sim.limits import (
    RPM_PER_RAD_S,
    LimitViolation,
    PhysicalLimits,
    check_plan,
    plan_bounds,
)
from rotorloc.sim.phase_plan import PhasePlan

ROTOR_LOCAL_CODES = frozenset(
    {"shaft_rate", "motor_rpm_low", "motor_rpm_high", "phase_accel", "motor_slew", "mean_thrust"}
)


@dataclass(frozen=True)
class GovernorConfig:
    bisection_steps: int = 60  # each halves the scale interval: 2⁻⁶⁰ relative resolution
    rounding_retries: int = 8
    rounding_shrink_fraction: float = 1e-9


@dataclass(eq=False)
class GovernorReport:
    """What the governor changed and why."""

    changed: bool
    violations_before: list[LimitViolation]
    violations_after: list[LimitViolation]
    rotor_scale: np.ndarray  # (R,) s_r applied to each rotor (1 = untouched)
    common_scale: float = 1.0  # c applied to all rotors for yaw balance
    actions: list[str] = field(default_factory=list)

    def summary(self) -> str:
        if not self.changed:
            return "plan is feasible; unchanged"
        return "; ".join(self.actions)


class _ScaledRotors:
    """The continuous-time bounds of rows λ_r·u_r, for fast feasibility tests.

    For amplitude λ the flown rate lies in Ω_c(λ) ± λ B1(u) with Ω_c(λ) = √(Ω² − λ² m_u),
    m_u = ½Σu², and |φ̈| ≤ λ B2(u) (the bounds of `sim.limits.plan_bounds`, linear in λ);
    the yaw bound is `plan_bounds`' own. These mirror `check_plan`; its verdict on the final
    plan is what counts.
    """

    def __init__(self, work: PhasePlan, directions: np.ndarray, limits: PhysicalLimits) -> None:
        k = np.arange(1, directions.shape[1] + 1)
        self.work, self.directions, self.limits = work, directions, limits
        self.rate_bound = np.abs(directions).sum(axis=1)  # (R,) B1
        self.accel_bound = (np.abs(directions) * (2 * math.pi * k / work.period_s)).sum(axis=1)
        self.mean_square = 0.5 * np.sum(directions**2, axis=1)  # (R,)

    def hover(self, amplitude: np.ndarray) -> np.ndarray | None:
        """Ω_c (R,) for amplitudes (R,), None if no thrust correction exists or it is too big."""
        lim = self.limits
        omega = lim.shaft_rate_rad_s
        remaining = omega**2 - amplitude**2 * self.mean_square
        if np.any(remaining <= 0):
            return None
        hover = np.sqrt(remaining)
        if np.any(np.abs(hover - omega) / omega > lim.max_hover_correction_fraction):
            return None
        return hover

    def rotor_ok(self, amplitude: np.ndarray) -> bool:
        """Every rotor-local limit holds (acceleration, slew, speed range, thrust correction)."""
        if np.any(amplitude * self.accel_bound > self.limits.max_accel_rad_s2):
            return False
        hover = self.hover(amplitude)
        if hover is None:
            return False
        low, high = self.limits.rate_range_rad_s
        swing = amplitude * self.rate_bound
        return bool(np.all(hover + swing <= high) and np.all(hover - swing >= low))

    def yaw_ok(self, amplitude: np.ndarray) -> bool:
        """The coupled yaw-balance limit holds (and a thrust correction exists)."""
        if self.hover(amplitude) is None:
            return False
        trial = dataclasses.replace(self.work, beta=amplitude[:, None] * self.directions)
        yaw = float(plan_bounds(trial, self.limits).yaw_imbalance[0])
        return yaw <= self.limits.max_yaw_imbalance_fraction


def _largest_feasible_scale(feasible: Callable[[float], bool], magnitude_hi: float, steps: int) -> float:
    """Largest λ in [0, magnitude_hi] with feasible(λ), given feasible(0); bisection."""
    if feasible(magnitude_hi):
        return magnitude_hi
    lo, hi = 0.0, magnitude_hi
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        if feasible(mid):
            lo = mid
        else:
            hi = mid
    return lo


def _rms_bound(direction: np.ndarray, period_s: float, limits: PhysicalLimits) -> float:
    """An amplitude λ above which λ·direction must break a limit (peak ≥ RMS)."""
    k = np.arange(1, direction.size + 1)
    rms_accel = math.sqrt(0.5 * float(np.sum((direction * 2 * math.pi * k / period_s) ** 2)))
    rms_rate = math.sqrt(0.5 * float(np.sum(direction**2)))
    low, high = limits.rate_range_rad_s
    bound = math.inf
    if rms_accel > 0:
        bound = min(bound, limits.max_accel_rad_s2 / rms_accel)
    if rms_rate > 0:
        bound = min(bound, (high - low) / rms_rate)
    return bound


def govern(
    plan: PhasePlan, limits: PhysicalLimits | None = None, config: GovernorConfig | None = None
) -> tuple[PhasePlan, GovernorReport]:
    """A plan satisfying every hard limit, changed as little as scaling allows (see module doc)."""
    limits = limits or PhysicalLimits()
    config = config or GovernorConfig()
    if plan.n_rotors != len(limits.spin):
        raise ValueError(
            f"cannot govern a plan for {plan.n_rotors} rotors with limits for {len(limits.spin)} "
            f"(limits.spin has one entry per rotor); build the limits for this airframe"
        )
    before = check_plan(plan, limits)
    ones = np.ones(plan.n_rotors)
    if not before:
        return plan, GovernorReport(False, [], [], ones)

    actions: list[str] = []
    beta = plan.beta.copy()
    if plan.n_harmonics > limits.max_harmonics:
        beta = beta[:, : limits.max_harmonics].copy()
        actions.append(f"{plan.n_harmonics} harmonics: kept the first {limits.max_harmonics} (limits.max_harmonics)")
    offset = plan.offset_rad.copy()
    period = plan.period_s
    if not (math.isfinite(period) and limits.min_period_s <= period <= limits.max_period_s):
        actions.append(
            f"period_s {period!r} is not a time in [{limits.min_period_s:g}, "
            f"{limits.max_period_s:g}] s: set to nominal {PERIOD_S:.6g} s"
        )
        period = PERIOD_S
    for r in range(plan.n_rotors):
        if not np.all(np.isfinite(beta[r])):
            beta[r] = 0.0
            actions.append(f"rotor {r}: β has NaN/inf: rotor set to unmodulated hover (β = 0)")
        if not math.isfinite(offset[r]):
            offset[r] = 0.0
            actions.append(f"rotor {r}: offset is NaN/inf: set to 0 rad")
    work = dataclasses.replace(plan, beta=beta, offset_rad=offset, period_s=period)

    scale = ones.copy()
    magnitude = np.max(np.abs(beta), axis=1)  # (R,)
    nonzero = magnitude > 0
    directions = np.zeros_like(beta)
    directions[nonzero] = beta[nonzero] / magnitude[nonzero, None]  # entries in [−1, 1]: no overflow
    rotors = _ScaledRotors(work, directions, limits)
    amplitude = np.zeros(plan.n_rotors)
    local = check_plan(work, limits)
    for r in range(plan.n_rotors):
        if not nonzero[r]:
            continue

        def feasible(a: float, r: int = r) -> bool:
            trial = np.zeros(plan.n_rotors)
            trial[r] = a
            return rotors.rotor_ok(trial)

        hi = min(float(magnitude[r]), _rms_bound(directions[r], period, limits))
        amplitude[r] = _largest_feasible_scale(feasible, hi, config.bisection_steps)
        scale[r] = amplitude[r] / magnitude[r]
        if scale[r] < 1.0:
            codes = sorted({v.code for v in local if v.rotor == r and v.code in ROTOR_LOCAL_CODES})
            actions.append(f"rotor {r}: scaled by {scale[r]:.6g} to satisfy {', '.join(codes)}")

    common = _largest_feasible_scale(lambda c: rotors.yaw_ok(c * amplitude), 1.0, config.bisection_steps)
    if common < 1.0:
        actions.append(f"all rotors: scaled by {common:.6g} to satisfy yaw_balance")
    beta = (common * amplitude)[:, None] * directions

    out = dataclasses.replace(
        work,
        beta=beta,
        limits=limits,
        provenance={
            **plan.provenance,
            "governor": {"rotor_scale": (scale * common).tolist(), "actions": actions},
        },
    )
    after = check_plan(out, limits)
    for _ in range(config.rounding_retries):
        if not after:
            break
        # The fast search and check_plan evaluate the same closed forms in a different
        # order; a last-bit disagreement at the boundary is settled by shrinking a little.
        out = dataclasses.replace(out, beta=out.beta * (1.0 - config.rounding_shrink_fraction))
        after = check_plan(out, limits)
    if after:  # cannot happen for monotone limits; the zero plan is the safe floor
        out = dataclasses.replace(out, beta=np.zeros_like(beta))
        actions.append(f"scaling left {[v.code for v in after]}: all rotors set to unmodulated hover")
        scale, common = np.zeros(plan.n_rotors), 0.0
        after = check_plan(out, limits)
    return out, GovernorReport(True, before, after, scale, common, actions)


class SetpointClamp:
    """Per-sample RPM setpoints → what the motors may be asked for, rotor by rotor.

    Each step: NaN/inf setpoints hold the previous output; the rest are clipped to the
    allowed speed range (motor range ∩ ±ω_max) and moved towards by at most
    slew·dt, slew = min(α_max, ESC slew) in rpm/s. A non-positive or non-finite dt allows
    no motion. The state starts at the nominal hover speed. Plan-level limits (mean thrust,
    yaw balance) are not the clamp's business: they belong to the plan (`govern`).
    """

    def __init__(self, limits: PhysicalLimits | None = None, initial_rpm: np.ndarray | None = None) -> None:
        self.limits = limits or PhysicalLimits()
        low, high = self.limits.rate_range_rad_s
        self.min_rpm, self.max_rpm = low * RPM_PER_RAD_S, high * RPM_PER_RAD_S
        self.max_slew_rpm_per_s = self.limits.max_accel_rad_s2 * RPM_PER_RAD_S
        self.n_rotors = len(self.limits.spin)
        self.reset(initial_rpm)

    def reset(self, rpm: np.ndarray | None = None) -> None:
        """Back to `rpm` (clipped into range; NaN → hover) or to the nominal hover speed."""
        hover = self.limits.shaft_rate_rad_s * RPM_PER_RAD_S
        state = np.full(self.n_rotors, hover)
        if rpm is not None:
            rpm = self._as_rotor_vector(rpm)
            state = np.clip(np.where(np.isfinite(rpm), rpm, hover), self.min_rpm, self.max_rpm)
        self._rpm = state

    @property
    def rpm(self) -> np.ndarray:
        return self._rpm.copy()

    def _as_rotor_vector(self, values: np.ndarray) -> np.ndarray:
        values = np.asarray(values, dtype=np.float64)
        if values.shape != (self.n_rotors,):
            raise ValueError(f"expected one RPM setpoint per rotor, shape ({self.n_rotors},), got {values.shape}")
        return values

    def step(self, rpm_setpoints: np.ndarray, dt_s: float) -> np.ndarray:
        """Next commanded speeds (R,) in rpm, within range and slew of the previous ones."""
        setpoints = self._as_rotor_vector(rpm_setpoints)
        dt = float(dt_s) if isinstance(dt_s, int | float | np.floating) else math.nan
        if not (math.isfinite(dt) and dt > 0):
            return self.rpm
        with np.errstate(over="ignore", invalid="ignore"):
            max_step = self.max_slew_rpm_per_s * dt
            target = np.clip(np.where(np.isfinite(setpoints), setpoints, self._rpm), self.min_rpm, self.max_rpm)
            moved = self._rpm + np.clip(target - self._rpm, -max_step, max_step)
        self._rpm = np.clip(moved, self.min_rpm, self.max_rpm)
        return self.rpm
