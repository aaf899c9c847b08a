"""A likelihood that survives the room's other sources: per-bin noise and excision.

The ML cost (`ml_estimator`) assumes white noise of one level σ̂² in every bin of the support.
A fan's tone or broadband noise breaks that: a tone at a rotor harmonic adds to one bin (and,
between bins, leaks into its neighbours) far more than the reflections that carry the
position, and coloured fan noise raises the support's noise above the out-of-band σ̂².

After the first fit θ̂₁, each bin's residual in noise units e_mu = |X_mu − S_mu(θ̂₁)|²/(N σ̂²)
(exponential of mean κ_u where the noise is κ_u σ̂²) gives

    κ_u = max(1, median_{m, |u'−u| ≤ k} e_mu' / ln 2)     (the local noise level: a tone's few
                                                           bins do not move the median)
    bin u excised (β_u = 0) where mean_m e_mu > `excise_ratio` · κ_u,  else β_u = 1
                                                           (1/κ_u with `coloured_noise`),

and the window is refitted after the restart policies (`ml_starts`: a wrong basin is theirs
to leave, not the excision's to excuse) (grid and Levenberg–Marquardt) with the cost
C = (1/N) Σ w_u β_u |X_mu − S_mu|², the generalised least squares of noise κ_u σ̂²: its
covariance σ̂² A_β⁻¹ and its χ² test (D = M Σ w_u over the bins kept) stay exact; once more
the weights at that estimate and a refinement from it (one iteratively reweighted step).
Only windows whose first fit was refused or had a bin to excise are refitted: a clean
window's estimate is unchanged.

`coloured_noise` (off by default) also down-weights bins by their local level κ_u: broadband
fan noise then passes (bench_interference: −20 dB fan noise published, NEES 1.8), but so does
a model that is wrong everywhere (`tests/test_ml_estimator.py`'s room of γ 0.95 passes its χ²
test once its residual is taken for noise): without it, only narrowband interference is
rejected and broadband excess is refused as before.

Before the excision, `room_noise` (on by default, `RobustConfig.noise`) removes what excision
cannot: tones between bins, fitted off the grid to the first fit's residual and subtracted from
every bin (their nearest bins excised), and coloured noise, whose PSD — read off the support's
bins only — sets β₀_u = 1/κ_u; the residual judged here is whitened by β₀ and β = β₀ · the
excision. A window with a tone or coloured noise is refitted like one with a bin to excise.

A window stays refused when `too_noisy`: its support noise (median κ over the kept bins) is more
than `max_noise_inflation` × the out-of-band floor, or fewer than `min_kept_fraction` of its
bins are left — a residual that large or that broad is as much a wrong basin or a wrong model as noise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import torch
import torch.nn.functional as F
from rotorloc.models.physics.lm_solver import FitStatus
from rotorloc.models.physics.ml_starts import distinct_starts
from rotorloc.models.physics.room_noise import RoomNoiseConfig, cleaned

if TYPE_CHECKING:
    from rotorloc.models.physics.ml_estimator import FitResult, MaximumLikelihoodLocalizer, PreparedWindows


@dataclass(frozen=True)
class RobustConfig:
    enabled: bool = True
    coloured_noise: bool = False  # β_u = 1/κ_u: broadband excess taken for noise (module docstring)
    band_half_width: int = 8  # κ_u from the bins u − k … u + k, all microphones (17 × 8 residuals)
    excise_ratio: float = 4.0  # mean of 8 exponentials above 4 × their mean: P ≈ 1e-7 per bin
    max_noise_inflation: float = 10.0  # refuse: support noise (median κ) > 10 dB over the floor
    noise: RoomNoiseConfig = field(default_factory=RoomNoiseConfig)  # tones off the grid, coloured noise
    min_kept_fraction: float = 0.75  # refuse: more than a quarter of the support excised (a tone's
    # leakage at −20 dB between bins: ≈ 12 of 58; a wrong basin's residual is broad)


def residual_power(
    loc: MaximumLikelihoodLocalizer, w: PreparedWindows, position_m: torch.Tensor, s: torch.Tensor | None = None
) -> torch.Tensor:
    """e (B, M, U) = |X − S(θ̂)|² / (N σ̂²) at positions (B, P) (S (B, M, U) given, or synthesized)."""
    if s is None:
        s = _model_at(loc, w, position_m)
    return (w.spectrum - s).abs() ** 2 / (loc.model.n_grid * w.noise_var[:, None, None])


def _model_at(loc: MaximumLikelihoodLocalizer, w: PreparedWindows, position_m: torch.Tensor) -> torch.Tensor:
    """S (B, M, U) of windows w at positions (B, P)."""
    return loc._synth(position_m[:, None].to(loc.dtype), w.azimuth_rad, w.modulation, w.support)[:, 0]


def bin_weights(e: torch.Tensor, cfg: RobustConfig) -> torch.Tensor:
    """β (B, 1, U) from residuals e (B, M, U) in noise units (the module docstring)."""
    b, m, u = e.shape
    k = cfg.band_half_width
    win = F.pad(e, (k, k), value=math.nan).unfold(-1, 2 * k + 1, 1)  # (B, M, U, 2k+1)
    local = win.permute(0, 2, 1, 3).reshape(b, u, -1).nanmedian(-1).values  # (B, U)
    kappa = (local / math.log(2)).clamp_min(1.0)
    excised = e.mean(1) > cfg.excise_ratio * kappa
    kept = 1.0 / kappa if cfg.coloured_noise else torch.ones_like(kappa)
    return torch.where(excised, 0.0, kept)[:, None].to(e.dtype)


def too_noisy(w: PreparedWindows, cfg: RobustConfig) -> torch.Tensor:
    """(B,) bool: the window's kept bins are too few, or their noise too far above the floor."""
    if w.bin_weight is None:
        return torch.zeros(w.noise_var.shape, dtype=torch.bool, device=w.noise_var.device)
    beta = w.bin_weight[:, 0]
    kept = beta > 0
    # the median κ: a tone's leakage raises a minority of bins, broadband noise or a wrong model all
    inflation = torch.where(kept, 1 / beta.clamp_min(1e-30), math.nan).nanmedian(-1).values
    return (kept.float().mean(-1) < cfg.min_kept_fraction) | (inflation > cfg.max_noise_inflation)


def _prior(
    loc: MaximumLikelihoodLocalizer, w: PreparedWindows, x_full: torch.Tensor, s: torch.Tensor, floor: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """(the spectrum X − T on the support (B, M, U), β₀ = 1/κ_u with the tones' bins 0 (B, U),
    whether a tone was found (B,), σ̂² (B,): read again without the tones, at least `floor`) from
    the residual of the model S (B, M, U) (`room_noise`)."""
    bins = w.support.bins

    def reread(clean_full: torch.Tensor) -> torch.Tensor:
        return torch.maximum(loc.model.noise_variance(clean_full, bins).to(floor.dtype), floor)

    clean, prior, toned, noise_var = cleaned(x_full, s, bins, w.noise_var, loc.cfg.robust.noise, reread)
    return clean.to(w.spectrum.dtype), prior, toned, noise_var.to(w.noise_var.dtype)


def _weights(
    loc: MaximumLikelihoodLocalizer, w: PreparedWindows, prior: torch.Tensor, position_m: torch.Tensor, s: torch.Tensor
):
    """β (B, 1, U): the prior β₀ (B, U) times `bin_weights` of the residual (of the model S (B, M, U)
    at positions (B, P)) whitened by it."""
    e = residual_power(loc, w, position_m, s) * prior[:, None]
    e = torch.where(prior[:, None] > 0, e, math.nan)  # the tones' bins: out of the local medians
    return prior[:, None] * bin_weights(e, loc.cfg.robust)


def reject_interference(
    loc: MaximumLikelihoodLocalizer, w: PreparedWindows, r: FitResult, grid: torch.Tensor, signals: torch.Tensor
) -> FitResult:
    """Refit the windows of the fit r (after its restart policies) that interference spoils, on the
    coarse grid (B, G, P) (module docstring): r with those windows replaced, `bin_weight` set for all.
    `signals` (B, M, T ≥ N): the recording, for the tones' leakage off the support (`room_noise`)."""
    n = loc.model.n_grid
    x_full = torch.fft.rfft(signals[..., :n].to(w.spectrum.device, torch.float64), dim=-1)
    floor = signals[..., :n].to(x_full.real.dtype).pow(2).mean((-2, -1)) * loc.cfg.noise_floor_rel**2  # as `prepare`
    s = r.model  # S at the estimates, the fit's (one model for both uses: the same positions, yaws, modulation)
    clean, prior, toned, noise_var = _prior(loc, w, x_full, s, floor)
    w0 = w._replace(spectrum=clean, bin_weight=prior[:, None], noise_var=noise_var)
    beta = _weights(loc, w0, prior, r.position_m, s)  # (B, 1, U)
    coloured = (prior != 1).any(-1)
    flagged = (r.status != int(FitStatus.CONVERGED)) | (beta[:, 0] == 0).any(-1) | toned | coloured
    ones = torch.ones_like(beta)
    if w.bin_weight is not None:
        ones = w.bin_weight.clone()
    r.bin_weight = ones
    idx = torch.nonzero(flagged)[:, 0]
    if not len(idx):
        return r
    sub = w0.select(idx)._replace(bin_weight=beta[idx])
    _, sub_cost, evaluations = loc._grid_costs(sub)
    starts = distinct_starts(grid[idx], sub_cost, min(loc.cfg.n_starts, grid.shape[1]), loc.cfg.start_separation_m)
    first = loc._refine(sub, starts, evaluations)
    # once more from there: the tones fitted to a better residual, the weights at the estimate
    s = first.model
    clean, prior, _, noise_var = _prior(loc, sub, x_full[idx], s, floor[idx])
    sub = sub._replace(spectrum=clean, bin_weight=prior[:, None], noise_var=noise_var)
    sub = sub._replace(bin_weight=_weights(loc, sub, prior, first.position_m, s))
    again = loc._refine(sub, first.position_m[:, None].clone(), 0.0)
    for name in ("position_m", "covariance_m2", "status", "cost", "noise_var", "iterations", "residual_ratio", "model"):
        getattr(r, name)[idx] = getattr(again, name).to(getattr(r, name).dtype)
    r.bin_weight[idx] = sub.bin_weight
    r.evaluations += (first.evaluations + again.evaluations) * len(idx) / w.spectrum.shape[0]
    return r
