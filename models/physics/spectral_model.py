"""The forward model in the likelihood's domain: real-FFT bins of one signal period.

A window is T_p-periodic (`sim.synthesis`): p_m(t) = Re Σ_q P_mq exp(i 2π q t / T_p). Its
first N = samples-per-period samples have the real FFT (unnormalised, as `torch.fft.rfft`)

    S_mu = (N/2) [ Σ_{q ≡ u} P_mq + Σ_{q ≡ −u} P̄_mq ],   u = 0 … N/2,

non-zero only on the support U of folded model bins. White sensor noise of variance σ²
per sample gives every rfft bin a complex noise of variance N σ², independent across bins,
so with w_u = 2 (w_u = 1 at u = 0, N/2) the time-domain squared error is

    Σ_k (x_k − s_k)² = (1/N) Σ_{m,u} w_u |X_mu − S_mu|²,

split into the support U (pose-dependent) and the rest (noise only: the σ² estimate).

The pose-dependent part re-uses the forward model's own pieces (`sim.propagation.paths`
over `SceneTensors.with_images` views,
`sim.synthesis.source_moments`, `sim.synthesis.modulation_coefficients`) and factors
P = Σ_{r,h,n} c_rhn B_rhnm so that each window's modulation coefficients c (from its
measured phases) are computed once, however many candidate positions are tried, and the
direct path (it rides on the body) once per scene.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import NamedTuple

import torch
from rotorloc.sim.geometry import check_poses
from rotorloc.sim.image_bins import image_bin_amplitudes
from rotorloc.sim.propagation import paths
from rotorloc.sim.radiation_table3d import table_for, table_moments_3d
from rotorloc.sim.scene import Scene, SceneTensors
from rotorloc.sim.synthesis import (
    as_planes,
    band_x,
    bin_amplitudes,
    modulation_coefficients,
    source_moments,
    table_moments,
    taylor_order,
)


@functools.cache
def gamma_median(shape: int) -> float:
    """The median of Gamma(shape, 1/shape): the mean of `shape` unit exponentials."""
    from scipy.special import gammaincinv

    return float(gammaincinv(shape, 0.5)) / shape


@dataclass(frozen=True)
class SpectralConfig:
    band_tol: float = 1e-6  # discarded energy of exp(i2hφ) outside the band (sim.synthesis)
    taylor_tol: float = 1e-6  # Taylor remainder of exp(−i2πnδ/T_p) over the source ring
    dtype: torch.dtype = torch.float32
    pose_chunk: int = 4  # poses per evaluation of the source sums (the (…, S) temporaries stay in cache)
    tabulated: bool = False  # the image paths' source sums from the rotors' tabulated radiation
    # (`sim.radiation_table`, as the synthesis reads them: the ML localizer's default) instead
    # of summed over the sources (exact: the bound's finite differences want a smooth model)
    local_noise_bins: int = 192  # σ̂² from this many off-support bins above the support (0: all; `measure`)
    table_chunk: int = 256  # poses per evaluation of the tabulated moments (a batched gather: bigger is faster)


@dataclass
class Modulation:
    """One batch of windows' modulation: c_rhn (B, R, H, Nb), band n (Nb,), Taylor order J."""

    coef: torch.Tensor
    n: torch.Tensor
    n_terms: int


class Support(NamedTuple):
    """The rfft bins a band of modulation terms reaches (`SpectralModel.support`)."""

    bins: torch.Tensor  # u (U,): the support's rfft bins
    fold: torch.Tensor  # (Q, U) complex: S += P @ fold (model bin q lands on u ≡ q)
    fold_conj: torch.Tensor  # (Q, U) complex: S += P̄ @ fold_conj (u ≡ −q)
    weights: torch.Tensor  # w_u (U,): 2, or 1 at u = 0 and N/2 (the real signal's bins counted once)


class SpectralModel:
    """S_mu(pose; c) on the rfft support, for candidate poses (B, G, 3) — 3-D rooms (B, G, 4) — of B windows."""

    def __init__(self, scene: Scene, cfg: SpectralConfig = SpectralConfig()) -> None:
        self.scene, self.cfg = scene, cfg
        self.st: SceneTensors = scene.tensors(cfg.dtype)
        self.n_grid = scene.period_samples
        self._views: dict[tuple[int, ...], SceneTensors] = {}  # `with_images` views per image subset
        # the image moments from the rotors' tabulated radiation (every path visible: the table's
        # premise): the plane's `sim.radiation_table`, a 3-D box's `sim.radiation_table3d` where it
        # serves the window's band (else that call sums over the sources)
        self.tabulated = cfg.tabulated and self.st.all_visible
        self.has_direct = bool(
            torch.allclose(self.st.img_matrix[0], torch.eye(self.st.dim, dtype=cfg.dtype))
            and self.st.img_offset[0].abs().max() == 0
        )
        if not self.has_direct:
            raise ValueError("the scene's first image map must be the direct path (identity, no offset)")

    # ---- modulation ----------------------------------------------------------------------
    def modulation(self, phases: torch.Tensor) -> Modulation:
        """Coefficients of exp(i 2h φ_r) for measured phases (B, R, N) rad."""
        coef, n = modulation_coefficients(phases.to(self.cfg.dtype), self.st, self.cfg.band_tol)
        n_terms = taylor_order(self.st, n, max(self.cfg.taylor_tol, torch.finfo(self.cfg.dtype).eps))
        return Modulation(coef, n, n_terms)

    def support(self, n: torch.Tensor) -> Support:
        """The support of band n: bins u (U,), fold (Q, U) for P, fold_conj (Q, U) for P̄, weights w_u (U,)."""
        q = (self.st.bin_h[:, None] + n[None, :]).reshape(-1)  # (Q,)
        u_pos, u_neg = q % self.n_grid, (-q) % self.n_grid
        half = self.n_grid // 2
        u = torch.unique(torch.cat([u_pos[u_pos <= half], u_neg[u_neg <= half]]))
        fold = (u_pos[:, None] == u[None, :]).to(self.st.cdtype) * (self.n_grid / 2)
        fold_conj = (u_neg[:, None] == u[None, :]).to(self.st.cdtype) * (self.n_grid / 2)
        w = torch.where((u == 0) | (u == half), 1.0, 2.0).to(self.cfg.dtype)
        return Support(u, fold, fold_conj, w)

    # ---- pose-dependent part ---------------------------------------------------------------
    def _view(self, images: list[int]) -> SceneTensors:
        """`SceneTensors.with_images` over the reflected image maps `images` (indices ≥ 1), cached."""
        key = tuple(images)
        if key not in self._views:
            self._views[key] = self.st.with_images(list(images), include_direct=False)
        return self._views[key]

    def _bamp(self, poses: torch.Tensor, mod: Modulation, images: list[int]) -> torch.Tensor:
        """B_rhnm = Σ_{p,j} e^{−i2πnτ̄/T_p} (−i2πnδ_max/T_p)^j/j! M_rpmhj over `images` (`sim.synthesis.bin_amplitudes`).

        (G, R, M, H, Nb) for poses (G, 3). The moments M from the rotors' tabulated radiation
        (`SpectralConfig.tabulated`, not under autograd), else summed over the sources along
        `sim.propagation`'s paths.
        """
        st, view = self.st, self._view(images)
        if self.tabulated_for(mod) and not poses.requires_grad:
            if st.dim == 2:
                planes, cdist = table_moments(view, poses, mod.n_terms)
                return bin_amplitudes(st, planes, cdist, mod.n, mod.n_terms)
            planes, cdist = table_moments_3d(view, check_poses(poses, 3), mod.n_terms, band_x(st, mod.n))
            return image_bin_amplitudes(st, planes, cdist, mod.n, mod.n_terms)  # the images' phases first
        pa = paths(view, poses, include_direct=False)
        tau = pa.dist / self.scene.speed_of_sound_m_s
        delta = tau - pa.centre_dist[..., None] / self.scene.speed_of_sound_m_s
        # (G, R, P, M, H, J); a 3-D room's per-harmonic reflection multiplies the sums (`Paths.reflection`)
        mom = source_moments(st, tau, pa.gain, delta / st.delta_scale_s, mod.n_terms, pa.reflection)
        return bin_amplitudes(st, as_planes(mom), pa.centre_dist, mod.n, mod.n_terms)

    def tabulated_for(self, mod: Modulation) -> bool:
        """Whether the image moments of this modulation come from the tabulated radiation: always in
        the plane (when `tabulated`), in a 3-D box where its table serves the band (`table_for`)."""
        if not self.tabulated:
            return False
        return self.st.dim == 2 or table_for(self.st, mod.n_terms, band_x(self.st, mod.n)) is not None

    def _direct_bamp(self, mod: Modulation) -> torch.Tensor:
        """The direct path's B (R, M, H, Nb): pose-independent, cached per (band, order) by the scene."""
        return self.st.direct_bin_amplitudes(mod.n, mod.n_terms)[0]

    def separable_images(self) -> tuple[list[int], list[int]] | None:
        """(x-wall, y-wall) image indices when S = direct + f(x, α) + g(y, α), else None.

        In an axis-aligned rectangle at first order every path is visible and the image in
        a wall x = const moves with x only (the microphones and sources shift together in y).
        """
        st = self.st
        if not (self.has_direct and st.all_visible and self.scene.room.max_order == 1):
            return None
        xs, ys = [], []
        for i, m in enumerate(st.image_maps[1:], start=1):
            if m.matrix == ((-1.0, 0.0), (0.0, 1.0)):
                xs.append(i)
            elif m.matrix == ((1.0, 0.0), (0.0, -1.0)):
                ys.append(i)
            else:
                return None
        return xs, ys

    def image_axes(self) -> dict[tuple[int, ...], list[int]] | None:
        """The reflected images grouped by the position coordinates (0, 1, 2: x, y, z) they depend on,
        where every path is visible (else None).

        An image I(p) = M p + o sees the body's microphones from its rotors at
        v = Mᵀ R m_b − R c_b − Mᵀ o + (Mᵀ − I) θ (R the yaw's rotation): at a fixed yaw the image's
        paths depend on coordinate k of the position θ iff column k of Mᵀ − I is non-zero — in a
        box, the axes it reflects; a translation (two parallel surfaces) on none. So a grid of
        positions needs each image only at its distinct values of those coordinates
        (`grid_model.grid_model`)."""
        if "_image_axes" not in self.__dict__:
            self._image_axes = self._group_image_axes()
        return self._image_axes

    def _group_image_axes(self) -> dict[tuple[int, ...], list[int]] | None:
        st = self.st
        if not st.all_visible:
            return None
        eye = torch.eye(st.dim, dtype=st.img_matrix.dtype, device=st.img_matrix.device)
        moves = (st.img_matrix.transpose(-1, -2) - eye).abs().amax(-2) > 0  # (P, D): column k non-zero
        groups: dict[tuple[int, ...], list[int]] = {}
        for i in range(1, len(st.image_maps)):
            groups.setdefault(tuple(int(k) for k in torch.nonzero(moves[i])[:, 0]), []).append(i)
        return groups

    def rotor_amplitudes(
        self, poses: torch.Tensor, mod: Modulation, images: list[int] | None = None, direct: bool = True
    ) -> torch.Tensor:
        """Each rotor's P (B, G, R, M, Q) for candidate poses (B, G, D) and modulation (B, …).

        D = 3 (x, y, α); in a 3-D room 4 (x, y, z, yaw) (a level body: the direct path is the same
        at every pose).

        `images`/`direct` restrict the sum to some reflected images (default all) and the
        direct path.
        """
        b, g = poses.shape[:2]
        if images is None:
            images = list(range(1, len(self.st.image_maps)))
        flat = poses.reshape(b * g, poses.shape[-1]).to(self.cfg.dtype)
        # summed: small chunks keep the (…, S) temporaries in cache (≈ 2× faster than one big call)
        chunk = self.cfg.table_chunk if self.tabulated_for(mod) else self.cfg.pose_chunk
        if images:
            parts = [self._bamp(flat[i : i + chunk], mod, images) for i in range(0, b * g, chunk)]
            bamp = parts[0] if len(parts) == 1 else torch.cat(parts)
        else:
            bamp = self._direct_bamp(mod).expand(b * g, *self._direct_bamp(mod).shape) * 0
        bamp = bamp.reshape(b, g, *bamp.shape[1:])  # (B, G, R, M, H, Nb)
        if direct:
            bamp = bamp + self._direct_bamp(mod)
        coef = mod.coef.expand(b, *mod.coef.shape[1:])
        amp = coef[:, None, :, None] * bamp  # c_brhn B_bgrmhn (an element-wise product: no einsum's overhead)
        return amp.reshape(*amp.shape[:4], -1)

    def amplitudes(
        self, poses: torch.Tensor, mod: Modulation, images: list[int] | None = None, direct: bool = True
    ) -> torch.Tensor:
        """P (B, G, M, Q) for candidate poses (B, G, 3) and the windows' modulation (B, …)."""
        return self.rotor_amplitudes(poses, mod, images, direct).sum(2)

    def rfft_model(
        self, poses: torch.Tensor, mod: Modulation, fold: Support, images: list[int] | None = None, direct: bool = True
    ) -> torch.Tensor:
        """S (B, G, M, U) on the support (fold = `support(mod.n)`)."""
        amp = self.amplitudes(poses, mod, images, direct)
        return amp @ fold.fold + amp.conj() @ fold.fold_conj

    # ---- measurement -----------------------------------------------------------------------
    def measure(self, signals: torch.Tensor, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(X (B, M, U) on the support, σ̂² (B,) per-sample noise variance from the other bins).

        Off-support bins 0 < u < N/2 hold only noise: E|X_u|² = N σ². σ̂² is read from the
        `local_noise_bins` just above the support (`SpectralConfig`; all of them if fewer): where
        the noise is not white — a recording resampled through an anti-aliasing filter, which
        attenuates the top of the band — that is the noise the support's bins carry.

        Robust to the room's tones (`sim.interference`): a bin's power averaged over the M
        microphones, e_u = Σ_m |X_mu|² / (M N σ²), is Gamma(M, 1/M), so σ̂² is the median of
        Σ_m |X_mu|² / (M N) over the bins, divided by that distribution's median (0.959 for M = 8).
        A tone's bins and its leakage (1/Δu² of its power) move the median by the share of bins
        they lift (a −20 dB tone at 250 Hz raises σ̂² 1.25×, where a mean rose 27×:
        `tests/test_robust_bins.py`); the
        median scatters 1.3× a mean's (3.3 % over 192 bins × 8 microphones).
        """
        x = torch.fft.rfft(signals[..., : self.n_grid].to(self.cfg.dtype), dim=-1)  # (B, M, N/2+1)
        return x[..., u], self.noise_variance(x, u)

    def noise_variance(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """σ̂² (B,) from a full rfft X (B, M, N/2+1) whose support is u (`measure` says how)."""
        off = torch.ones(x.shape[-1], dtype=torch.bool, device=x.device)
        off[u] = False
        off[0] = off[-1] = False
        if self.cfg.local_noise_bins:
            near = off.clone()
            near[int(u.max()) + 1 + self.cfg.local_noise_bins :] = False
            if int(near.sum()) >= self.cfg.local_noise_bins:
                off = near
        power = (x[..., off].abs() ** 2).mean(-2) / self.n_grid  # (B, off): averaged over the mics
        return power.median(-1).values / gamma_median(x.shape[-2])
