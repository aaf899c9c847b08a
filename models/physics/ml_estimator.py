"""Maximum-likelihood localization by analysis-by-synthesis (issue 5, estimator 1).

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
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import IntEnum

import torch
from rotorloc.models.harness import Estimate
from rotorloc.models.physics.spectral_model import Modulation, SpectralConfig, SpectralModel
from rotorloc.sim.scene import Scene


class FitStatus(IntEnum):
    CONVERGED = 0
    MAX_ITERATIONS = 1  # still moving after `max_iterations`
    STALLED = 2  # λ grew past `lambda_max` with a step still larger than the tolerance
    RESIDUAL_MISMATCH = 3  # converged, but the residual is inconsistent with the noise (χ² test)


@dataclass(frozen=True)
class MLConfig:
    grid_spacing_m: float = 0.8  # coarse grid (5 × 5, 0.79 m, in the 5 m room); below λ_min/2 ≈ 1.2 m (h = 3 × f_B)
    search_margin_m: float = 0.93  # allowed positions: the paper's grid margin (mic ring 0.9144 m)
    grid_margin_m: float = 1.0  # coarse-grid starts: this far from every wall. Nearer, the
    # equivalent sources (0.995 m from the body centre) cross the wall and their images pass
    # through a microphone: a 1/d spike in the forward model (≈ 25× the cost at 4.07 m in the
    # 5 m room) that a start beyond it cannot cross
    n_starts: int = 3  # LM runs from the best `n_starts` grid minima at least `start_separation_m` apart
    start_separation_m: float = 0.6  # ≈ λ_min/4: neighbouring points of one basin are one start
    wall_restart_m: tuple[float, ...] = (0.935, 0.945, 0.955, 0.97)  # see `_wall_restarts`
    retry_starts: int = 9  # a refused window is refitted from grid minima n_starts+1 … retry_starts
    race_chi2: float = 50.0  # a start whose cost exceeds the best start's by this × σ̂² stops
    race_predicted: bool = True  # … its cost less the decrease its Gauss–Newton model still predicts
    separable_grid: bool = True  # rectangle, first order: the grid from per-axis evaluations
    separable_spacing_m: float = 0.4  # its spacing (9 × 9 in the 5 m room, ≈ 9 pose evaluations)
    separable_jacobian: bool = True  # … and the Jacobian from the moved wall images only (half a pose)
    max_iterations: int = 30  # trial steps per start
    step_tol_m: float = 1e-5  # converged when the Gauss–Newton step is shorter than this
    step_tol_rel: float = 0.02  # … or than this fraction of the standard error √tr Σ
    stall_accept_rel: float = 0.25  # λ capped with a step below this × √tr Σ: converged
    decrease_tol_chi2: float = 0.02  # … or an accepted step lowered C by < this × σ̂² (and the
    # step is below stall_accept_rel × √tr Σ): the slow crawl of Gauss–Newton along a curved
    # valley at low SNR, where what is left is far below the estimate's own spread
    fd_step_m: float = 1e-3  # forward-difference Jacobian step (float32: smaller is noisier)
    lambda_init: float = 1e-3
    lambda_factor: float = 4.0
    lambda_max: float = 1e3
    chi2_sigmas: float = 6.0  # residual test: C/(σ̂²D) − 1 > chi2_sigmas · √(2/D) fails
    noise_floor_rel: float = 1e-4  # σ̂ ≥ this × signal RMS (80 dB): float32 rounding, band_tol, and
    # the synthesis' tabulated radiation (residual ≈ 96 dB next to the near-wall ridges)
    spectral: SpectralConfig = field(default_factory=lambda: SpectralConfig(tabulated=True))  # as the synthesis


@dataclass
class FitResult:
    position_m: torch.Tensor  # (B, 2)
    covariance_m2: torch.Tensor  # (B, 2, 2)
    status: torch.Tensor  # (B,) FitStatus values
    cost: torch.Tensor  # (B,) C(θ̂)
    noise_var: torch.Tensor  # (B,) σ̂² per sample
    iterations: torch.Tensor  # (B,)
    evaluations: float  # forward-model poses per window, mean (grid, Jacobians, trial steps)
    residual_ratio: torch.Tensor  # (B,) C / (σ̂² D): ≈ 1 when the model explains the window


class MaximumLikelihoodLocalizer:
    """The `Estimator` of `models.harness`: coarse grid + Levenberg–Marquardt."""

    name = "ml"

    def __init__(self, scene: Scene, cfg: MLConfig = MLConfig()) -> None:
        self.scene, self.cfg = scene, cfg
        self.model = SpectralModel(scene, cfg.spectral)
        self.dtype = cfg.spectral.dtype
        self.grid = self._coarse_grid()  # (G, 2)

    def _feasible(self, xy: torch.Tensor) -> torch.Tensor:
        return self.scene.room.contains(xy, margin_m=self.cfg.search_margin_m)

    def _coarse_grid(self) -> torch.Tensor:
        v = torch.tensor(self.scene.room.vertices_m, dtype=self.dtype)
        lo, hi = (
            v.min(0).values + self.cfg.grid_margin_m,
            v.max(0).values - self.cfg.grid_margin_m,
        )
        n = torch.clamp(torch.ceil((hi - lo) / self.cfg.grid_spacing_m).long() + 1, min=2)
        gx, gy = torch.meshgrid(
            torch.linspace(lo[0], hi[0], int(n[0]), dtype=self.dtype),
            torch.linspace(lo[1], hi[1], int(n[1]), dtype=self.dtype),
            indexing="ij",
        )
        pts = torch.stack([gx.reshape(-1), gy.reshape(-1)], -1)
        pts = pts[self.scene.room.contains(pts, margin_m=self.cfg.grid_margin_m - 1e-6)]
        if not len(pts):
            raise ValueError(
                f"no feasible coarse-grid point in room {self.scene.room.name!r} "
                f"at grid margin {self.cfg.grid_margin_m} m"
            )
        return pts

    # ---- the likelihood ----------------------------------------------------------------------
    def _synth(self, xy: torch.Tensor, az: torch.Tensor, mod: Modulation, fold: tuple, **paths) -> torch.Tensor:
        """S (B, G, M, U) at positions xy (B, G, 2), azimuths az (B,); `paths`: `rfft_model`'s images, direct."""
        poses = torch.cat([xy, az[:, None, None].expand(*xy.shape[:2], 1)], -1)
        return self.model.rfft_model(poses, mod, fold, **paths)

    def _cost(self, x: torch.Tensor, s: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
        # summed in float64: near the optimum a step changes C by ≈ 1e-5 of itself
        r2 = (x[:, None] - s).abs().double() ** 2
        return (w.double() * r2).sum((-2, -1)) / self.model.n_grid

    def _normal_equations(self, x, s0, dx, dy, h, w) -> tuple[torch.Tensor, torch.Tensor]:
        """A (B, K, 2, 2), g (B, K, 2) from the forward differences dx, dy of S (steps h (B, K, 2))."""
        jac = torch.stack([dx / h[..., 0, None, None], dy / h[..., 1, None, None]], -1)
        wj = w[:, None] * jac  # (B, K, M, U, 2)
        a = torch.einsum("bkmui,bkmuj->bkij", wj.conj(), jac).real / self.model.n_grid
        g = torch.einsum("bkmui,bkmu->bki", wj.conj(), x[:, None] - s0).real / self.model.n_grid
        return a, g

    def _distinct_starts(self, grid: torch.Tensor, cost: torch.Tensor, k: int) -> torch.Tensor:
        """The k lowest-cost grid points (B, k, 2), each ≥ `start_separation_m` from those before.

        Where fewer distinct points exist the last one is repeated (a duplicate start ends
        where its twin does)."""
        cost = cost.clone()
        starts = []
        for _ in range(k):
            j = cost.argmin(1)  # (B,)
            p = grid[torch.arange(grid.shape[0]), j]  # (B, 2)
            if starts:
                p = torch.where(torch.isinf(cost.min(1).values)[:, None], starts[-1], p)
            starts.append(p)
            near = (grid - p[:, None]).norm(dim=-1) < self.cfg.start_separation_m
            cost = torch.where(near, torch.inf, cost)
        return torch.stack(starts, 1).clone()

    def _box(self) -> tuple[torch.Tensor, torch.Tensor]:
        """(lo, hi) (2,) of the allowed box, 1 µm inside the search margin."""
        v = torch.tensor(self.scene.room.vertices_m, dtype=self.dtype)
        eps = 1e-6
        return v.min(0).values + self.cfg.search_margin_m + eps, v.max(0).values - self.cfg.search_margin_m - eps

    def _project(self, xy: torch.Tensor) -> torch.Tensor:
        """Clamp to the allowed box (exact for a rectangle: a step past a wall slides along it)."""
        lo, hi = self._box()
        return torch.minimum(torch.maximum(xy, lo), hi)

    def _wall_restarts(self, xy: torch.Tensor, every_wall: bool = False) -> torch.Tensor:
        """Starts (B, K, 2) at wall distances `wall_restart_m` along the nearest wall's normal
        (`every_wall`: along each wall's, (B, W·K, 2)).

        The equivalent sources reach 0.995 m from the body centre: within ≈ 0.955 m of a wall
        the image of a source passes through a microphone where their body-frame offsets
        mirror, a 1/d ridge parallel to the wall that Levenberg–Marquardt cannot cross. A fit
        that fails near a wall is restarted on both sides of those ridges."""
        walls = self.scene.room.walls()
        a = torch.tensor([w[0] for w in walls], dtype=xy.dtype)  # (W, 2)
        n = torch.tensor([w[2] for w in walls], dtype=xy.dtype)  # (W, 2) outward
        dist_in = -((xy[:, None, :] - a) * n).sum(-1)  # (B, W)
        d = torch.tensor(self.cfg.wall_restart_m, dtype=xy.dtype)  # (K,)
        if every_wall:
            shift = (dist_in[..., None] - d)[..., None] * n[None, :, None, :]  # (B, W, K, 2)
            return (xy[:, None, None, :] + shift).reshape(xy.shape[0], -1, 2)
        j = dist_in.argmin(1)
        shift = (dist_in.gather(1, j[:, None]) - d[None, :])[..., None] * n[j][:, None, :]  # (B, K, 2)
        return xy[:, None, :] + shift

    def _fd_steps(self, xy: torch.Tensor) -> torch.Tensor:
        """Per-axis forward-difference steps (B, K, 2), pointing inward at the boundary."""
        h = self.cfg.fd_step_m
        steps = []
        for i in range(2):
            e = torch.zeros_like(xy)
            e[..., i] = h
            steps.append(torch.where(self._feasible(xy + e), h, -h))
        return torch.stack(steps, -1).to(xy.dtype)

    def separable_costs(self, x, az, mod, fold, sep, xs, ys) -> tuple[torch.Tensor, float]:
        """(C (B, n_x, n_y) on the grid xs × ys, its cost in whole poses) from n_x + n_y half-pose evaluations.

        S(x_i, y_j) = D + A_i + B_j (direct, x-wall and y-wall images: `SpectralModel.separable_images`),
        so with R = X − D, C_ij = (1/N) Σ w |R − A_i − B_j|² expands into inner products of A, B and R.
        """
        b, model, w = x.shape[0], self.model, fold[3]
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

    def _separable_grid(self, x, az, mod, fold, sep) -> tuple[torch.Tensor, torch.Tensor, float]:
        """The coarse grid (B, G, 2), its costs (B, G) (∞ outside the grid margin) and their cost in poses."""
        b, dt, sp = x.shape[0], self.dtype, self.cfg.separable_spacing_m
        v = torch.tensor(self.scene.room.vertices_m, dtype=dt)
        lo, hi = v.min(0).values + self.cfg.grid_margin_m, v.max(0).values - self.cfg.grid_margin_m
        n = torch.clamp(torch.ceil((hi - lo) / sp).long() + 1, min=2)
        xs = torch.linspace(lo[0], hi[0], int(n[0]), dtype=dt)
        ys = torch.linspace(lo[1], hi[1], int(n[1]), dtype=dt)
        cost, evaluations = self.separable_costs(x, az, mod, fold, sep, xs, ys)
        gx, gy = torch.meshgrid(xs, ys, indexing="ij")
        grid = torch.stack([gx.reshape(-1), gy.reshape(-1)], -1)
        cost = cost.reshape(b, -1)
        bad = ~self.scene.room.contains(grid, margin_m=self.cfg.grid_margin_m - 1e-6)
        cost[:, bad] = math.inf
        return grid.expand(b, *grid.shape), cost, evaluations

    def prepare(self, signals: torch.Tensor, phases: torch.Tensor, azimuth_rad: torch.Tensor):
        """(azimuths (B,), modulation, support `fold`, X (B, M, U), σ̂² (B,)) of a batch of windows."""
        dt, b = self.dtype, signals.shape[0]
        if signals.shape[-1] < self.model.n_grid:
            raise ValueError(
                f"a window needs at least one period ({self.model.n_grid} samples); got {signals.shape[-1]}"
            )
        az = azimuth_rad.to(dt).reshape(b)
        mod = self.model.modulation(phases.to(dt).expand(b, *phases.shape[-2:]))
        fold = self.model.support(mod.n)
        x, noise_var = self.model.measure(signals, fold[0])
        power = signals[..., : self.model.n_grid].to(dt).pow(2).mean((-2, -1))
        return az, mod, fold, x, torch.maximum(noise_var, power * self.cfg.noise_floor_rel**2)

    # ---- the estimator -------------------------------------------------------------------------
    def fit(
        self,
        signals: torch.Tensor,
        phases: torch.Tensor,
        azimuth_rad: torch.Tensor,
        initial_m: torch.Tensor | None = None,
    ) -> FitResult:
        """signals (B, M, T ≥ N), phases (B, R, N) measured, azimuth_rad (B,).

        `initial_m` (B, K, 2) replaces the coarse grid by K given starts (e.g. the truth,
        to separate wrong basins from the local efficiency of the refinement).
        """
        cfg, dt = self.cfg, self.dtype
        b = signals.shape[0]
        az, mod, fold, x, noise_var = self.prepare(signals, phases, azimuth_rad)
        w = fold[3]

        # coarse grid: the best n_starts basins per window
        sep = self.model.separable_images() if cfg.separable_grid else None
        if initial_m is not None:
            grid = initial_m.to(dt).reshape(b, -1, 2)
            cost_grid = torch.zeros(b, grid.shape[1], dtype=torch.float64)
            evaluations = 0.0
        elif sep is None:
            grid = self.grid.expand(b, *self.grid.shape)
            cost_grid = self._cost(x, self._synth(grid, az, mod, fold), w)  # (B, G)
            evaluations = grid.shape[1]
        else:
            grid, cost_grid, evaluations = self._separable_grid(x, az, mod, fold, sep)
        if initial_m is not None:
            xy = grid.clone()
        else:
            xy = self._distinct_starts(grid, cost_grid, min(cfg.n_starts, grid.shape[1]))
        lm_sep = self.model.separable_images() if cfg.separable_jacobian else None
        lm = _LevenbergMarquardt(self, x, az, mod, fold, noise_var, lm_sep)
        xy, c0, a_mat, status, iters = lm.run(xy)
        evaluations = float(evaluations) + lm.poses / b

        # the best start per window (the maximum-likelihood basin, converged or not: a
        # converged start in a worse basin is not the estimate), its covariance, the χ² test
        pick = c0.argmin(1)
        rows = torch.arange(b)
        pos, cost, a_best, stat = (
            xy[rows, pick],
            c0[rows, pick],
            a_mat[rows, pick],
            status[rows, pick],
        )
        dof = self.model.st.mics_body.shape[0] * float(w.sum())
        excess = cost / (noise_var * dof) - 1
        mismatch = (stat == int(FitStatus.CONVERGED)) & (excess > cfg.chi2_sigmas * math.sqrt(2 / dof))
        stat = torch.where(mismatch, int(FitStatus.RESIDUAL_MISMATCH), stat)
        cov = noise_var[:, None, None] * torch.linalg.inv(a_best)
        result = FitResult(pos, cov, stat, cost, noise_var, iters[rows, pick], evaluations, excess + 1)
        if initial_m is None and cfg.wall_restart_m:
            result = self._restart_near_walls(result, signals, phases, azimuth_rad)
        if initial_m is None and cfg.retry_starts > cfg.n_starts:
            redo = torch.nonzero(result.status != int(FitStatus.CONVERGED))[:, 0]
            if len(redo):
                starts = self._distinct_starts(grid[redo], cost_grid[redo], cfg.retry_starts)[:, cfg.n_starts :]
                result = self._keep_better(result, redo, signals, phases, azimuth_rad, starts)
        if initial_m is None and cfg.wall_restart_m:
            # still refused: the truth may lie past a near-wall ridge of a wall the fit never
            # came near (the coarse grid keeps 1 m from the walls) — restart beside every wall
            redo = torch.nonzero(result.status != int(FitStatus.CONVERGED))[:, 0]
            if len(redo):
                starts = self._wall_restarts(result.position_m[redo], every_wall=True)
                result = self._keep_better(result, redo, signals, phases, azimuth_rad, starts)
        return result

    def _keep_better(self, r: FitResult, redo, signals, phases, azimuth_rad, starts) -> FitResult:
        """Refit windows `redo` from `starts` (len(redo), K, 2); keep each window's lower cost."""
        ph = phases.expand(signals.shape[0], *phases.shape[-2:])[redo]
        again = self.fit(signals[redo], ph, azimuth_rad.reshape(-1)[redo], starts)
        better = again.cost < r.cost[redo]
        idx = redo[better]
        for name in ("position_m", "covariance_m2", "status", "cost", "noise_var", "iterations", "residual_ratio"):
            getattr(r, name)[idx] = getattr(again, name)[better].to(getattr(r, name).dtype)
        r.evaluations += again.evaluations * len(redo) / signals.shape[0]
        return r

    def _restart_near_walls(self, r: FitResult, signals, phases, azimuth_rad) -> FitResult:
        """Refit the windows that ended near a wall from `_wall_restarts`; keep the better fit.

        (All of them, not only the refused: a fit stuck behind a ridge can pass the χ² test
        at low SNR.)"""
        near = ~self.scene.room.contains(r.position_m, margin_m=max(self.cfg.wall_restart_m) + 0.02)
        redo = torch.nonzero(near)[:, 0]
        if not len(redo):
            return r
        return self._keep_better(r, redo, signals, phases, azimuth_rad, self._wall_restarts(r.position_m[redo]))

    def estimate(self, signals: torch.Tensor, phases: torch.Tensor, azimuth_rad: torch.Tensor) -> Estimate:
        with torch.no_grad():
            r = self.fit(signals, phases, azimuth_rad)
        return Estimate(r.position_m, r.covariance_m2, r.status == int(FitStatus.CONVERGED), refusals(r))


def refusals(r: FitResult) -> tuple[str, ...]:
    """Why each window is not ok ("" where it converged): its status and residual ÷ the noise's."""
    return tuple(
        "" if int(s) == int(FitStatus.CONVERGED) else f"{FitStatus(int(s)).name.lower()}, χ²/D {float(q):.2f}"
        for s, q in zip(r.status, r.residual_ratio, strict=True)
    )


class _LevenbergMarquardt:
    """Box-constrained Levenberg–Marquardt from K starts per window, raced.

    One iteration per active start: the Jacobian where the point moved (a rejected step
    leaves it valid: the damping grows and the same normal equations are solved again), the
    convergence test at the current point, then one damped trial step (one pose). In a
    first-order rectangle S = D + A(x) + B(y) (`SpectralModel.separable_images`): ∂S/∂x
    needs only the x-wall images at x + h, ∂S/∂y the y-wall images at y + h — one pose for
    the Jacobian instead of two.
    """

    def __init__(self, loc: MaximumLikelihoodLocalizer, x, az, mod: Modulation, fold, noise_var, sep) -> None:
        self.loc, self.x, self.az, self.mod, self.fold, self.noise_var, self.sep = loc, x, az, mod, fold, noise_var, sep
        self.w = fold[3]
        self.poses = 0.0  # forward-model poses evaluated, summed over windows
        if sep is not None:
            n_img = len(loc.model.st.image_maps) - 1
            self.frac = (len(sep[0]) / n_img, len(sep[1]) / n_img)
            pose = torch.cat([torch.zeros(x.shape[0], 1, 2, dtype=loc.dtype), az[:, None, None]], -1)
            self.direct = loc.model.rfft_model(pose, mod, fold, images=[], direct=True)  # (B, 1, M, U)

    def _mod(self, ib: torch.Tensor) -> Modulation:
        m = self.mod
        return Modulation(m.coef[ib] if m.coef.shape[0] > 1 else m.coef, m.n, m.n_terms)

    def _part(self, xy: torch.Tensor, ib: torch.Tensor, axis: int) -> torch.Tensor:
        """The axis' wall images' S (Ba, G, M, U) at xy (Ba, G, 2) of windows ib."""
        self.poses += self.frac[axis] * xy.shape[0] * xy.shape[1]
        return self.loc._synth(xy, self.az[ib], self._mod(ib), self.fold, images=self.sep[axis], direct=False)

    def _evaluate(self, xy: torch.Tensor, ib: torch.Tensor):
        """(S (Ba, G, M, U), its (A, B) parts or None) at xy (Ba, G, 2) of windows ib."""
        if self.sep is None:
            self.poses += xy.shape[0] * xy.shape[1]
            return self.loc._synth(xy, self.az[ib], self._mod(ib), self.fold), None
        pa, pb = self._part(xy, ib, 0), self._part(xy, ib, 1)
        return self.direct[ib] + pa + pb, (pa, pb)

    def _jacobian(self, xy, s0, parts, ib):
        """A, g (Ba, 1, 2, 2), (Ba, 1, 2) at xy (Ba, 1, 2) with S = s0 there."""
        loc = self.loc
        h = loc._fd_steps(xy)
        ex, ey = torch.zeros_like(xy), torch.zeros_like(xy)
        ex[..., 0], ey[..., 1] = h[..., 0], h[..., 1]
        if parts is None:
            self.poses += 2 * xy.shape[0]
            sxy = loc._synth(torch.cat([xy + ex, xy + ey], 1), self.az[ib], self._mod(ib), self.fold)
            dx, dy = sxy[:, :1] - s0, sxy[:, 1:] - s0
        else:
            dx, dy = self._part(xy + ex, ib, 0) - parts[0], self._part(xy + ey, ib, 1) - parts[1]
        return loc._normal_equations(self.x[ib], s0, dx, dy, h, self.w)

    def run(self, xy: torch.Tensor):
        """(positions, costs, normal matrices A, statuses, iterations), each (B, K, …), from starts xy (B, K, 2)."""
        loc, cfg, nv = self.loc, self.loc.cfg, self.noise_var
        b, k = xy.shape[:2]
        dt = loc.dtype
        rows = torch.arange(b)[:, None].expand(b, k).reshape(-1)
        s0, parts = self._evaluate(xy.reshape(b * k, 1, 2), rows)
        s0 = s0.reshape(b, k, *s0.shape[2:])
        parts = None if parts is None else [p.reshape(b, k, *p.shape[2:]) for p in parts]
        c0 = loc._cost(self.x, s0, self.w)
        lam = torch.full((b, k), cfg.lambda_init, dtype=dt)
        status = torch.full((b, k), int(FitStatus.MAX_ITERATIONS))
        iters = torch.zeros(b, k, dtype=torch.long)
        active = torch.ones(b, k, dtype=torch.bool)
        stale = torch.ones(b, k, dtype=torch.bool)  # the point moved since its Jacobian
        last_decrease = torch.full((b, k), math.inf, dtype=torch.float64)  # σ̂² units
        a_mat = torch.zeros(b, k, 2, 2, dtype=dt)
        g_vec = torch.zeros(b, k, 2, dtype=dt)
        ahead = torch.zeros(b, k, dtype=torch.float64)  # decrease the quadratic model still predicts
        lo, hi = loc._box()
        for _ in range(cfg.max_iterations):
            jb, jk = torch.nonzero(active & stale, as_tuple=True)
            if len(jb):
                pj = None if parts is None else (parts[0][jb, jk][:, None], parts[1][jb, jk][:, None])
                a, g = self._jacobian(xy[jb, jk][:, None], s0[jb, jk][:, None], pj, jb)
                a_mat[jb, jk], g_vec[jb, jk] = a[:, 0], g[:, 0]
                stale[jb, jk] = False
            ib, ik = torch.nonzero(active, as_tuple=True)
            if not len(ib):
                break
            a, g, at = a_mat[ib, ik], g_vec[ib, ik], xy[ib, ik]
            # converged: the undamped Gauss–Newton step from here is negligible against the
            # estimate's own standard error √tr Σ (the forward-difference Jacobian's O(h)
            # error leaves a spurious step of that relative size); at a wall of the allowed
            # box only the inward part of the step counts (a constrained optimum: KKT)
            gn = torch.linalg.solve(a, g[..., None])[..., 0]
            gn = torch.where(((at <= lo + 2e-6) & (gn < 0)) | ((at >= hi - 2e-6) & (gn > 0)), 0.0, gn)
            std = torch.sqrt(nv[ib] * torch.linalg.inv(a).diagonal(dim1=-2, dim2=-1).sum(-1))
            if cfg.race_predicted:  # gᵀA⁻¹g: C(θ) − min of the Gauss–Newton model
                ahead[ib, ik] = (g * torch.linalg.solve(a, g[..., None])[..., 0]).sum(-1).clamp(min=0).double()
            small = gn.norm(dim=-1) < torch.clamp(cfg.stall_accept_rel * std, min=10 * cfg.step_tol_m)
            # (floored at 10 × step_tol_m: noiseless, σ̂ sits at the noise floor and the float32
            # forward-difference Jacobian leaves steps of a few µm)
            done = (gn.norm(dim=-1) < torch.clamp(cfg.step_tol_rel * std, min=cfg.step_tol_m)) | (
                small & (last_decrease[ib, ik] < cfg.decrease_tol_chi2)
            )
            status[ib[done], ik[done]] = int(FitStatus.CONVERGED)
            active[ib[done], ik[done]] = False
            keep = ~done
            ib, ik, a, g, small = ib[keep], ik[keep], a[keep], g[keep], small[keep]
            if not len(ib):
                break
            # one damped trial step, clamped to the allowed box
            xa = xy[ib, ik][:, None]
            damp = a + lam[ib, ik][:, None, None] * torch.diag_embed(torch.diagonal(a, dim1=-2, dim2=-1))
            step = torch.linalg.solve(damp, g[..., None])[..., 0]  # (Ba, 2)
            trial = loc._project(xa + step[:, None])
            inside = loc._feasible(trial)
            trial = torch.where(inside[..., None], trial, xa)
            st_, pt = self._evaluate(trial, ib)
            ct = loc._cost(self.x[ib], st_, self.w)[:, 0]
            better = inside[:, 0] & (ct < c0[ib, ik])
            bb, bk = ib[better], ik[better]
            last_decrease[bb, bk] = ((c0[bb, bk] - ct[better]) / nv[bb]).double()
            ahead[bb, bk] = (ahead[bb, bk] - (c0[bb, bk] - ct[better]).double()).clamp(min=0)
            xy[bb, bk], s0[bb, bk], c0[bb, bk] = trial[better, 0], st_[better, 0], ct[better]
            if parts is not None:
                parts[0][bb, bk], parts[1][bb, bk] = pt[0][better, 0], pt[1][better, 0]
            stale[bb, bk] = True
            lam[ib, ik] = torch.where(better, lam[ib, ik] / cfg.lambda_factor, lam[ib, ik] * cfg.lambda_factor)
            iters[ib, ik] += 1
            # no descent left (λ at its cap): a minimum to within the Jacobian's accuracy if
            # the remaining step is small against the standard error, else stalled
            capped = ~better & (lam[ib, ik] > cfg.lambda_max)
            for flag, st in ((capped & small, FitStatus.CONVERGED), (capped & ~small, FitStatus.STALLED)):
                status[ib[flag], ik[flag]] = int(st)
                active[ib[flag], ik[flag]] = False
            # race: a start in a basin already worse than the best by race_chi2 stops there
            # (with race_predicted, even after the decrease its quadratic model still expects:
            # a start still far from its own minimum is not yet behind)
            reach = c0.double() - ahead
            behind = (reach - c0.double().min(1, keepdim=True).values) / nv[:, None] > cfg.race_chi2
            active &= ~behind
        return xy, c0, a_mat, status, iters
