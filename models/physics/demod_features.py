"""Rotor-separable features: demodulate each microphone against each rotor's modulation.

Rotor r's field at microphone m in harmonic h is, in the narrow-band approximation (the
n-dependence of the path delays inside B_rhnm neglected; `spectral_model`),

    P_m,(h,n) ≈ Σ_r c_rhn b_rmh,   c_rhn = Fourier coefficients of exp(i 2h φ_r)  (measured φ),

so with distinct modulations the R·H complex amplitudes b_rmh of each microphone are the
least-squares solution of a linear system shared by all microphones. In rfft bins
(X = L₁ b + L₂ b̄ with the fold of `spectral_model.support`), writing b = x + iy,

    X = (L₁ + L₂) x + i (L₁ − L₂) y,

a real system G [x; y] = [Re X; Im X] of 2U equations in 2RH unknowns, solved with a
ridge λ‖b‖² relative to the largest singular value of G. With one modulation for all rotors
(e.g. constant) the R columns of a harmonic coincide: the features are not separable, and
`separability` (smallest / largest singular value of G) says so.

Output per window: b (R, M, H) complex — 128 numbers for the reference drone, from 8 × 1025
samples; a compact input for a small network, or a summary statistic for the estimator.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from rotorloc.models.physics.spectral_model import SpectralConfig, SpectralModel
from rotorloc.sim.scene import Scene


@dataclass(frozen=True)
class DemodConfig:
    ridge_rel: float = 1e-6  # λ = ridge_rel · σ_max(G)²
    spectral: SpectralConfig = SpectralConfig()


class RotorDemodulator:
    def __init__(self, scene: Scene, cfg: DemodConfig = DemodConfig()) -> None:
        self.cfg = cfg
        self.model = SpectralModel(scene, cfg.spectral)

    def design(self, phases: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(G (B, 2U, 2RH) real, support u (U,)) for measured phases (B, R, N)."""
        mod = self.model.modulation(phases.to(self.cfg.spectral.dtype))
        u, fold, fold_conj, _ = self.model.support(mod.n)
        coef = mod.coef  # (B, R, H, Nb)
        b, n_rot, n_h, n_b = coef.shape
        # C[q=(h,n), (r,h')] = c_rhn δ_hh'
        eye = torch.eye(n_h, dtype=coef.dtype, device=coef.device)
        c = torch.einsum("brhn,hk->bhnrk", coef, eye).reshape(b, n_h * n_b, n_rot * n_h)
        l1 = fold.T @ c  # (B, U, RH)
        l2 = fold_conj.T @ c.conj()
        plus, minus = l1 + l2, l1 - l2
        top = torch.cat([plus.real, -minus.imag], -1)
        bottom = torch.cat([plus.imag, minus.real], -1)
        return torch.cat([top, bottom], -2), u

    def separability(self, phases: torch.Tensor) -> torch.Tensor:
        """σ_min / σ_max of G (B,): 0 when rotors cannot be told apart."""
        g = self.design(phases)[0]
        ev = torch.linalg.eigvalsh(g.transpose(-1, -2) @ g).clamp_min(0)  # all 2RH, ascending
        return torch.sqrt(ev[..., 0] / ev[..., -1])

    def features(self, signals: torch.Tensor, phases: torch.Tensor) -> torch.Tensor:
        """b (B, R, M, H) complex from signals (B, M, T ≥ N) and measured phases (B, R, N)."""
        g, u = self.design(phases)
        x, _ = self.model.measure(signals, u)  # (B, M, U)
        return self.solve(x, g, phases.shape[-2])

    def solve(self, x: torch.Tensor, g: torch.Tensor, n_rot: int) -> torch.Tensor:
        """b (B, R, M, H) from the rfft bins X (B, M, U) on the support of `design`'s G."""
        rhs = torch.cat([x.real, x.imag], -1).transpose(-1, -2)  # (B, 2U, M)
        gram = g.transpose(-1, -2) @ g
        lam = self.cfg.ridge_rel * torch.linalg.matrix_norm(g, ord=2) ** 2
        eye = torch.eye(gram.shape[-1], dtype=g.dtype, device=g.device)
        sol = torch.linalg.solve(gram + lam[:, None, None] * eye, g.transpose(-1, -2) @ rhs)  # (B, 2RH, M)
        n_h = self.model.st.bin_h.shape[0]
        half = n_rot * n_h
        b = torch.complex(sol[:, :half], sol[:, half:])  # (B, RH, M)
        return b.reshape(b.shape[0], n_rot, n_h, -1).permute(0, 1, 3, 2)  # (B, R, M, H)
