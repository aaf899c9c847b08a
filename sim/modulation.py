"""Rotor phase modulation in the cosine basis of paper eq. 5–6 (closed forms).

Rotor r turns through the shaft angle Ω t + φ_r(t), with

    φ̇_r(t) = Σ_{k=1..K} β_rk cos(2π k t / T_p)                       [rad/s]
    φ_r(t)  = Σ_k β_rk (T_p / 2π k) sin(2π k t / T_p)                 [rad]
    φ̈_r(t) = −Σ_k β_rk (2π k / T_p) sin(2π k t / T_p)                [rad/s²]

The paper's eq. 6 drops the T_p/2π factor; the authors' code used a per-sample form
φ[n] = Σ_k a_k sin(2π k n / 1025) / k, i.e. a_k = β_k T_p / 2π (up to their 1025 vs
1024 samples per period). All functions are pure torch, differentiable, and broadcast
over leading dimensions of `beta` (..., R, K) and any time grid `t` (T,).
"""

from __future__ import annotations

import math

import torch
from rotorloc.sim.constants import PERIOD_REVS, PERIOD_S, SAMPLES_PER_REV


def _angles(k: torch.Tensor, t: torch.Tensor, period_s: float) -> torch.Tensor:
    return 2.0 * math.pi * k[:, None] * t[None, :] / period_s  # (K, T)


def _harmonic_index(beta: torch.Tensor) -> torch.Tensor:
    return torch.arange(1, beta.shape[-1] + 1, dtype=beta.dtype, device=beta.device)


def phase(beta: torch.Tensor, t: torch.Tensor, period_s: float = PERIOD_S) -> torch.Tensor:
    """φ(t) in radians of shaft angle; beta (..., K) in rad/s → (..., T)."""
    k = _harmonic_index(beta)
    basis = torch.sin(_angles(k, t.to(beta.dtype), period_s)) * (period_s / (2 * math.pi * k))[:, None]
    return beta @ basis


def phase_rate(beta: torch.Tensor, t: torch.Tensor, period_s: float = PERIOD_S) -> torch.Tensor:
    """φ̇(t) in rad/s; beta (..., K) → (..., T)."""
    k = _harmonic_index(beta)
    return beta @ torch.cos(_angles(k, t.to(beta.dtype), period_s))


def phase_accel(beta: torch.Tensor, t: torch.Tensor, period_s: float = PERIOD_S) -> torch.Tensor:
    """φ̈(t) in rad/s²; beta (..., K) → (..., T)."""
    k = _harmonic_index(beta)
    basis = -torch.sin(_angles(k, t.to(beta.dtype), period_s)) * (2 * math.pi * k / period_s)[:, None]
    return beta @ basis


def period_grid(
    n: int = SAMPLES_PER_REV * PERIOD_REVS,
    period_s: float = PERIOD_S,
    dtype: torch.dtype = torch.float64,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """n uniform sample times over one period, [0, T_p) — the grid the synthesis consumes."""
    return torch.arange(n, dtype=dtype, device=device) * (period_s / n)


def phase_samples(
    beta: torch.Tensor,
    n: int = SAMPLES_PER_REV * PERIOD_REVS,
    period_s: float = PERIOD_S,
    offset_rad: torch.Tensor | None = None,
) -> torch.Tensor:
    """φ on the uniform period grid: beta (..., R, K) rad/s → (..., R, n) rad.

    This is what the forward model consumes. `offset_rad` (..., R) adds a constant shaft-
    angle offset c_r, the one periodic phase the cosine basis cannot express (it has no
    k = 0 term in φ because φ̇ integrates to zero over the period). Differentiable in both.
    """
    t = period_grid(n, period_s, dtype=beta.dtype, device=beta.device)
    phi = phase(beta, t, period_s)  # (..., R, n)
    if offset_rad is not None:
        phi = phi + offset_rad.to(phi.dtype)[..., None]
    return phi


def rate_samples(
    beta: torch.Tensor, n: int = SAMPLES_PER_REV * PERIOD_REVS, period_s: float = PERIOD_S
) -> torch.Tensor:
    """φ̇ on the uniform period grid, rad/s: (..., R, K) → (..., R, n)."""
    return phase_rate(beta, period_grid(n, period_s, dtype=beta.dtype, device=beta.device), period_s)


def accel_samples(
    beta: torch.Tensor, n: int = SAMPLES_PER_REV * PERIOD_REVS, period_s: float = PERIOD_S
) -> torch.Tensor:
    """φ̈ on the uniform period grid, rad/s²: (..., R, K) → (..., R, n)."""
    t = period_grid(n, period_s, dtype=beta.dtype, device=beta.device)
    return phase_accel(beta, t, period_s)


def mean_square_rate(beta: torch.Tensor) -> torch.Tensor:
    """Time average of φ̇² over one period, rad²/s²: (..., K) → (...).

    Parseval on the cosine basis: (1/T_p) ∫ φ̇² dt = ½ Σ_k β_k² (the harmonics are
    orthogonal over a period and each cos² averages to ½).
    """
    return 0.5 * (beta**2).sum(-1)


def hover_rate(beta: torch.Tensor, shaft_rate_rad_s: float) -> torch.Tensor:
    """Corrected hover shaft rate Ω_c (rad/s) that keeps the mean thrust at nominal.

    Thrust ∝ (shaft rate)², and mean_t (Ω_c + φ̇)² = Ω_c² + 2 Ω_c mean(φ̇) + mean(φ̇²)
    = Ω_c² + ½ Σ β² because φ̇ has zero mean. Setting this equal to Ω² gives

        Ω_c = √(Ω² − ½ Σ_k β_k²).

    NaN where the modulation alone carries more than the nominal mean-square rate (no
    real correction exists); `sim.limits.check_plan` reports that as a violation.
    """
    return torch.sqrt(shaft_rate_rad_s**2 - mean_square_rate(beta))
