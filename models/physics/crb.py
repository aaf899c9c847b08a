"""The Cramér–Rao bound on position from the forward model.

For white Gaussian sensor noise of variance σ² per sample and a known azimuth and rotor
phases, the Fisher information of the position θ = (x, y) — in a 3-D room (x, y, z), and the
yaw with it where that is unknown too (`coords`) — in one period of N samples is

    F(θ) = (1/σ²) Σ_{m,k} ∂s_mk/∂θ ∂s_mk/∂θᵀ = (1/(σ² N)) Σ_{m,u} w_u Re(∂S̄_mu ∂S_muᵀ)   (1/m²)

(rfft bins u of the support, `spectral_model`), with the Jacobian from central differences
of the forward model (error O(h²)). σ² follows the harness's SNR definition (`sim.noise`):
σ² = P_x 10^(−SNR/10), P_x the mean square of the window, P_x = (1/(N² M)) Σ w_u |S_mu|².

Any unbiased estimator has Cov θ̂ ⪰ F⁻¹; the RMS bound of one window is √tr F⁻¹ (m) over the
position block (a yaw taken as unknown enlarges it: the bound of the position marginal).
J windows at one position (different azimuths, independent noise) add information:
the aggregated bound is √tr (Σ_j F_j)⁻¹.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from rotorloc.models.physics.spectral_model import SpectralConfig, SpectralModel
from rotorloc.sim.scene import Scene


@dataclass(frozen=True)
class CRBConfig:
    fd_step_m: float = 1e-4  # central-difference step of the Jacobian
    batch: int = 32  # poses per forward-model call
    spectral: SpectralConfig = SpectralConfig(band_tol=1e-9, taylor_tol=1e-9, dtype=torch.float64)


POSITION_DIMS = {3: 2, 4: 3, 6: 3}  # pose width → position coordinates: (x, y, α), (x, y, z, yaw[, roll, pitch])


def position_coords(pose_width: int, with_yaw: bool = False) -> tuple[int, ...]:
    """The pose coordinates the information is over: the position's, and the yaw after them."""
    if pose_width not in POSITION_DIMS:
        raise ValueError(
            f"poses of width {pose_width}: expected 3 (x, y, azimuth) or, in a 3-D room, 4 (x, y, z, yaw) or 6"
        )
    p = POSITION_DIMS[pose_width]
    return (*range(p), p) if with_yaw else tuple(range(p))


def _as_batch(phases: torch.Tensor | None, model: SpectralModel, b: int) -> torch.Tensor:
    n_rot, n_grid = model.st.src_body.shape[0], model.n_grid
    if phases is None:
        return torch.zeros(b, n_rot, n_grid, dtype=model.cfg.dtype)
    phases = torch.as_tensor(phases, dtype=model.cfg.dtype)
    return phases.expand(b, n_rot, n_grid) if phases.dim() == 2 else phases


def fisher_information(
    model: SpectralModel,
    poses: torch.Tensor,
    phases: torch.Tensor | None,
    snr_db: float,
    fd_step_m: float = CRBConfig.fd_step_m,
    coords: tuple[int, ...] | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """(F (B, P, P) in 1/m², σ² (B,)) at poses (B, 3) with phases (R, N) | (B, R, N) at `snr_db`.

    P = 2 for (x, y); in a 3-D room poses (B, 4) (x, y, z, yaw) and P = 3, or the `coords` given
    (`position_coords`). snr_db = inf gives σ² = 0 and F = inf; use `information_per_noise` for
    the noise-free part.
    """
    a, power = information_per_noise(model, poses, phases, fd_step_m, coords)
    noise_var = power * 10.0 ** (-snr_db / 10.0)
    return a / noise_var[:, None, None], noise_var


def information_per_noise(
    model: SpectralModel,
    poses: torch.Tensor,
    phases: torch.Tensor | None,
    fd_step_m: float = CRBConfig.fd_step_m,
    coords: tuple[int, ...] | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """(A = σ² F (B, P, P) in Pa²/m², P_x (B,) mean-square signal in Pa²) over the pose
    coordinates `coords` (default `position_coords`: (x, y), or (x, y, z) in a 3-D room)."""
    poses = torch.as_tensor(poses, dtype=model.cfg.dtype)
    b = poses.shape[0]
    coords = position_coords(poses.shape[-1]) if coords is None else tuple(coords)
    mod = model.modulation(_as_batch(phases, model, b))
    fold = model.support(mod.n)
    w, n = fold.weights, model.n_grid
    offsets = torch.zeros(1 + 2 * len(coords), poses.shape[-1], dtype=poses.dtype)  # the pose, then ± h per coordinate
    for i, c in enumerate(coords):
        offsets[1 + 2 * i, c], offsets[2 + 2 * i, c] = fd_step_m, -fd_step_m
    s = model.rfft_model(poses[:, None, :] + offsets, mod, fold)  # (B, 1 + 2P, M, U)
    jac = torch.stack([s[:, 1 + 2 * i] - s[:, 2 + 2 * i] for i in range(len(coords))], -1) / (2 * fd_step_m)
    a = torch.einsum("bmui,bmuj->bij", (w[:, None] * jac).conj(), jac).real / n
    n_mic = s.shape[2]
    power = (w * s[:, 0].abs() ** 2).sum((-2, -1)) / (n * n * n_mic)
    return a, power


def rms_bound_m(fisher: torch.Tensor, n_position: int | None = None) -> torch.Tensor:
    """√tr F⁻¹ (…) in metres, over the first `n_position` coordinates (default all: a yaw
    after the position is left out of the trace but its uncertainty stays in F⁻¹)."""
    var = torch.linalg.inv(fisher).diagonal(dim1=-2, dim2=-1)
    return torch.sqrt(var[..., :n_position].sum(-1))


@dataclass
class BoundMap:
    """The bound over a position grid × azimuths for one modulation and SNR."""

    positions_m: np.ndarray  # (P, 2)
    azimuths_rad: np.ndarray  # (J,)
    rms_single_m: np.ndarray  # (P, J) √tr F⁻¹ per window
    rms_aggregated_m: np.ndarray  # (P,) √tr (Σ_j F_j)⁻¹
    snr_db: float

    def summary(self) -> dict:
        return {
            "snr_db": self.snr_db,
            "median_single_m": float(np.median(self.rms_single_m)),
            "rms_single_m": float(np.sqrt(np.mean(self.rms_single_m**2))),
            "worst_single_m": float(self.rms_single_m.max()),
            "median_aggregated_m": float(np.median(self.rms_aggregated_m)),
            "rms_aggregated_m": float(np.sqrt(np.mean(self.rms_aggregated_m**2))),
        }


def bound_map(
    scene: Scene,
    phases: torch.Tensor | None,
    snr_db: float,
    positions_m: np.ndarray,
    azimuths_rad: np.ndarray,
    cfg: CRBConfig = CRBConfig(),
    model: SpectralModel | None = None,
) -> BoundMap:
    """Per-window and aggregated RMS bounds at every (position, azimuth) pair."""
    if not math.isfinite(snr_db):
        raise ValueError("the bound at infinite SNR is zero; give a finite sensor SNR in dB")
    model = model or SpectralModel(scene, cfg.spectral)
    pos = np.repeat(np.asarray(positions_m), len(azimuths_rad), 0)
    az = np.tile(np.asarray(azimuths_rad), len(positions_m))
    poses = torch.as_tensor(np.concatenate([pos, az[:, None]], -1), dtype=cfg.spectral.dtype)
    fis = []
    with torch.no_grad():
        for i in range(0, len(poses), cfg.batch):
            ph = phases if phases is None or phases.dim() == 2 else phases[i : i + cfg.batch]
            fis.append(fisher_information(model, poses[i : i + cfg.batch], ph, snr_db, cfg.fd_step_m)[0])
    fis = torch.cat(fis).reshape(len(positions_m), len(azimuths_rad), 2, 2)
    return BoundMap(
        np.asarray(positions_m),
        np.asarray(azimuths_rad),
        rms_bound_m(fis).numpy(),
        rms_bound_m(fis.sum(1)).numpy(),
        snr_db,
    )
