"""Soft physical penalties for learning the phases (paper §VI-B, eq. 7–9), in torch.

    ℓ_ω      = Σ_r Σ_t [Ω + φ̇_r(t) − ω_max]₊ + [−ω_max − Ω − φ̇_r(t)]₊          (rad/s)
    ℓ_α      = Σ_r Σ_t [φ̈_r(t) − α_max]₊ + [−α_max − φ̈_r(t)]₊                   (rad/s²)
    ℓ_thrust = Σ_r Σ_k G(k) β_rk²                                                (rad²/s²)
    ℓ_phys   = λ_ω ℓ_ω + λ_α ℓ_α + λ_thrust ℓ_thrust,   λ = (0.1, 0.1, 1) in the paper

The sums over t run over a dense uniform grid on [0, T_p). Two more terms, off by
default (weight 0), mirror hard limits the paper leaves out (`sim.limits`):

    ℓ_mean   = Σ_r [½ Σ_k β_rk² − Ω² (1 − (1 − f)²)]₊      hover correction ≤ f  (rad²/s²)
    ℓ_yaw    = Σ_t [y(t) − y_max]₊,  y = |Σ_r s_r ω_r²| / Σ_r ω_r²,  ω_r = Ω_c,r + φ̇_r

and `use_motor_limits` swaps ±ω_max and α_max for the motor's speed range and
min(α_max, ESC slew). A plan trained with all of these needs no governing; one trained
with the paper's terms only is still checked and, if need be, governed before it flies.
All functions broadcast over leading dimensions of β (..., R, K) and are differentiable.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple

import torch
from rotorloc.sim.constants import PERIOD_S, PERIOD_SAMPLES
from rotorloc.sim.modulation import accel_samples, mean_square_rate, rate_samples

if TYPE_CHECKING:
    from rotorloc.sim.limits import PhysicalLimits

MIN_HOVER_SQUARE_FRACTION = 1e-6
"""Floor on (Ω² − ½Σβ²)/Ω² inside ℓ_yaw, so the square root stays differentiable."""


@dataclass(frozen=True)
class PenaltyConfig:
    """Weights and grids of the training penalties (paper defaults)."""

    velocity_weight: float = 0.1  # λ_ω
    accel_weight: float = 0.1  # λ_α
    thrust_weight: float = 1.0  # λ_thrust
    mean_thrust_weight: float = 0.0  # not in the paper
    yaw_weight: float = 0.0  # not in the paper
    grid_samples: int = PERIOD_SAMPLES  # time samples per period for the hinge sums
    # Widths σ_j of the Gaussian low-pass kernels of G, in units of the harmonic index k.
    thrust_kernel_widths_harmonics: tuple[float, ...] = (1.0, 2.0, 4.0)
    # False: the paper's ±ω_max and α_max. True: the motor range and min(α_max, ESC slew).
    use_motor_limits: bool = False


class PenaltyTerms(NamedTuple):
    total: torch.Tensor
    velocity: torch.Tensor
    acceleration: torch.Tensor
    thrust: torch.Tensor
    mean_thrust: torch.Tensor
    yaw: torch.Tensor


def _default_limits() -> PhysicalLimits:
    from rotorloc.sim.limits import PhysicalLimits

    return PhysicalLimits()


def velocity_penalty(
    beta: torch.Tensor,
    limits: PhysicalLimits | None = None,
    grid_samples: int = PERIOD_SAMPLES,
    period_s: float = PERIOD_S,
    use_motor_limits: bool = False,
) -> torch.Tensor:
    """ℓ_ω (paper eq. 7): hinge on Ω + φ̇ outside [−ω_max, ω_max]; beta (..., R, K) → (...)."""
    limits = limits or _default_limits()
    if use_motor_limits:
        low, high = limits.rate_range_rad_s
    else:
        low, high = -limits.max_shaft_rate_rad_s, limits.max_shaft_rate_rad_s
    rate = limits.shaft_rate_rad_s + rate_samples(beta, grid_samples, period_s)  # (..., R, T)
    hinge = torch.relu(rate - high) + torch.relu(low - rate)
    return hinge.sum(dim=(-2, -1))


def acceleration_penalty(
    beta: torch.Tensor,
    limits: PhysicalLimits | None = None,
    grid_samples: int = PERIOD_SAMPLES,
    period_s: float = PERIOD_S,
    use_motor_limits: bool = False,
) -> torch.Tensor:
    """ℓ_α (paper eq. 8): hinge on φ̈ outside [−α_max, α_max]; beta (..., R, K) → (...)."""
    limits = limits or _default_limits()
    accel = accel_samples(beta, grid_samples, period_s)  # (..., R, T)
    alpha = limits.max_accel_rad_s2 if use_motor_limits else limits.max_phase_accel_rad_s2
    return (torch.relu(accel - alpha) + torch.relu(-alpha - accel)).sum(dim=(-2, -1))


def thrust_kernel(
    n_harmonics: int,
    widths_harmonics: tuple[float, ...] = PenaltyConfig.thrust_kernel_widths_harmonics,
    dtype: torch.dtype = torch.float64,
) -> torch.Tensor:
    """G(k) = (1/J) Σ_j exp(−k² / 2σ_j²), k = 1..K, σ_j in harmonics → (K,), decreasing in k.

    Units matter here. k is the dimensionless harmonic index and σ_j must be too. The
    authors' code had a unit error that flattened G (per REFERENCE.md): evaluating the
    Gaussians on a frequency in Hz or rad/s (k/T_p ≈ 2.9 k Hz, 2πk/T_p ≈ 18.4 k rad/s) with
    widths meant in harmonics, or the reverse, leaves every term ≈ 0 or ≈ 1 across
    k = 1..10. The "low-pass" penalty then turns into a plain L2 penalty on all β alike, and
    the low harmonics that change thrust most get no extra weight. Here G(1)/G(10) ≈ 56
    with the default widths (tests/test_limits.py checks it).
    """
    k = torch.arange(1, n_harmonics + 1, dtype=dtype)
    sigma = torch.tensor(widths_harmonics, dtype=dtype)
    return torch.exp(-(k[:, None] ** 2) / (2.0 * sigma[None, :] ** 2)).mean(-1)


def thrust_penalty(
    beta: torch.Tensor,
    widths_harmonics: tuple[float, ...] = PenaltyConfig.thrust_kernel_widths_harmonics,
) -> torch.Tensor:
    """ℓ_thrust = Σ_r Σ_k G(k) β_rk² (paper eq. 9); beta (..., R, K) → (...)."""
    g = thrust_kernel(beta.shape[-1], widths_harmonics, beta.dtype).to(beta.device)
    return (g * beta**2).sum(dim=(-2, -1))


def mean_thrust_penalty(beta: torch.Tensor, limits: PhysicalLimits | None = None) -> torch.Tensor:
    """ℓ_mean: hinge on the mean-square rate beyond what the hover correction may absorb.

    Correction fraction 1 − Ω_c/Ω ≤ f ⇔ ½Σβ² ≤ Ω²(1 − (1 − f)²); beta (..., R, K) → (...).
    """
    limits = limits or _default_limits()
    omega = limits.shaft_rate_rad_s
    allowed = omega**2 * (1.0 - (1.0 - limits.max_hover_correction_fraction) ** 2)
    return torch.relu(mean_square_rate(beta) - allowed).sum(-1)


def yaw_penalty(
    beta: torch.Tensor,
    limits: PhysicalLimits | None = None,
    grid_samples: int = PERIOD_SAMPLES,
    period_s: float = PERIOD_S,
) -> torch.Tensor:
    """ℓ_yaw: Σ_t hinge of the yaw imbalance y(t) over y_max; beta (..., R, K) → (...)."""
    limits = limits or _default_limits()
    omega = limits.shaft_rate_rad_s
    spin = torch.tensor(limits.spin, dtype=beta.dtype, device=beta.device)[:, None]  # (R, 1)
    hover_sq = torch.clamp(omega**2 - mean_square_rate(beta), min=MIN_HOVER_SQUARE_FRACTION * omega**2)
    rate = hover_sq.sqrt()[..., None] + rate_samples(beta, grid_samples, period_s)  # (..., R, T)
    squares = rate**2
    imbalance = (spin * squares).sum(-2).abs() / squares.sum(-2)  # (..., T)
    return torch.relu(imbalance - limits.max_yaw_imbalance_fraction).sum(-1)


def physical_penalty(
    beta: torch.Tensor,
    limits: PhysicalLimits | None = None,
    config: PenaltyConfig | None = None,
    period_s: float = PERIOD_S,
) -> PenaltyTerms:
    """Weighted sum of all terms (paper weights by default) and each term, for beta (..., R, K)."""
    limits = limits or _default_limits()
    config = config or PenaltyConfig()
    if not (math.isfinite(period_s) and period_s > 0):
        raise ValueError(f"period_s must be a positive number of seconds, got {period_s!r}")
    if config.grid_samples < 2 * beta.shape[-1] + 1:
        raise ValueError(
            f"penalty grid of {config.grid_samples} samples cannot resolve "
            f"{beta.shape[-1]} harmonics; use at least {2 * beta.shape[-1] + 1}"
        )
    n, motor = config.grid_samples, config.use_motor_limits
    velocity = velocity_penalty(beta, limits, n, period_s, motor)
    accel = acceleration_penalty(beta, limits, n, period_s, motor)
    thrust = thrust_penalty(beta, config.thrust_kernel_widths_harmonics)
    zero = torch.zeros_like(thrust)
    mean = mean_thrust_penalty(beta, limits) if config.mean_thrust_weight else zero
    yaw = yaw_penalty(beta, limits, n, period_s) if config.yaw_weight else zero
    total = (
        config.velocity_weight * velocity
        + config.accel_weight * accel
        + config.thrust_weight * thrust
        + config.mean_thrust_weight * mean
        + config.yaw_weight * yaw
    )
    return PenaltyTerms(total, velocity, accel, thrust, mean, yaw)
