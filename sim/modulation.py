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

from sim.constants import PERIOD_S, SAMPLES_PER_REV, PERIOD_REVS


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
