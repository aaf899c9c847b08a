"""Maximum-likelihood localization by analysis-by-synthesis (estimator 1).

With the room, the drone, the azimuth α and the measured rotor phases known, white
Gaussian sensor noise makes the maximum-likelihood position the least-squares fit of the
forward model to the recording in the rfft bins of one period (`spectral_model`):

    θ̂ = argmin_θ C(θ),   C(θ) = (1/N) Σ_{m,u∈U} w_u |X_mu − S_mu(θ, α; c)|²   (m²·Pa² units).

The long wavelengths (2.4–14.6 m) make C multi-modal on a scale of ≈ λ_min/2, so a coarse
grid (spacing below that, default 0.78 m) picks the basin(s) and Levenberg–Marquardt
refines them on the forward model (forward-difference Jacobian J = ∂S/∂θ):

    (A + λ diag A) δ = g,   A = (1/N) Σ w Re(Jᴴ J),   g = (1/N) Σ w Re(Jᴴ (X − S)).

The covariance is the inverse Fisher information at the estimate, Σ = σ̂² A⁻¹ (m²), with
σ̂² the per-sample noise variance read from the rfft bins outside the model's support.
A window is `ok` only when LM converged and its residual passes a χ² test
(C ≈ σ̂² D with D = M Σ w_u real degrees of freedom): a wrong basin or a room that does
not match the model fails it.

This module is the likelihood and the fit API (`MLConfig`, `MaximumLikelihoodLocalizer.fit`,
`SpectralProblem`: the cost as a least-squares problem); the solver is `lm_solver`, the
coarse grid and the restart policies near walls are `ml_starts`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import NamedTuple

import torch
from rotorloc.models.harness import Estimate
from rotorloc.models.physics.grid_model import grid_model
from rotorloc.models.physics.lm_solver import FitStatus, levenberg_marquardt
from rotorloc.models.physics.ml_starts import (
    Recording,
    apply_restart_policies,
    coarse_grid,
    distinct_starts,
    grid_lines,
    grid_points,
    height_levels,
    inside_walls,
    margin_box,
    outside_grid_margin,
    plan_at_heights,
)
from rotorloc.models.physics.robust_bins import RobustConfig, reject_interference, too_noisy
from rotorloc.models.physics.spectral_model import Modulation, SpectralConfig, SpectralModel, Support
from rotorloc.models.physics.spectral_problem import SpectralProblem
from rotorloc.sim.inference import builds_cache
from rotorloc.sim.scene import Scene

__all__ = [
    "FitResult",
    "FitStatus",
    "MLConfig",
    "MaximumLikelihoodLocalizer",
    "PreparedWindows",
    "SpectralProblem",
    "refusals",
]

BOX_INSET_M = 1e-6  # the LM's box is drawn this far inside the search margin
SeparableImages = tuple[list[int], list[int]]  # (x-wall, y-wall) image indices: `SpectralModel.separable_images`


@dataclass(frozen=True)
class MLConfig:
    """Every knob of the ML fit, by the module that reads it."""

    # -- the allowed positions and the χ² acceptance (this module)
    search_margin_m: float = 0.93  # allowed positions: the paper's grid margin (mic ring 0.9144 m)
    vertical_margin_m: float = 0.3  # 3-D rooms: allowed heights this far from floor and ceiling
    chi2_sigmas: float = 6.0  # residual test: C/(σ̂²D) − 1 > chi2_sigmas · √(2/D) fails
    noise_floor_rel: float = 1e-4  # σ̂ ≥ this × signal RMS (80 dB): float32 rounding, band_tol, and
    # the synthesis' tabulated radiation (residual ≈ 96 dB next to the near-wall ridges)
    fd_step_m: float = 1e-3  # forward-difference Jacobian step (float32: smaller is noisier)
    spectral: SpectralConfig = field(default_factory=lambda: SpectralConfig(tabulated=True))  # as the synthesis
    # -- the coarse grid and the starts (`ml_starts`)
    grid_spacing_m: float = 0.8  # coarse grid (5 × 5, 0.79 m, in the 5 m room); below λ_min/2 ≈ 1.2 m (h = 3 × f_B)
    grid_margin_m: float = 1.0  # coarse-grid starts: this far from every wall. Nearer, the
    # equivalent sources (0.995 m from the body centre) cross the wall and their images pass
    # through a microphone: a 1/d spike in the forward model (≈ 25× the cost at 4.07 m in the
    # 5 m room) that a start beyond it cannot cross
    n_starts: int = 3  # LM runs from the best `n_starts` grid minima at least `start_separation_m` apart
    start_separation_m: float = 0.6  # ≈ λ_min/4: neighbouring points of one basin are one start
    separable_grid: bool = True  # rectangle, first order: the grid from per-axis evaluations
    separable_spacing_m: float = 0.4  # its spacing (9 × 9 in the 5 m room, ≈ 9 pose evaluations)
    grid_height_spacing_m: float = 0.6  # 3-D rooms: grid heights ≤ this apart (≈ λ_min/4: a floor
    # image's path grows by 2Δz)
    grid_height_margin_m: float = 0.5  # … from this far above the floor to as far below the ceiling
    prior_height_offsets_m: tuple[float, ...] = (0.0,)  # 3-D rooms with a height prior
    # (`fit(height_prior_m=)`: the flight controller's barometric height): the grid's heights are
    # the prior plus these instead of floor-to-ceiling levels (±0.2 m as well: no better, 1.5–2×
    # the time); LM then fits z freely
    prior_height_std_m: float = 0.3  # … and the basin is picked by C/σ̂² + ((z − prior)/this)²: the
    # floor and ceiling images make height ≈ H − z a near-twin basin, which the audio alone picks
    # by chance at 20 dB (benchmarks/RESULTS.md, "height prior"); the reported z is the basin's own
    # -- the restart policies (`ml_starts.apply_restart_policies`)
    height_line_m: float = 0.1  # 3-D rooms: every fit's cost is scanned along z at its (x, y) this finely
    height_restarts: int = 2  # … and refitted from the lowest minima of that line off its own basin: the
    # floor and ceiling images repeat C along z every ≈ 0.3 m, and a neighbouring height's basin passes
    # the χ² test (`benchmarks/ml_efficiency_3d.py`, benchmarks/RESULTS.md)
    height_basin_m: float = 0.15  # … the line's points this near the fit's height are its own basin
    wall_restart_m: tuple[float, ...] = (0.935, 0.945, 0.955, 0.97)  # wall distances (`ml_starts.wall_restarts`)
    retry_starts: int = 9  # a refused window is refitted from grid minima n_starts+1 … retry_starts
    # -- Levenberg–Marquardt (`lm_solver`)
    separable_jacobian: bool = True  # … and the Jacobian from the moved wall images only (half a pose)
    max_iterations: int = 30  # trial steps per start
    step_tol_m: float = 1e-5  # converged when the Gauss–Newton step is shorter than this
    step_tol_rel: float = 0.02  # … or than this fraction of the standard error √tr Σ
    stall_accept_rel: float = 0.25  # λ capped with a step below this × √tr Σ: converged
    decrease_tol_chi2: float = 0.02  # … or an accepted step lowered C by < this × σ̂² (and the
    # step is below stall_accept_rel × √tr Σ): the slow crawl of Gauss–Newton along a curved
    # valley at low SNR, where what is left is far below the estimate's own spread
    lambda_init: float = 1e-3
    lambda_factor: float = 4.0
    lambda_max: float = 1e3
    lookahead_dampings: int = 3  # 3-D rooms: a start in a run of rejected steps has its next ≤ 3 dampings'
    # trials evaluated in the call of its current one (`lm_solver._evaluate_trials`: the same path in fewer
    # calls; 0: off). Like the secant test, off in the paper's 2-D fit (its pinned path: tests/test_ml_solver.py)
    race_chi2: float = 50.0  # a start whose cost exceeds the best start's by this × σ̂² stops
    race_predicted: bool = True  # … its cost less the decrease its Gauss–Newton model still predicts
    translation_images_once: bool = True  # 3-D rooms: the images that ride with the body summed once a
    # window, the fit evaluates the others (`SpectralProblem`; 18 of 24 poses' images in the shoebox)
    secant_max_step_m: float = 0.01  # 3-D rooms: after an accepted step this short, the convergence test
    # first from the secant-updated Jacobian, no new poses (`lm_solver`; 0: off); the covariance is then
    # within ≈ 2k|δ| ≤ 5 % of the exact one's. The paper's 2-D fit keeps its pinned path
    # (tests/test_ml_solver.py): its separable Jacobian costs one pose, not three
    # -- the room's other sources (`robust_bins`)
    robust: RobustConfig = field(default_factory=RobustConfig)


@dataclass
class FitResult:
    position_m: torch.Tensor  # (B, P): (x, y), or (x, y, z) in a 3-D room
    covariance_m2: torch.Tensor  # (B, P, P)
    status: torch.Tensor  # (B,) FitStatus values
    cost: torch.Tensor  # (B,) C(θ̂)
    noise_var: torch.Tensor  # (B,) σ̂² per sample
    iterations: torch.Tensor  # (B,)
    evaluations: float  # forward-model poses per window, mean (grid, Jacobians, trial steps)
    residual_ratio: torch.Tensor  # (B,) C / (σ̂² D): ≈ 1 when the model explains the window
    bin_weight: torch.Tensor | None = None  # (B, 1, U) β_u: 1/κ_u, 0 excised (`robust_bins`); None: all 1
    model: torch.Tensor | None = None  # (B, M, U) S(θ̂): the forward model at the estimate (the LM's last)

    def clone(self) -> FitResult:
        """A copy whose tensors are normal ones (from an inference-mode fit: `MaximumLikelihoodLocalizer.fit`)."""
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        return FitResult(**{k: v.clone() if isinstance(v, torch.Tensor) else v for k, v in values.items()})


class PreparedWindows(NamedTuple):
    """A batch of windows in the likelihood's domain (`MaximumLikelihoodLocalizer.prepare`)."""

    azimuth_rad: torch.Tensor  # (B,)
    modulation: Modulation
    support: Support
    spectrum: torch.Tensor  # X (B, M, U) on the support
    noise_var: torch.Tensor  # σ̂² (B,) per sample, floored at `noise_floor_rel`
    bin_weight: torch.Tensor | None = None  # (B, 1, U) β_u per window (`robust_bins`); None: all 1
    height_prior_m: torch.Tensor | None = None  # (B,) the coarse grid's heights around these (3-D rooms)
    height_prior_std_m: torch.Tensor | None = None  # (B,) … and the σ the basin choice gives them
    fixed: torch.Tensor | None = None  # (B, 1, M, U) 3-D: S of the paths that ride with the body (`SpectralProblem`)

    def select(self, idx: torch.Tensor) -> PreparedWindows:
        """Windows idx (Ba,) of the batch, every per-window field with them."""
        mod = self.modulation
        coef = mod.coef[idx] if mod.coef.shape[0] > 1 else mod.coef
        pick = lambda t: None if t is None else t[idx]  # noqa: E731
        return self._replace(
            azimuth_rad=self.azimuth_rad[idx],
            modulation=Modulation(coef, mod.n, mod.n_terms),
            spectrum=self.spectrum[idx],
            noise_var=self.noise_var[idx],
            bin_weight=pick(self.bin_weight),
            height_prior_m=pick(self.height_prior_m),
            height_prior_std_m=pick(self.height_prior_std_m),
            fixed=pick(self.fixed),
        )

    def weights(self, ib: torch.Tensor | None = None) -> torch.Tensor:
        """w_u β_u of windows ib (all: None): (U,) without bin weights, else (Ba, 1, 1, U) (as S (Ba, G, M, U))."""
        if self.bin_weight is None:
            return self.support.weights
        beta = self.bin_weight if ib is None else self.bin_weight[ib]
        return (self.support.weights * beta)[:, None]

    def dof(self, n_mics: int) -> torch.Tensor:
        """D (B,) or scalar: M Σ_u w_u over the bins kept (β_u > 0)."""
        if self.bin_weight is None:
            w = self.support.weights  # (the input's device, never the ambient one: tests/test_device.py)
            return torch.tensor(n_mics * float(w.sum()), dtype=torch.float64, device=w.device)
        return n_mics * (self.support.weights * (self.bin_weight[:, 0] > 0)).sum(-1).double()


class MaximumLikelihoodLocalizer:
    """The `Estimator` of `models.harness`: coarse grid + Levenberg–Marquardt."""

    name = "ml"

    def __init__(self, scene: Scene, cfg: MLConfig = MLConfig()) -> None:
        self.scene, self.cfg = scene, cfg
        self.model = SpectralModel(scene, cfg.spectral)
        self.dtype = cfg.spectral.dtype
        self.device = self.model.st.src_body.device  # the scene tensors': every state of the fit lives there
        room = scene.room
        self.dim = room.dim  # P: the position (x, y), or (x, y, z) in a 3-D room
        heights = None
        if room.is_3d:
            heights = height_levels(room, cfg.grid_height_margin_m, cfg.grid_height_spacing_m, self.dtype, self.device)
        self.grid = coarse_grid(room, cfg.grid_margin_m, cfg.grid_spacing_m, self.dtype, heights, self.device)  # (G, P)
        # (G₀, 2): the plan's points alone (a height prior's grid: `fit(height_prior_m=)`)
        self.plan_grid = coarse_grid(room, cfg.grid_margin_m, cfg.grid_spacing_m, self.dtype, None, self.device)

    # ---- the allowed positions -------------------------------------------------------------
    def _feasible(self, xy: torch.Tensor) -> torch.Tensor:
        room, cfg = self.scene.room, self.cfg
        if room.is_3d:
            return room.contains(xy, margin_m=cfg.search_margin_m, vertical_margin_m=cfg.vertical_margin_m)
        return room.contains(xy, margin_m=cfg.search_margin_m)

    def _box(self) -> tuple[torch.Tensor, torch.Tensor]:
        """(lo, hi) (P,) of the allowed box, 1 µm inside the search margins (computed once: read-only)."""
        if getattr(self, "_box_cache", None) is None:
            self._box_cache = self._allowed_box()
        return self._box_cache

    @builds_cache
    def _allowed_box(self) -> tuple[torch.Tensor, torch.Tensor]:
        room = self.scene.room
        lo, hi = margin_box(room, 0.0, self.dtype, self.device)
        m = self.cfg.search_margin_m
        lo, hi = lo + m + BOX_INSET_M, hi - m - BOX_INSET_M
        if room.is_3d:
            vm = self.cfg.vertical_margin_m + BOX_INSET_M
            lo = torch.cat([lo, torch.tensor([room.floor_m + vm], dtype=lo.dtype, device=lo.device)])
            hi = torch.cat([hi, torch.tensor([room.ceiling_m - vm], dtype=hi.dtype, device=hi.device)])
        return lo, hi

    def inside_walls(self, points: torch.Tensor, margin_m: float) -> torch.Tensor:
        """(…,) bool: positions (…, P) at least `margin_m` inside every wall (`ml_starts.inside_walls`)."""
        return inside_walls(self.scene.room, points, margin_m)

    def _project(self, xy: torch.Tensor) -> torch.Tensor:
        """Clamp to the allowed box (exact for a rectangle: a step past a wall slides along it)."""
        lo, hi = self._box()
        return torch.minimum(torch.maximum(xy, lo), hi)

    def _fd_steps(self, xy: torch.Tensor) -> torch.Tensor:
        """Per-axis forward-difference steps (B, K, P), pointing inward at the boundary."""
        h, p = self.cfg.fd_step_m, xy.shape[-1]
        moved = xy[..., None, :] + h * torch.eye(p, dtype=xy.dtype, device=xy.device)  # (B, K, P, P): + h e_i
        return torch.where(self._feasible(moved), h, -h).to(xy.dtype)  # one feasibility test for every axis

    # ---- the likelihood ----------------------------------------------------------------------
    def _synth(self, xy: torch.Tensor, az: torch.Tensor, mod: Modulation, fold: Support, **paths) -> torch.Tensor:
        """S (B, G, M, U) at positions xy (B, G, P), azimuths az (B,); `paths`: `rfft_model`'s images, direct."""
        poses = torch.cat([xy, az[:, None, None].expand(*xy.shape[:2], 1)], -1)
        return self.model.rfft_model(poses, mod, fold, **paths)

    def _cost(self, x: torch.Tensor, s: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
        # summed in float64: near the optimum a step changes C by ≈ 1e-5 of itself
        r2 = (x[:, None] - s).abs().double() ** 2
        return (w.double() * r2).sum((-2, -1)) / self.model.n_grid

    @staticmethod
    def _jacobian(diffs: list[torch.Tensor], h: torch.Tensor) -> torch.Tensor:
        """J (B, K, M, U, P) from the forward differences of S (B, K, M, U) along each axis (steps h (B, K, P))."""
        return torch.stack([d / h[..., i, None, None] for i, d in enumerate(diffs)], -1)

    def _normal_from_jacobian(
        self, x: torch.Tensor, s0: torch.Tensor, jac: torch.Tensor, w: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """A (B, K, P, P), g (B, K, P) from J (B, K, M, U, P) where S = s0 (B, K, M, U)."""
        wj = w[..., None] * jac  # (B, K, M, U, P)
        a = torch.einsum("bkmui,bkmuj->bkij", wj.conj(), jac).real / self.model.n_grid
        g = torch.einsum("bkmui,bkmu->bki", wj.conj(), x[:, None] - s0).real / self.model.n_grid
        return a, g

    def separable_costs(
        self,
        x: torch.Tensor,
        az: torch.Tensor,
        mod: Modulation,
        fold: Support,
        sep: SeparableImages,
        xs: torch.Tensor,
        ys: torch.Tensor,
        weights: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, float]:
        """(C (B, n_x, n_y) on the grid xs × ys, its cost in whole poses) from n_x + n_y half-pose evaluations.

        S(x_i, y_j) = D + A_i + B_j (direct, x-wall and y-wall images: `SpectralModel.separable_images`),
        so with R = X − D, C_ij = (1/N) Σ w |R − A_i − B_j|² expands into inner products of A, B and R.
        """
        b, model = x.shape[0], self.model
        w = fold.weights if weights is None else weights  # (U,) or (B, 1, 1, U)
        mid = torch.stack([xs.mean(), ys.mean()])

        def poses(vx: torch.Tensor, vy: torch.Tensor) -> torch.Tensor:
            xy = torch.stack(torch.broadcast_tensors(vx, vy), -1).expand(b, -1, 2)
            return torch.cat([xy, az[:, None, None].expand(b, xy.shape[1], 1)], -1)

        d = model.rfft_model(poses(mid[0:1], mid[1:2]), mod, fold, images=[], direct=True)[:, 0]
        a = model.rfft_model(poses(xs, mid[1].expand(len(xs))), mod, fold, images=sep[0], direct=False)
        bb = model.rfft_model(poses(mid[0].expand(len(ys)), ys), mod, fold, images=sep[1], direct=False)
        r = (x - d)[:, None]  # (B, 1, M, U)

        def inner(p: torch.Tensor, q: torch.Tensor) -> torch.Tensor:  # (B, I, M, U), (B, J, M, U)
            return torch.einsum("bimu,bjmu->bij", (w * p).conj(), q).real

        cost = (
            inner(r, r)[:, :, :1]
            + (inner(a, a).diagonal(dim1=1, dim2=2))[:, :, None]
            + (inner(bb, bb).diagonal(dim1=1, dim2=2))[:, None, :]
            - 2 * inner(a, r)
            - 2 * inner(r, bb)
            + 2 * inner(a, bb)
        ) / model.n_grid  # (B, n_x, n_y)
        n_img = len(model.st.image_maps) - 1
        return cost, (len(xs) * len(sep[0]) + len(ys) * len(sep[1])) / n_img

    def _separable_grid(self, w: PreparedWindows, sep: SeparableImages) -> tuple[torch.Tensor, torch.Tensor, float]:
        """The coarse grid (B, G, 2) of a rectangle, its costs (B, G) (∞ outside the margin), their cost in poses."""
        b, room, margin = w.spectrum.shape[0], self.scene.room, self.cfg.grid_margin_m
        xs, ys = grid_lines(room, margin, self.cfg.separable_spacing_m, self.dtype, self.device)
        cost, evaluations = self.separable_costs(
            w.spectrum, w.azimuth_rad, w.modulation, w.support, sep, xs, ys, w.weights()
        )
        grid = grid_points(xs, ys)
        cost = cost.reshape(b, -1)
        cost[:, outside_grid_margin(room, grid, margin)] = math.inf
        return grid.expand(b, *grid.shape), cost, evaluations

    def _grid_costs(self, w: PreparedWindows) -> tuple[torch.Tensor, torch.Tensor, float]:
        """The coarse grid (B, G, P), its costs (B, G) and their cost in poses per window."""
        sep = self.model.separable_images() if self.cfg.separable_grid else None
        if sep is not None:
            return self._separable_grid(w, sep)
        b = w.spectrum.shape[0]
        if w.height_prior_m is not None and self.dim == 3:  # the plan at heights around the prior
            lo, hi = self._box()
            off = torch.tensor(self.cfg.prior_height_offsets_m, dtype=self.dtype, device=self.device)
            z = (w.height_prior_m.to(self.dtype)[:, None] + off).clamp(float(lo[2]), float(hi[2]))  # (B, Z)
            grid = plan_at_heights(self.plan_grid, z)
        else:
            grid, z = self.grid.expand(b, *self.grid.shape), None
            if self.dim == 3:  # floor to ceiling: the plan at every level (`coarse_grid`'s order)
                z = self.grid[: len(self.grid) // len(self.plan_grid), 2].expand(b, -1)
        grouped = None if z is None else grid_model(self, w, self.plan_grid.expand(b, -1, -1), z)
        if grouped is None:
            s, evaluations = self._synth(grid, w.azimuth_rad, w.modulation, w.support), float(grid.shape[1])
        else:
            s, evaluations = grouped[0].flatten(1, 2), grouped[1]
        return grid, self._cost(w.spectrum, s, w.weights()), evaluations

    def prepare(self, signals: torch.Tensor, phases: torch.Tensor, azimuth_rad: torch.Tensor) -> PreparedWindows:
        """A batch of windows in the likelihood's domain: their spectra on the support and noise levels."""
        dt, b = self.dtype, signals.shape[0]
        if signals.shape[-1] < self.model.n_grid:
            raise ValueError(
                f"a window needs at least one period ({self.model.n_grid} samples); got {signals.shape[-1]}"
            )
        az = azimuth_rad.to(dt).reshape(b)
        mod = self.model.modulation(phases.to(dt).expand(b, *phases.shape[-2:]))
        fold = self.model.support(mod.n)
        x, noise_var = self.model.measure(signals, fold.bins)
        power = signals[..., : self.model.n_grid].to(dt).pow(2).mean((-2, -1))
        return PreparedWindows(az, mod, fold, x, torch.maximum(noise_var, power * self.cfg.noise_floor_rel**2))

    # ---- the estimator -------------------------------------------------------------------------
    def fit(
        self,
        signals: torch.Tensor,
        phases: torch.Tensor,
        azimuth_rad: torch.Tensor,
        initial_m: torch.Tensor | None = None,
        bin_weight: torch.Tensor | None = None,
        height_prior_m: torch.Tensor | None = None,
        height_prior_std_m: torch.Tensor | float | None = None,
        prepared: PreparedWindows | None = None,
    ) -> FitResult:
        """signals (B, M, T ≥ N), phases (B, R, N) measured, azimuth_rad (B,).

        `initial_m` (B, K, P) replaces the coarse grid by K given starts (e.g. the truth,
        to separate wrong basins from the local efficiency of the refinement) and skips the
        restart policies and the interference rejection; `bin_weight` (B, 1, U) fixes its β_u.
        `height_prior_m` (B,) (3-D rooms; ignored in 2-D): the coarse grid searches the plan at
        heights around it (`MLConfig.prior_height_offsets_m`) instead of floor to ceiling; the
        refinement fits z from the audio alone, so the prior picks the basin, not the height, by
        cost plus ((z − prior)/`height_prior_std_m`)² (B,) (default `MLConfig.prior_height_std_m`).
        `prepared`: these windows' `prepare` from an earlier fit (a restart's: not computed again).

        Not differentiable: it runs in `torch.inference_mode` (`sim.inference`), and what it returns
        are normal tensors.
        """
        args = (signals, phases, azimuth_rad, initial_m, bin_weight, height_prior_m, height_prior_std_m, prepared)
        if torch.is_inference_mode_enabled():
            return self._fit(*args)
        with torch.inference_mode():
            r = self._fit(*args)
        return r.clone()

    def _fit(
        self,
        signals: torch.Tensor,
        phases: torch.Tensor,
        azimuth_rad: torch.Tensor,
        initial_m: torch.Tensor | None,
        bin_weight: torch.Tensor | None,
        height_prior_m: torch.Tensor | None,
        height_prior_std_m: torch.Tensor | float | None,
        prepared: PreparedWindows | None,
    ) -> FitResult:
        """`fit`, in inference mode."""
        cfg, b = self.cfg, signals.shape[0]
        prior = std = None
        if height_prior_m is not None:
            prior = torch.as_tensor(height_prior_m).reshape(b).to(self.device)
            s = cfg.prior_height_std_m if height_prior_std_m is None else height_prior_std_m
            std = torch.as_tensor(s, dtype=prior.dtype, device=self.device).expand(b).clone()
        w = self.prepare(signals, phases, azimuth_rad) if prepared is None else prepared
        w = SpectralProblem.with_fixed(self, w)._replace(
            bin_weight=bin_weight, height_prior_m=prior, height_prior_std_m=std
        )
        if initial_m is not None:
            return self._refine(w, initial_m.to(self.dtype).reshape(b, -1, self.dim).clone(), 0.0)
        grid, grid_cost, evaluations = self._grid_costs(w)
        starts = distinct_starts(grid, grid_cost, min(cfg.n_starts, grid.shape[1]), cfg.start_separation_m)
        r = self._refine(w, starts, evaluations)
        rec = Recording(signals, phases, azimuth_rad, prior, std, w)
        r = apply_restart_policies(self, r, rec, grid, grid_cost)
        # after the restarts: a wrong basin is left for them to leave, not for the excision to excuse
        return reject_interference(self, w, r, grid, signals) if cfg.robust.enabled else r

    def _refine(self, w: PreparedWindows, starts: torch.Tensor, evaluations: float) -> FitResult:
        """Levenberg–Marquardt from starts (B, K, P); the best start per window, its covariance, the χ² test.

        The best start is the maximum-likelihood basin, converged or not: a converged start
        in a worse basin is not the estimate. With a height prior, the best by cost and prior
        (`MLConfig.prior_height_std_m`); its position is the basin's, not pulled to the prior."""
        b, cfg = starts.shape[0], self.cfg
        sep = self.model.separable_images() if cfg.separable_jacobian else None
        problem = SpectralProblem(self, w, sep)
        lm = levenberg_marquardt(problem, starts, w.noise_var, cfg)
        evaluations = float(evaluations) + problem.poses / b
        score = lm.cost / w.noise_var[:, None]
        if w.height_prior_m is not None and self.dim == 3:  # the basin nearest the prior height
            score = score + ((lm.theta[..., 2] - w.height_prior_m[:, None]) / w.height_prior_std_m[:, None]) ** 2
        pick = score.argmin(1)
        rows = torch.arange(b, device=starts.device)
        pos, cost, a_best, stat = (
            lm.theta[rows, pick],
            lm.cost[rows, pick],
            lm.normal_matrix[rows, pick],
            lm.status[rows, pick],
        )
        dof = w.dof(self.model.st.mics_body.shape[0]).to(cost.device)
        excess = cost / (w.noise_var * dof) - 1
        mismatch = (stat == int(FitStatus.CONVERGED)) & (excess > cfg.chi2_sigmas * torch.sqrt(2 / dof))
        mismatch |= (stat == int(FitStatus.CONVERGED)) & too_noisy(w, cfg.robust)
        stat = torch.where(mismatch, int(FitStatus.RESIDUAL_MISMATCH), stat)
        cov = w.noise_var[:, None, None] * torch.linalg.inv(a_best)
        return FitResult(
            pos,
            cov,
            stat,
            cost,
            w.noise_var,
            lm.iterations[rows, pick],
            evaluations,
            excess + 1,
            w.bin_weight,
            lm.model[rows, pick],
        )

    def estimate(
        self,
        signals: torch.Tensor,
        phases: torch.Tensor,
        azimuth_rad: torch.Tensor,
        height_prior_m: torch.Tensor | None = None,
        height_prior_std_m: torch.Tensor | float | None = None,
    ) -> Estimate:
        with torch.no_grad():
            r = self.fit(
                signals, phases, azimuth_rad, height_prior_m=height_prior_m, height_prior_std_m=height_prior_std_m
            )
        return Estimate(r.position_m, r.covariance_m2, r.status == int(FitStatus.CONVERGED), refusals(r))


def refusals(r: FitResult) -> tuple[str, ...]:
    """Why each window is not ok ("" where it converged): its status and residual ÷ the noise's."""
    return tuple(
        "" if int(s) == int(FitStatus.CONVERGED) else f"{FitStatus(int(s)).name.lower()}, χ²/D {float(q):.2f}"
        for s, q in zip(r.status, r.residual_ratio, strict=True)
    )
