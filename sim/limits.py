"""Physical limits of a phase plan: hard checks for flying, soft penalties for training.

Rotor r turns at ω_r(t) = Ω_c,r + φ̇_r(t) (rad/s) with φ̇_r from the cosine basis
(`sim.modulation`) and Ω_c,r the hover rate corrected for thrust (below). The hard limits,
all configurable in `PhysicalLimits`:

- paper §VI-B / §VIII-C: |ω_r(t)| ≤ ω_max = 8000 rad/s and |φ̈_r(t)| ≤ α_max = 4000 rad/s²;
- the motor/ESC: ω_r(t) within [min_motor_rpm, max_motor_rpm] and |φ̈_r(t)| within the
  ESC slew rate (max_motor_slew_rpm_per_s; the shaft's angular acceleration is φ̈ because
  Ω_c is constant);
- mean thrust (the paper leaves this out): thrust ∝ ω², and a zero-mean φ̇ still raises
  mean(ω²) by ½Σβ². The hover rate is lowered to Ω_c = √(Ω² − ½Σ_k β_rk²)
  (`sim.modulation.hover_rate`) so that mean(ω_r²) = Ω² exactly; the limit is on how big
  that correction may be, |Ω_c − Ω|/Ω ≤ max_hover_correction_fraction. The flight
  controller applies Ω_c; relative to the nominal angle Ω t the shaft then drifts by
  (Ω_c − Ω) T_p per period, which the forward model does not include.
- yaw torque: rotor drag torque ∝ ω², reacting on the body against the spin, so the yaw
  imbalance is y(t) = |Σ_r s_r ω_r(t)²| / Σ_r ω_r(t)² with s_r = ±1 the spin. With the
  thrust correction the *mean* drag torques balance whenever there are as many clockwise
  as counter-clockwise rotors; the limit bounds the peak, max_t y(t) ≤ max_yaw_imbalance_fraction.
  (The inertial reaction I φ̈ of the rotors is left out: the reference drone's rotor
  inertia and drag coefficient are not published.)

`check_plan` bounds the continuous-time signal, not samples of it (`plan_bounds`): with
B1_r = Σ_k |β_rk| and B2_r = Σ_k |β_rk| 2πk/T_p, |φ̇_r(t)| ≤ B1_r and |φ̈_r(t)| ≤ B2_r at
every instant, so the shaft rate lies in [Ω_c,r − B1_r, Ω_c,r + B1_r]; the yaw imbalance
is bounded through the cosine series of Σ_r s_r ω_r² and Σ_r ω_r² (harmonics 0..2K, whose
coefficients add across rotors before any absolute value: `_torque_series`). These are
sufficient conditions (a plan that passes is feasible between any two instants, not just
on a grid); the rate and acceleration bounds are exact for a single harmonic, the yaw
bound is exact for balanced identical rotors (0) and within β/2Ω_c of the peak for one
modulated pair. Cost O(R·K²) (the flight controller's core computes the same:
firmware/src/rlc_core.c).
Explicit waveforms (`check_waveform`) have no coefficients and are still checked on a
dense grid (`check_grid_samples`, within 1 − cos(π/64) ≈ 0.12 % of a harmonic's peak).

The soft penalties of paper eq. 7–9 for training live in `sim.penalties` and are
re-exported here.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from rotorloc.sim.constants import HOVER_SHAFT_RATE_RAD_S, PERIOD_S
from rotorloc.sim.geometry import Drone
from rotorloc.sim.modulation import accel_samples, hover_rate, rate_samples

if TYPE_CHECKING:
    from rotorloc.sim.phase_plan import PhasePlan
    from rotorloc.sim.waveform import Modulation

RPM_PER_RAD_S = 60.0 / (2.0 * math.pi)
MIN_SAMPLES_PER_HARMONIC_CYCLE = 64


@dataclass(frozen=True)
class PhysicalLimits:
    """Hard limits a flown plan must satisfy (units in the names)."""

    shaft_rate_rad_s: float = HOVER_SHAFT_RATE_RAD_S  # nominal hover rate Ω
    max_shaft_rate_rad_s: float = 8000.0  # paper ω_max, on |Ω_c + φ̇|
    max_phase_accel_rad_s2: float = 4000.0  # paper α_max, on |φ̈|
    # Motor/ESC envelope of an 18-inch rotor hovering at 1408 rpm: idle at half the hover
    # speed (ESCs lose sync below), full throttle at 1.7× (≈ 2.9× hover thrust), and a
    # 20 000 rpm/s slew (0 → full in ≈ 0.12 s, typical of large low-kV motors). The
    # paper's presets peak at 6.4 rad/s (61 rpm) and 1185 rad/s² (11 300 rpm/s).
    min_motor_rpm: float = 700.0
    max_motor_rpm: float = 2400.0
    max_motor_slew_rpm_per_s: float = 20000.0
    max_hover_correction_fraction: float = 0.02  # |Ω_c − Ω| / Ω
    max_yaw_imbalance_fraction: float = 0.10  # peak |Σ s_r ω_r²| / Σ ω_r²
    spin: tuple[int, ...] = Drone().spin  # +1 counter-clockwise, −1 clockwise, per rotor
    check_grid_samples: int = 2048  # per period, for sampled waveforms (check_waveform)
    max_harmonics: int = 64  # K a plan may have; bounds the check's cost for any input
    # Periods a plan may use. The forward model assumes T_p = 8 revolutions (0.341 s); the
    # flight controller can fly others, but not ones so short or long that the closed forms
    # over- or underflow (1e-310 s, 1e308 s).
    min_period_s: float = 0.05
    max_period_s: float = 60.0

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.name == "spin":
                continue
            value = getattr(self, f.name)
            if (
                isinstance(value, bool)
                or not isinstance(value, int | float)
                or not (math.isfinite(value) and value > 0)
            ):
                raise ValueError(f"limits.{f.name} must be a positive finite number, got {value!r}")
        nominal_rpm = self.shaft_rate_rad_s * RPM_PER_RAD_S
        if not self.min_motor_rpm < nominal_rpm < min(self.max_motor_rpm, self.max_shaft_rate_rad_s * RPM_PER_RAD_S):
            raise ValueError(
                f"limits: the hover speed {nominal_rpm:.1f} rpm must lie strictly inside the motor "
                f"range "
                f"[{self.min_motor_rpm}, {self.max_motor_rpm}] rpm and below max_shaft_rate_rad_s; "
                f"widen the range or change shaft_rate_rad_s"
            )
        if not self.spin or any(s not in (-1, 1) for s in self.spin):
            raise ValueError(f"limits.spin must be a non-empty tuple of ±1 per rotor, got {self.spin!r}")
        if not self.min_period_s < PERIOD_S < self.max_period_s:
            raise ValueError(
                f"limits: the nominal period {PERIOD_S:.4g} s must lie inside "
                f"[min_period_s, max_period_s] = [{self.min_period_s}, {self.max_period_s}] s"
            )
        if abs(sum(self.spin)) / len(self.spin) > self.max_yaw_imbalance_fraction:
            raise ValueError(
                f"limits.spin {self.spin!r} is unbalanced: even the unmodulated hover has yaw "
                f"imbalance "
                f"{abs(sum(self.spin)) / len(self.spin):g} > max_yaw_imbalance_fraction; "
                f"use as many clockwise as counter-clockwise rotors or raise the limit"
            )
        if not (isinstance(self.check_grid_samples, int) and isinstance(self.max_harmonics, int)):
            raise ValueError(
                f"limits.check_grid_samples and max_harmonics must be integers, got "
                f"{self.check_grid_samples!r} and {self.max_harmonics!r}"
            )

    @property
    def max_accel_rad_s2(self) -> float:
        """The binding acceleration limit: min(α_max, ESC slew) in rad/s²."""
        return min(self.max_phase_accel_rad_s2, self.max_motor_slew_rpm_per_s / RPM_PER_RAD_S)

    @property
    def rate_range_rad_s(self) -> tuple[float, float]:
        """Allowed shaft rate ω = Ω_c + φ̇ in rad/s: motor range ∩ [−ω_max, ω_max]."""
        low = max(self.min_motor_rpm / RPM_PER_RAD_S, -self.max_shaft_rate_rad_s)
        high = min(self.max_motor_rpm / RPM_PER_RAD_S, self.max_shaft_rate_rad_s)
        return low, high

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["spin"] = list(self.spin)
        return d

    @classmethod
    def from_dict(cls, data: Any) -> PhysicalLimits:
        if not isinstance(data, dict):
            raise ValueError(f"limits must be an object of named numbers, got {type(data).__name__}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown limit names {unknown}; known names are {sorted(known)}")
        values = dict(data)
        if "spin" in values:
            if not isinstance(values["spin"], list):
                raise ValueError(f"limits.spin must be a list of ±1, got {values['spin']!r}")
            values["spin"] = tuple(values["spin"])
        return cls(**values)


@dataclass(frozen=True)
class LimitViolation:
    """One broken limit: `code` for machines, `reason` for people."""

    code: str  # rotor_count | harmonic_count | non_finite | period_range | shaft_rate |
    #   motor_rpm_low | motor_rpm_high | phase_accel | motor_slew | mean_thrust | yaw_balance
    reason: str
    rotor: int | None = None
    value: float = math.nan
    limit: float = math.nan

    def __post_init__(self) -> None:
        object.__setattr__(self, "value", float(self.value))
        object.__setattr__(self, "limit", float(self.limit))


@dataclass(frozen=True)
class PlanKinematics:
    """Per-rotor quantities the checks look at (numpy, float64): samples on the dense grid
    (`plan_kinematics`, `waveform_kinematics`) or the continuous-time bounds (`plan_bounds`,
    n = 2 rates, 1 acceleration, 1 yaw value)."""

    hover_rate_rad_s: np.ndarray  # (R,) Ω_c, NaN where no correction exists
    rate_rad_s: np.ndarray  # (R, n) ω = Ω_c + φ̇ (Ω where Ω_c is NaN)
    accel_rad_s2: np.ndarray  # (R, n) φ̈
    yaw_imbalance: np.ndarray  # (n,) |Σ s ω²| / Σ ω²


def _kinematics(hover: np.ndarray, phase_rate: np.ndarray, accel: np.ndarray, limits: PhysicalLimits) -> PlanKinematics:
    with np.errstate(all="ignore"):
        base = np.where(np.isfinite(hover), hover, limits.shaft_rate_rad_s)
        rate = base[:, None] + phase_rate
        spin = np.asarray(limits.spin, dtype=np.float64)[: rate.shape[0], None]
        squares = rate**2
        yaw = np.abs((spin * squares).sum(0)) / squares.sum(0)
    return PlanKinematics(hover, rate, accel, yaw)


def plan_kinematics(plan: PhasePlan, limits: PhysicalLimits) -> PlanKinematics:
    """Shaft rate, acceleration and yaw imbalance of a plan on the check grid (closed forms)."""
    n = max(limits.check_grid_samples, MIN_SAMPLES_PER_HARMONIC_CYCLE * plan.n_harmonics)
    beta = torch.from_numpy(plan.beta.copy())
    with np.errstate(all="ignore"):
        hover = hover_rate(beta, limits.shaft_rate_rad_s).numpy()
        phase_rate = rate_samples(beta, n, plan.period_s).numpy()
        accel = accel_samples(beta, n, plan.period_s).numpy()
    return _kinematics(hover, phase_rate, accel, limits)


def waveform_kinematics(modulation: Modulation, limits: PhysicalLimits) -> PlanKinematics:
    """The same for any sampled modulation; Ω_c from the grid mean of φ̇² (Parseval)."""
    n = limits.check_grid_samples
    with np.errstate(all="ignore"):
        phase_rate = modulation.rate_samples(n).double().numpy()
        accel = modulation.accel_samples(n).double().numpy()
        hover = np.sqrt(limits.shaft_rate_rad_s**2 - np.mean(phase_rate**2, axis=1))
    return _kinematics(hover, phase_rate, accel, limits)


def _peak(values: np.ndarray) -> float:
    """max |x|, +inf if any sample is not finite (so a NaN never passes a check)."""
    return math.inf if not np.all(np.isfinite(values)) else float(np.max(np.abs(values)))


def check_plan(plan: PhasePlan, limits: PhysicalLimits | None = None) -> list[LimitViolation]:
    """All hard-limit violations of `plan` (empty list ⇔ feasible). Never raises on numbers."""
    limits = limits or PhysicalLimits()
    out: list[LimitViolation] = []
    if plan.n_rotors != len(limits.spin):
        return [
            LimitViolation(
                "rotor_count",
                f"plan has {plan.n_rotors} rotors but the limits describe {len(limits.spin)} (one spin each)",
                value=plan.n_rotors,
                limit=len(limits.spin),
            )
        ]
    if plan.n_harmonics > limits.max_harmonics:
        return [
            LimitViolation(
                "harmonic_count",
                f"plan has {plan.n_harmonics} harmonics; at most {limits.max_harmonics} are allowed",
                value=plan.n_harmonics,
                limit=limits.max_harmonics,
            )
        ]
    for what, values in (("beta", plan.beta), ("offset_rad", plan.offset_rad)):
        bad = ~np.isfinite(values)
        for r in sorted({int(i) for i in np.argwhere(bad)[:, 0]}):
            out.append(
                LimitViolation(
                    "non_finite",
                    f"rotor {r}: {what} contains NaN or inf; every coefficient must be a finite number",
                    rotor=r,
                )
            )
    if not (math.isfinite(plan.period_s) and plan.period_s > 0):
        out.append(
            LimitViolation(
                "non_finite",
                f"period_s = {plan.period_s!r}; it must be a positive finite number of seconds",
                value=plan.period_s,
            )
        )
    elif not limits.min_period_s <= plan.period_s <= limits.max_period_s:
        out.append(
            LimitViolation(
                "period_range",
                f"period_s = {plan.period_s:g} s is outside the allowed "
                f"[{limits.min_period_s:g}, {limits.max_period_s:g}] s",
                value=plan.period_s,
                limit=limits.min_period_s if plan.period_s < limits.min_period_s else limits.max_period_s,
            )
        )
    if out:
        return out

    return _kinematic_violations(plan_bounds(plan, limits), limits)


def _torque_series(beta: np.ndarray, base: np.ndarray, spin: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cosine coefficients (harmonics 0..2K) of Σ_r s_r ω_r(t)² and of Σ_r ω_r(t)².

    ω_r = b_r + φ̇_r with φ̇_r = Σ_k β_rk cos(kθ): ω_r² = b_r² + 2 b_r φ̇_r + φ̇_r², and φ̇_r²
    is the self-convolution of the two-sided coefficients β_rk/2 (cos j cos k =
    ½[cos(j+k) + cos(j−k)]). |Σ_m c_m cos(mθ)| ≤ Σ_m |c_m| then bounds the peak torque
    imbalance and c_0 − Σ_{m≥1} |c_m| the least Σ ω²; both cost O(R·K²).
    """
    n_rotors, k = beta.shape
    square = np.zeros((n_rotors, 2 * k + 1))
    for r in range(n_rotors):
        two_sided = np.concatenate([beta[r, ::-1], [0.0], beta[r]]) / 2  # index m + K
        full = np.convolve(two_sided, two_sided)[2 * k :]  # harmonics 0..2K of e^{imθ}
        square[r] = np.concatenate([full[:1], 2 * full[1:]])
    series = square.copy()
    series[:, 0] += base**2
    series[:, 1 : k + 1] += 2 * base[:, None] * beta
    return (spin[:, None] * series).sum(axis=0), series.sum(axis=0)


def plan_bounds(plan: PhasePlan, limits: PhysicalLimits) -> PlanKinematics:
    """Continuous-time bounds of a plan in the shape of `PlanKinematics` (module docstring).

    rate_rad_s is (R, 2): the lowest and highest shaft rate any instant can reach;
    accel_rad_s2 is (R, 1): the bound on |φ̈|; yaw_imbalance is (1,): the bound on the peak
    imbalance. Cost O(R·K²), independent of the period and of any grid.
    """
    beta = np.asarray(plan.beta, dtype=np.float64)
    omega = limits.shaft_rate_rad_s
    k = np.arange(1, beta.shape[1] + 1)
    with np.errstate(all="ignore"):
        hover = hover_rate(torch.from_numpy(beta.copy()), omega).numpy()
        base = np.where(np.isfinite(hover), hover, omega)
        b1 = np.abs(beta).sum(axis=1)
        b2 = (np.abs(beta) * (2 * math.pi * k / plan.period_s)).sum(axis=1)
        low, high = base - b1, base + b1
        spin = np.asarray(limits.spin, dtype=np.float64)[: beta.shape[0]]
        numerator, denominator = _torque_series(beta, base, spin)
        nearest = np.where((low <= 0) & (high >= 0), 0.0, np.minimum(np.abs(low), np.abs(high)))
        lowest = max(float(denominator[0] - np.sum(np.abs(denominator[1:]))), float(np.sum(nearest**2)))
        highest = float(np.sum(np.abs(numerator)))
        # No imbalance term at all (balanced identical rotors) is balanced even where Σ ω² → 0.
        yaw = highest / lowest if lowest > 0 else (0.0 if highest == 0 else math.inf)
    return PlanKinematics(hover, np.stack([low, high], axis=1), b2[:, None], np.array([yaw]))


def check_waveform(modulation: Modulation, limits: PhysicalLimits | None = None) -> list[LimitViolation]:
    """`check_plan` for an explicit waveform (e.g. `sim.waveform.SampledModulation`)."""
    limits = limits or PhysicalLimits()
    if modulation.n_rotors != len(limits.spin):
        return [
            LimitViolation(
                "rotor_count",
                f"waveform has {modulation.n_rotors} rotors but the limits describe {len(limits.spin)} (one spin each)",
                value=modulation.n_rotors,
                limit=len(limits.spin),
            )
        ]
    samples = modulation.phase_samples(limits.check_grid_samples).numpy()
    bad_rotors = np.flatnonzero(~np.all(np.isfinite(samples), axis=1))
    if bad_rotors.size:
        return [
            LimitViolation("non_finite", f"rotor {r}: waveform contains NaN or inf", rotor=int(r)) for r in bad_rotors
        ]
    return _kinematic_violations(waveform_kinematics(modulation, limits), limits)


def _kinematic_violations(kin: PlanKinematics, limits: PhysicalLimits) -> list[LimitViolation]:
    out: list[LimitViolation] = []
    low, high = limits.rate_range_rad_s
    for r in range(kin.rate_rad_s.shape[0]):
        rate = kin.rate_rad_s[r]
        finite = bool(np.all(np.isfinite(rate)))
        top = float(np.max(rate)) if finite else math.inf
        bottom = float(np.min(rate)) if finite else -math.inf
        if _peak(rate) > limits.max_shaft_rate_rad_s:
            out.append(
                LimitViolation(
                    "shaft_rate",
                    f"rotor {r}: |Ω_c + φ̇| reaches {_peak(rate):.4g} rad/s, "
                    f"above ω_max = {limits.max_shaft_rate_rad_s:g} rad/s",
                    r,
                    _peak(rate),
                    limits.max_shaft_rate_rad_s,
                )
            )
        if top > limits.max_motor_rpm / RPM_PER_RAD_S:
            out.append(
                LimitViolation(
                    "motor_rpm_high",
                    f"rotor {r}: speed reaches {top * RPM_PER_RAD_S:.5g} rpm, "
                    f"above the motor's {limits.max_motor_rpm:g} rpm",
                    r,
                    top * RPM_PER_RAD_S,
                    limits.max_motor_rpm,
                )
            )
        if bottom < limits.min_motor_rpm / RPM_PER_RAD_S:
            out.append(
                LimitViolation(
                    "motor_rpm_low",
                    f"rotor {r}: speed falls to {bottom * RPM_PER_RAD_S:.5g} rpm, "
                    f"below the motor's {limits.min_motor_rpm:g} rpm",
                    r,
                    bottom * RPM_PER_RAD_S,
                    limits.min_motor_rpm,
                )
            )
        accel = _peak(kin.accel_rad_s2[r])
        if accel > limits.max_phase_accel_rad_s2:
            out.append(
                LimitViolation(
                    "phase_accel",
                    f"rotor {r}: |φ̈| reaches {accel:.4g} rad/s², above "
                    f"α_max = {limits.max_phase_accel_rad_s2:g} rad/s²",
                    r,
                    accel,
                    limits.max_phase_accel_rad_s2,
                )
            )
        slew_limit = limits.max_motor_slew_rpm_per_s
        if accel * RPM_PER_RAD_S > slew_limit:
            out.append(
                LimitViolation(
                    "motor_slew",
                    f"rotor {r}: speed slews at {accel * RPM_PER_RAD_S:.5g} rpm/s, "
                    f"above the ESC's {slew_limit:g} rpm/s",
                    r,
                    accel * RPM_PER_RAD_S,
                    slew_limit,
                )
            )
        hover = kin.hover_rate_rad_s[r]
        correction = abs(hover - limits.shaft_rate_rad_s) / limits.shaft_rate_rad_s if np.isfinite(hover) else math.inf
        if correction > limits.max_hover_correction_fraction:
            needed = f"{correction:.3%}" if math.isfinite(correction) else "impossible (½Σβ² exceeds Ω²)"
            out.append(
                LimitViolation(
                    "mean_thrust",
                    f"rotor {r}: keeping mean thrust at nominal needs a hover-speed "
                    f"correction of {needed}, above the allowed "
                    f"{limits.max_hover_correction_fraction:.3%}",
                    r,
                    correction,
                    limits.max_hover_correction_fraction,
                )
            )
    yaw = _peak(kin.yaw_imbalance)
    if yaw > limits.max_yaw_imbalance_fraction:
        out.append(
            LimitViolation(
                "yaw_balance",
                f"peak yaw-torque imbalance |Σ s_r ω_r²| / Σ ω_r² = {yaw:.4g}, "
                f"above the allowed {limits.max_yaw_imbalance_fraction:g}",
                None,
                yaw,
                limits.max_yaw_imbalance_fraction,
            )
        )
    return out


from rotorloc.sim.penalties import (  # noqa: E402  (re-export; sim.penalties imports PhysicalLimits)
    PenaltyConfig,
    PenaltyTerms,
    acceleration_penalty,
    mean_thrust_penalty,
    physical_penalty,
    thrust_kernel,
    thrust_penalty,
    velocity_penalty,
    yaw_penalty,
)

__all__ = [
    "PhysicalLimits",
    "LimitViolation",
    "PlanKinematics",
    "plan_kinematics",
    "plan_bounds",
    "check_plan",
    "waveform_kinematics",
    "check_waveform",
    "PenaltyConfig",
    "PenaltyTerms",
    "velocity_penalty",
    "acceleration_penalty",
    "mean_thrust_penalty",
    "yaw_penalty",
    "thrust_kernel",
    "thrust_penalty",
    "physical_penalty",
    "RPM_PER_RAD_S",
]
