"""The exact ML estimate's outliers: exhaustive search of the likelihood under simulated noise.

The interval-error terms (`threshold`) count only the ambiguity surface's local minima. A
window's ML estimate can also leave the true basin for a broad shoulder of it, where d²(θ)
stays low over a region without a minimum of its own; the pairwise terms miss those. For a
window of known pose the exact ML estimate under noise needs only the noise's projections
on the differences s(θ₀) − s(θ) = a_i + b_j (`AmbiguitySurface.differences`):

    C(x_i, y_j) − ‖n‖² = d²_ij + 2⟨n, a_i⟩ + 2⟨n, b_j⟩,      C(θ₀) − ‖n‖² = 0,

with n white of σ² per sample: in the rfft bins complex of variance Nσ² (real at u = 0 and
N/2), ⟨n, Δ⟩ = (1/N) Σ w_u Re(n̄ Δ) of variance σ²‖Δ‖². Each draw's estimate is the argmin over
the grid and θ₀ — a perfect global search on the estimator's own likelihood (no starts, no LM,
no near-wall restarts). A draw is an outlier when (θ̂ − θ₀)ᵀF(θ̂ − θ₀) > 13.8 (`efficiency`)
and θ̂ is at least two grid spacings from θ₀ (grid quantisation is not an outlier). The
window's predicted MSE is

    MSE ≈ (1 − p_out) tr F⁻¹ + E[‖θ̂ − θ₀‖² ; outlier].

The same draws give the minimum-MSE estimate: the posterior mean under the uniform prior over
the box, p(θ_ij | x) ∝ w_i w_j exp(−(C_ij − ‖n‖²)/(2σ²)) (trapezoid weights w, as
`posterior_mean`), whose MSE averaged over the prior no estimator can beat. On the 5 cm grid
it is resolved where the posterior is broad (low SNR: `ThresholdConfig.mmse_max_snr_db`); a
basin narrower than the grid is quantised to it.
"""

from __future__ import annotations

import numpy as np
import torch
from rotorloc.models.physics.efficiency import CHI2_2_999
from rotorloc.models.physics.posterior_mean import trapezoid_log_weights
from rotorloc.models.physics.threshold import AmbiguitySurface, Competitors, separable_distance


def projected_noise(
    diffs: list[torch.Tensor], w: torch.Tensor, n_grid: int, draws: int, generator: torch.Generator
) -> list[torch.Tensor]:
    """[⟨n, a_i⟩ (B, K, I) for a in diffs (each (B, I, M, U))] for the same K draws of unit white noise n.

    (One noise for all: ⟨n, a_i + b_j⟩ = ⟨n, a_i⟩ + ⟨n, b_j⟩ holds only for the same n.)"""
    b, _, m, u = diffs[0].shape
    re = torch.randn(b, draws, m, u, generator=generator, dtype=torch.float64)
    im = torch.randn(b, draws, m, u, generator=generator, dtype=torch.float64)
    interior = (w > 1.5).to(torch.float64)  # w_u = 2: complex bins; w_u = 1: real (u = 0, N/2)
    scale = torch.sqrt(n_grid * torch.where(w > 1.5, 0.5, 1.0).to(torch.float64))
    z = torch.complex(re * scale, im * scale * interior)  # E|z|² = N σ² with σ = 1
    wz = (w * z).conj()
    return [torch.einsum("bkmu,bimu->bki", wz, a.to(torch.complex128)).real / n_grid for a in diffs]


def grid_search_outliers(
    surf: AmbiguitySurface,
    comp: Competitors,
    fisher_0db: np.ndarray,
    snrs_db: list[float],
    draws: int = 256,
    seed: int = 0,
) -> dict[float, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """{SNR: (p_out (W,), E[‖θ̂ − θ₀‖² ; outlier] (W,) m², posterior mean's E‖θ̂ − θ₀‖² (W,) m²)} over
    `draws` noise draws per window.

    `comp` from `surf.competitors(…, keep_differences=True)` (its windows, in its batches)."""
    if comp.differences is None or comp.positions_m is None:
        raise ValueError("grid search needs the surface's differences: competitors(..., keep_differences=True)")
    gen = torch.Generator().manual_seed(seed)
    gx, gy = torch.meshgrid(surf.xs.double(), surf.ys.double(), indexing="ij")
    grid = torch.stack([gx, gy], -1).reshape(-1, 2)  # (G, 2)
    spacing = float(surf.xs[1] - surf.xs[0])
    log_w = trapezoid_log_weights(len(surf.xs), len(surf.ys)).float()
    out = {snr: ([], [], []) for snr in snrs_db}
    i = 0
    for a, bb, w, power in comp.differences:
        sl = slice(i, i + a.shape[0])
        i += a.shape[0]
        with torch.no_grad():
            d2, _ = separable_distance(a, bb, w, surf.model.n_grid)  # (B, n_x, n_y)
            na, nb = (p.float() for p in projected_noise([a, bb], w, surf.model.n_grid, draws, gen))  # (B, K, n_x|n_y)
        d2 = torch.where(surf.inside, d2, torch.inf).float()
        err = grid[None] - torch.as_tensor(comp.positions_m[sl])[:, None]  # (B, G, 2)
        for snr in snrs_db:
            sigma = torch.sqrt(power.double() * 10.0 ** (-snr / 10.0)).float()[:, None, None, None]
            cost = d2[:, None] + 2 * sigma * (na[..., :, None] + nb[..., None, :])  # (B, K, n_x, n_y)
            best, j = cost.flatten(2).min(-1)  # (B, K)
            e = torch.gather(err, 1, j[..., None].expand(*j.shape, 2))  # (B, K, 2)
            e = torch.where((best < 0)[..., None], e, 0.0)  # θ₀ (cost 0) wins otherwise
            f = torch.as_tensor(fisher_0db[sl] * 10.0 ** (snr / 10.0))[:, None]
            mahal = torch.einsum("bki,bkij,bkj->bk", e, f.expand(*e.shape, 2), e)
            outlier = (mahal > CHI2_2_999) & (e.norm(dim=-1) >= 2 * spacing)
            out[snr][0].append(outlier.double().mean(1).numpy())
            out[snr][1].append((outlier * (e**2).sum(-1)).mean(1).numpy())
            post = torch.softmax(-cost.flatten(2) / (2 * sigma[..., 0] ** 2) + log_w, -1)  # (B, K, G)
            e_mmse = torch.einsum("bkg,bgi->bki", post, err.float())
            out[snr][2].append((e_mmse.double() ** 2).sum(-1).mean(1).numpy())
    return {snr: tuple(np.concatenate(x) for x in parts) for snr, parts in out.items()}
