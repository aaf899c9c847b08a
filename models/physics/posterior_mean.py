"""The posterior mean under a uniform prior: the minimum-MSE position where ML's outliers are many.

At 10 dB the exact maximum-likelihood estimate (the exhaustive search of `exhaustive_ml`) is
1.3–1.4 × the Cramér–Rao bound: the noise lifts broad shoulders of the true basin above its
peak and the argmax jumps there. The estimator that minimises the mean squared error averaged
over the prior is the posterior mean; with the room, azimuth and rotor phases known, white
noise of σ̂² per sample and a uniform prior over the allowed box Θ,

    p(θ | x) ∝ exp(−C(θ) / (2σ̂²)),   θ̂ = ∫_Θ θ p(θ | x) dθ,   Σ̂ = ∫_Θ (θ − θ̂)(θ − θ̂)ᵀ p(θ | x) dθ,

C the ML localizer's cost (`ml_estimator`: the time-domain squared error of one period). Σ̂
is the estimate's covariance, outliers included: averaged over the prior E‖θ̂ − θ‖² = E tr Σ̂.

The integrals are sums over a grid of the box (trapezoid weights), in a first-order rectangle
from n_x + n_y half-pose evaluations (`MaximumLikelihoodLocalizer.separable_costs`). A grid of
spacing h integrates a Gaussian of standard deviation σ with a relative error ≈ e^(−2π²σ²/h²)
(1.5e-4 at h = 1.5σ), so h follows the standard deviation of the ML fit's own
covariance along each axis (`grid_per_sigma`). Where one is below `spacings_m[-1]` /
`grid_per_sigma` (high SNR, or an axis pinned by a near wall's image) the ML fit is returned
unchanged: there the posterior is one narrow basin whose mean is the ML estimate to within
its own spread (the measured cut-over: `benchmarks/HISTORY.md`). Rooms that are
not a first-order rectangle get the ML fit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import torch
from rotorloc.models.harness import Estimate
from rotorloc.models.physics.ml_estimator import FitResult, FitStatus, MaximumLikelihoodLocalizer, MLConfig, refusals
from rotorloc.sim.scene import Scene


@dataclass(frozen=True)
class PosteriorConfig:
    ml: MLConfig = field(default_factory=MLConfig)  # the fit whose covariance sets the grid (and the fallback)
    spacings_m: tuple[float, ...] = (0.1, 0.075, 0.05)  # grid spacings, coarsest first
    grid_per_sigma: float = 1.5  # h_k ≤ this × the ML fit's standard deviation along axis k


def trapezoid_log_weights(n_x: int, n_y: int, device=None) -> torch.Tensor:
    """log of the trapezoid rule's weights (n_x · n_y,) float64 over an n_x × n_y grid of the box
    (its edges are half cells), flattened as `meshgrid(…, indexing="ij")`."""
    wx, wy = torch.ones(n_x, dtype=torch.float64, device=device), torch.ones(n_y, dtype=torch.float64, device=device)
    wx[[0, -1]] = wy[[0, -1]] = 0.5
    return (wx[:, None] * wy[None, :]).log().reshape(-1)


class PosteriorMeanLocalizer:
    """The `Estimator` of `models.harness`: ML fit, then the posterior mean where it is broad."""

    name = "mmse"

    def __init__(self, scene: Scene, cfg: PosteriorConfig = PosteriorConfig()) -> None:
        self.scene, self.cfg = scene, cfg
        self.ml = MaximumLikelihoodLocalizer(scene, cfg.ml)
        self.sep = self.ml.model.separable_images()
        if any(b >= a for a, b in zip(cfg.spacings_m, cfg.spacings_m[1:], strict=False)):
            raise ValueError(f"spacings_m must be decreasing, got {cfg.spacings_m}")

    def spacing(self, covariance_m2: torch.Tensor) -> torch.Tensor:
        """Each window's grid spacings (B, 2) m along x, y from the ML covariance (B, 2, 2); 0: ML stands.

        A grid (h_x, h_y) integrates a Gaussian to e^(−2π² Σ_kk / h_k²) (its Fourier transform at
        the reciprocal lattice): each axis' spacing follows that axis' marginal standard deviation."""
        sigma = covariance_m2.double().diagonal(dim1=-2, dim2=-1).clamp(min=0).sqrt()  # (B, 2)
        sigma = torch.where(torch.isfinite(sigma), sigma, math.inf)  # a singular fit: the coarsest grid
        h = torch.zeros_like(sigma)
        for s in reversed(self.cfg.spacings_m):  # the coarsest that resolves the axis wins
            h = torch.where(self.cfg.grid_per_sigma * sigma >= s, s, h)
        return torch.where((h > 0).all(-1, keepdim=True), h, 0.0)

    def posterior(self, signals, phases, azimuth_rad, spacing_m: tuple[float, float]):
        """(mean (B, 2), covariance (B, 2, 2), poses per window) on a grid (h_x, h_y) over the box."""
        if self.sep is None:
            raise ValueError("the gridded posterior needs a first-order rectangular room")
        ml = self.ml
        w = ml.prepare(signals, phases, azimuth_rad)
        az, mod, fold, x, noise_var = w.azimuth_rad, w.modulation, w.support, w.spectrum, w.noise_var
        lo, hi = ml._box()
        n = torch.clamp(
            torch.ceil((hi - lo) / torch.tensor(spacing_m, dtype=lo.dtype, device=lo.device)).long() + 1, min=2
        )
        xs, ys = (
            torch.linspace(float(lo[i]), float(hi[i]), int(n[i]), dtype=ml.dtype, device=lo.device) for i in range(2)
        )
        cost, poses = ml.separable_costs(x, az, mod, fold, self.sep, xs, ys)  # (B, n_x, n_y)
        log_p = -(cost.double() - cost.double().amin((1, 2), keepdim=True)) / (2 * noise_var.double()[:, None, None])
        p = torch.softmax(log_p.flatten(1) + trapezoid_log_weights(len(xs), len(ys), log_p.device), -1)  # (B, G)
        gx, gy = torch.meshgrid(xs.double(), ys.double(), indexing="ij")
        grid = torch.stack([gx.reshape(-1), gy.reshape(-1)], -1)  # (G, 2)
        mean = p @ grid
        d = grid[None] - mean[:, None]
        cov = torch.einsum("bg,bgi,bgj->bij", p, d, d)
        return mean, cov, poses

    def fit(self, signals, phases, azimuth_rad, initial_m: torch.Tensor | None = None) -> FitResult:
        """The ML fit (`MaximumLikelihoodLocalizer.fit`) with position and covariance replaced by the
        posterior's where its grid resolves it; `initial_m` given: the ML fit from those starts only."""
        r = self.ml.fit(signals, phases, azimuth_rad, initial_m)
        if initial_m is not None or self.sep is None:
            return r
        h = self.spacing(r.covariance_m2)
        b = signals.shape[0]
        ph = phases.expand(b, *phases.shape[-2:])
        az = azimuth_rad.reshape(-1).expand(b)
        extra = 0.0
        for hx, hy in {tuple(v) for v in h.tolist() if v[0] > 0}:
            idx = torch.nonzero((h[:, 0] == hx) & (h[:, 1] == hy))[:, 0]
            mean, cov, poses = self.posterior(signals[idx], ph[idx], az[idx], (hx, hy))
            r.position_m[idx] = mean.to(r.position_m.dtype)
            r.covariance_m2[idx] = cov.to(r.covariance_m2.dtype)
            extra += poses * len(idx)
        return replace(r, evaluations=r.evaluations + extra / b)

    def estimate(self, signals: torch.Tensor, phases: torch.Tensor, azimuth_rad: torch.Tensor) -> Estimate:
        with torch.no_grad():
            r = self.fit(signals, phases, azimuth_rad)
        return Estimate(r.position_m, r.covariance_m2, r.status == int(FitStatus.CONVERGED), refusals(r))
