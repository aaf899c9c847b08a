"""The ML localizer's error in the threshold region: the method of interval errors (MIE).

The Cramér–Rao bound is local: it describes errors inside the true basin of the
likelihood. At low SNR the noise can lift another basin — here a wall-image sidelobe of
the ambiguity surface — above the true one, and the ML estimate jumps there. MIE
(Van Trees, Detection, Estimation and Modulation Theory I, §2.4; Richmond 2006) predicts
the resulting MSE from the noiseless problem alone.

For one window with true position θ₀ (azimuth and phases known) the noiseless ambiguity
surface in the estimator's own units (`ml_estimator`: time-domain squared error over one
period, summed over the microphones, m²·Pa² → Pa²) is

    d²(θ) = ‖s(θ₀) − s(θ)‖² = (1/N) Σ_{m,u} w_u |S_mu(θ₀) − S_mu(θ)|².

Its local minima θ_k ≠ θ₀ over the allowed box (the box edge included: the estimator is
box-constrained) are the competing basins. With real white noise n of variance σ² per
sample, the cost C(θ) = ‖s(θ₀) + n − s(θ)‖² prefers θ_k to θ₀ iff
‖Δ_k‖² + 2⟨n, Δ_k⟩ < 0 with Δ_k = s(θ₀) − s(θ_k), and ⟨n, Δ_k⟩ ~ N(0, σ² ‖Δ_k‖²), so

    P_k = Q(‖Δ_k‖ / (2σ)) = ½ erfc(‖Δ_k‖ / (2√2 σ))      (real noise, σ² per sample)

(in the rfft domain each bin's complex noise has variance N σ², and the weighted sum
above gives the same ⟨n, Δ⟩ variance). The predicted MSE of the window is

    MSE ≈ (1 − Σ_k P_k) tr F⁻¹ + Σ_k P_k ‖θ_k − θ₀‖²

(Σ P_k > 1 — the union bound past its use — is renormalised to 1). σ² = P_x 10^(−SNR/10)
with P_x the window's mean-square signal (`sim.noise`, `crb`). At high SNR every P_k
vanishes and the prediction is the bound; the union over pairs makes it an approximation,
neither a bound above nor below.

The same surface gives a Ziv–Zakai lower bound (`ziv_zakai`) and, with the noise projected on
it, the exhaustive-search ML (`exhaustive_ml`); `threshold_report` puts them beside an
efficiency run's errors.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from rotorloc.models.physics.spectral_model import SpectralConfig, SpectralModel
from rotorloc.sim.scene import Scene
from scipy.special import erfc, ndtr


@dataclass(frozen=True)
class ThresholdConfig:
    grid_spacing_m: float = 0.05  # the ambiguity surface's grid over the allowed box (basins ≈ λ_min/2 ≈ 1.2 m)
    search_margin_m: float = 0.93  # the estimator's allowed box (`MLConfig.search_margin_m`)
    true_basin_m: float = 0.15  # local minima nearer the truth than this are its own basin
    batch: int = 16  # windows per forward-model call
    search_draws: int = 128  # noise draws per window of the exhaustive grid-search ML (`exhaustive_ml`)
    search_max_snr_db: float = 30.0  # above, no draw leaves the true basin (none of 128 × 192 at 30 dB)
    mmse_max_snr_db: float = 10.0  # the posterior mean on the grid: resolved (3 cm gives the 5 cm result to 0.2 %)
    spectral: SpectralConfig = SpectralConfig()  # the estimator's likelihood (float32)


def pairwise_error_probability(distance_sq: np.ndarray | float, noise_var: np.ndarray | float) -> np.ndarray:
    """P(C(θ_k) < C(θ₀)) = Q(‖Δ‖/(2σ)) for squared distances ‖Δ‖² (Pa²) and σ² per sample (Pa²)."""
    d = np.sqrt(np.maximum(np.asarray(distance_sq, dtype=float), 0.0))
    sigma = np.sqrt(np.asarray(noise_var, dtype=float))
    return 0.5 * erfc(d / (2 * math.sqrt(2) * sigma))


def squared_distance(s0: torch.Tensor, s: torch.Tensor, w: torch.Tensor, n_grid: int) -> torch.Tensor:
    """(1/N) Σ_{m,u} w_u |S0 − S|² over the last two dims (M, U): the time-domain ‖s0 − s‖²."""
    return (w * (s0 - s).abs().double() ** 2).sum((-2, -1)) / n_grid


def separable_distance(a: torch.Tensor, b: torch.Tensor, w: torch.Tensor, n_grid: int):
    """(d²_ij = ‖a_i + b_j‖² (B, n_x, n_y), (‖a_i‖² (B, n_x), ‖b_j‖² (B, n_y))) in the rfft weighting."""
    wa, wb = (w * a).to(torch.complex128), (w * b).to(torch.complex128)
    aa = (wa.conj() * a).real.sum((-2, -1)) / n_grid
    bb = (wb.conj() * b).real.sum((-2, -1)) / n_grid
    ab = torch.einsum("bimu,bjmu->bij", wa.conj(), b.to(torch.complex128)).real / n_grid
    return aa[:, :, None] + bb[:, None, :] + 2 * ab, (aa, bb)


@dataclass
class Competitors:
    """The noiseless ambiguity surface's other basins, per window (lists of length W)."""

    offsets_m: list[np.ndarray]  # (K_b, 2) θ_k − θ₀
    distance_sq: list[np.ndarray]  # (K_b,) ‖s(θ₀) − s(θ_k)‖² in Pa²
    power: np.ndarray  # (W,) mean-square signal P_x in Pa²
    positions_m: np.ndarray | None = None  # (W, 2) θ₀
    lines: tuple | None = None  # (x grid (n_x,), d²(x_i, y₀) (W, n_x), y grid (n_y,), d²(x₀, y_j) (W, n_y))
    differences: list | None = None  # per batch of windows: `AmbiguitySurface.differences`


class AmbiguitySurface:
    """d²(θ) over the allowed box for windows of known pose, azimuth and phases."""

    def __init__(self, scene: Scene, cfg: ThresholdConfig = ThresholdConfig()) -> None:
        self.scene, self.cfg = scene, cfg
        self.model = SpectralModel(scene, cfg.spectral)
        v = np.asarray(scene.room.vertices_m)
        lo, hi = v.min(0) + cfg.search_margin_m + 1e-6, v.max(0) - cfg.search_margin_m - 1e-6
        n = np.maximum(np.ceil((hi - lo) / cfg.grid_spacing_m).astype(int) + 1, 2)
        dt = cfg.spectral.dtype
        self.xs = torch.linspace(float(lo[0]), float(hi[0]), int(n[0]), dtype=dt)
        self.ys = torch.linspace(float(lo[1]), float(hi[1]), int(n[1]), dtype=dt)
        gx, gy = torch.meshgrid(self.xs, self.ys, indexing="ij")
        self.inside = scene.room.contains(torch.stack([gx, gy], -1).reshape(-1, 2), margin_m=cfg.search_margin_m)
        self.inside = self.inside.reshape(len(self.xs), len(self.ys))

    def _truth(self, positions: torch.Tensor, azimuths: torch.Tensor, phases: torch.Tensor):
        """(S(θ₀) (B, 1, M, U), P_x (B,), w_u (U,), synth: xy (G, 2) → S (B, G, M, U))."""
        m, dt = self.model, self.cfg.spectral.dtype
        b = positions.shape[0]
        mod = m.modulation(phases.to(dt).expand(b, *phases.shape[-2:]))
        self._fold = fold = m.support(mod.n)
        self._mod = mod
        az = azimuths.to(dt)

        def synth(xy: torch.Tensor, **kw) -> torch.Tensor:  # xy (B|1, G, 2)
            xy = xy.to(dt).expand(b, *xy.shape[-2:]) if xy.dim() == 3 else xy.to(dt).expand(b, *xy.shape)
            return m.rfft_model(torch.cat([xy, az[:, None, None].expand(b, xy.shape[1], 1)], -1), mod, fold, **kw)

        s0 = synth(positions[:, None])
        n_mic = m.st.mics_body.shape[0]
        power = squared_distance(s0[:, 0], torch.zeros_like(s0[:, 0]), fold[3], m.n_grid) / (m.n_grid * n_mic)
        return s0, power, fold[3], synth

    def differences(self, positions: torch.Tensor, azimuths: torch.Tensor, phases: torch.Tensor):
        """(a (B, n_x, M, U), b (B, n_y, M, U), w_u (U,), P_x (B,)) with s(θ₀) − s(x_i, y_j) = a_i + b_j.

        First-order rectangle only (`SpectralModel.separable_images`): a_i = A(x₀) − A(x_i) over
        the x-wall images, b_j = B(y₀) − B(y_j) over the y-wall images (the direct path cancels).
        """
        sep = self.model.separable_images()
        if sep is None:
            raise ValueError("the surface's separable differences need a first-order rectangular room")
        _, power, w, synth = self._truth(positions, azimuths, phases)
        p0 = positions
        nx, ny = len(self.xs), len(self.ys)
        line_x = torch.stack([self.xs, torch.zeros(nx, dtype=self.xs.dtype)], -1)[None] + torch.stack(
            [torch.zeros_like(p0[:, 0]), p0[:, 1]], -1
        )[:, None].to(self.xs.dtype)  # (B, n_x, 2): (x_i, y₀)
        line_y = torch.stack([torch.zeros(ny, dtype=self.ys.dtype), self.ys], -1)[None] + torch.stack(
            [p0[:, 0], torch.zeros_like(p0[:, 1])], -1
        )[:, None].to(self.ys.dtype)  # (B, n_y, 2): (x₀, y_j)
        a = synth(p0[:, None], images=sep[0], direct=False) - synth(line_x, images=sep[0], direct=False)
        bb = synth(p0[:, None], images=sep[1], direct=False) - synth(line_y, images=sep[1], direct=False)
        return a, bb, w, power

    def surface(
        self, positions: torch.Tensor, azimuths: torch.Tensor, phases: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, tuple[torch.Tensor, torch.Tensor] | None]:
        """(d² (B, n_x, n_y) in Pa², P_x (B,), lines) for windows (B, 2), (B,), phases (R, N).

        lines = (d²(x_i, y₀) (B, n_x), d²(x₀, y_j) (B, n_y)): the surface on the axis-parallel
        lines through the truth (for the Ziv–Zakai bound); None where S is not separable.

        First-order rectangle: S(x, y) = D + A(x) + B(y) (`SpectralModel.separable_images`), so
        s(θ₀) − s(x_i, y_j) = a_i + b_j and d²_ij = |a_i|² + |b_j|² + 2⟨a_i, b_j⟩ from n_x + n_y
        half-pose evaluations; otherwise every grid pose is evaluated.
        """
        m = self.model
        b = positions.shape[0]
        if m.separable_images() is None:
            s0, power, w, synth = self._truth(positions, azimuths, phases)
            gx, gy = torch.meshgrid(self.xs, self.ys, indexing="ij")
            g = torch.stack([gx.reshape(-1), gy.reshape(-1)], -1)
            d2 = torch.cat([squared_distance(s0, synth(g[i : i + 64]), w, m.n_grid) for i in range(0, len(g), 64)], 1)
            return d2.reshape(b, len(self.xs), len(self.ys)), power, None
        a, bb, w, power = self.differences(positions, azimuths, phases)
        d2, lines = separable_distance(a, bb, w, m.n_grid)
        return d2, power, lines

    def competitors(
        self, positions: torch.Tensor, azimuths: torch.Tensor, phases: torch.Tensor, keep_differences: bool = False
    ) -> Competitors:
        """Local minima of d² over the allowed box other than the true basin, per window.

        `keep_differences` keeps each batch's (a, b, w, P_x) (`differences`) for `exhaustive_ml`."""
        offsets, dists, powers, lx, ly, kept = [], [], [], [], [], []
        for i in range(0, positions.shape[0], self.cfg.batch):
            sl = slice(i, i + self.cfg.batch)
            with torch.no_grad():
                if keep_differences:
                    diff = self.differences(positions[sl], azimuths[sl], phases)
                    kept.append(diff)
                    d2, lines = separable_distance(diff[0], diff[1], diff[2], self.model.n_grid)
                    power = diff[3]
                else:
                    d2, power, lines = self.surface(positions[sl], azimuths[sl], phases)
            if lines is not None:
                lx.append(lines[0].numpy())
                ly.append(lines[1].numpy())
            d2 = torch.where(self.inside, d2, torch.inf)
            padded = torch.nn.functional.pad(d2[:, None], (1, 1, 1, 1), value=math.inf)[:, 0]
            neigh = (
                torch.stack(
                    [
                        padded[:, 1 + dx : padded.shape[1] - 1 + dx, 1 + dy : padded.shape[2] - 1 + dy]
                        for dx in (-1, 0, 1)
                        for dy in (-1, 0, 1)
                        if (dx, dy) != (0, 0)
                    ],
                    0,
                )
                .min(0)
                .values
            )
            is_min = (d2 <= neigh) & torch.isfinite(d2)
            for j in range(d2.shape[0]):
                ix, iy = torch.nonzero(is_min[j], as_tuple=True)
                off = torch.stack([self.xs[ix], self.ys[iy]], -1).double() - positions[i + j].double()
                keep = off.norm(dim=-1) > self.cfg.true_basin_m
                offsets.append(off[keep].numpy())
                dists.append(d2[j, ix, iy][keep].numpy())
            powers.append(power.numpy())
        lines = (
            None
            if not lx
            else (self.xs.double().numpy(), np.concatenate(lx), self.ys.double().numpy(), np.concatenate(ly))
        )
        return Competitors(offsets, dists, np.concatenate(powers), positions.double().numpy(), lines, kept or None)


def interval_error_mse(comp: Competitors, crb_trace_m2: np.ndarray, snr_db: float) -> tuple[np.ndarray, np.ndarray]:
    """(predicted MSE (W,) in m², outlier probability Σ_k P_k (W,), capped at 1) at `snr_db`."""
    noise_var = comp.power * 10.0 ** (-snr_db / 10.0)
    mse, p_out = np.empty(len(crb_trace_m2)), np.empty(len(crb_trace_m2))
    for i, (off, d2) in enumerate(zip(comp.offsets_m, comp.distance_sq, strict=True)):
        p = pairwise_error_probability(d2, noise_var[i]) if len(d2) else np.zeros(0)
        total = p.sum()
        if total > 1:
            p, total = p / total, 1.0
        mse[i] = (1 - total) * crb_trace_m2[i] + (p * (off**2).sum(-1)).sum()
        p_out[i] = total
    return mse, p_out


def _near_integral(v: np.ndarray) -> np.ndarray:
    """∫₀^v u Q(u) du = v² Q(v)/2 + (Φ(v) − ½ − v φ(v))/2 (→ ¼ as v → ∞)."""
    phi = np.exp(-0.5 * v**2) / math.sqrt(2 * math.pi)
    return 0.5 * v**2 * ndtr(-v) + 0.5 * (ndtr(v) - 0.5 - v * phi)


def ziv_zakai(comp: Competitors, info_per_noise: np.ndarray, snr_db: float, near_m: float = 0.1) -> np.ndarray:
    """Per-window terms z (W,) m² whose mean is a Ziv–Zakai lower bound on the prior-averaged MSE.

    The vector ZZB (Bell, Steinberg, Ephraim & Van Trees 1997, eq. 31) for a uniform prior
    over the allowed box Θ, with the offsets δ = h e_k along the axes and no valley filling
    (both only make it weaker, still a bound):

        E‖θ̂ − θ‖² ≥ Σ_k ∫₀^∞ h (1/|Θ|) ∫_{θ, θ+h e_k ∈ Θ} Q(‖s(θ) − s(θ + h e_k)‖ / 2σ) dθ dh,

    Q(d/2σ) the error of the equally likely binary test between θ and θ + h e_k (the pairwise
    probability above). The windows' poses are uniform over Θ, so the θ-integral is their
    mean, taken with each window as either end of the pair: z = ½ Σ_k ∫ |t| Q(d(θ₀ + t e_k)/2σ) dt
    along the line through θ₀ (`AmbiguitySurface.surface`'s lines). Within `near_m` of θ₀
    d² = A_kk t² (A = σ²F, `crb.information_per_noise`) and the integral is closed-form;
    beyond, d² is interpolated from the grid. At high SNR z → 1/F_xx + 1/F_yy ≤ tr F⁻¹: the
    axis-aligned ZZB is the weaker (diagonal) local bound there, but it holds at every SNR.
    """
    if comp.lines is None or comp.positions_m is None:
        raise ValueError("the Ziv–Zakai bound needs the separable surface's lines through the truth")
    sigma = np.sqrt(comp.power * 10.0 ** (-snr_db / 10.0))[:, None]  # (W, 1)
    z = np.zeros(len(comp.power))
    for k, (grid, line) in enumerate(((comp.lines[0], comp.lines[1]), (comp.lines[2], comp.lines[3]))):
        x0 = comp.positions_m[:, k : k + 1]  # (W, 1)
        kq = np.sqrt(info_per_noise[:, k, k])[:, None] / (2 * sigma)  # Q(kq |t|) near θ₀
        c_hi, c_lo = np.minimum(near_m, grid[-1] - x0), np.minimum(near_m, x0 - grid[0])
        z += (0.5 * (_near_integral(kq * np.maximum(c_hi, 0)) + _near_integral(kq * np.maximum(c_lo, 0))) / kq**2)[:, 0]
        step = (grid[1] - grid[0]) / 20
        fine = np.arange(grid[0], grid[-1] + step / 2, step)  # (F,)
        d2 = np.stack([np.interp(fine, grid, row) for row in line])  # (W, F)
        t = np.abs(fine[None] - x0)
        q = 0.5 * erfc(np.sqrt(np.maximum(d2, 0)) / (2 * math.sqrt(2) * sigma))
        z += 0.5 * (np.where(t >= near_m, t * q, 0.0)).sum(-1) * step
    return z
