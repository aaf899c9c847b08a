"""Fit a point-source rotor model to single-rotor recordings (paper §VIII-A).

Data: microphone positions (M, 2) in the rotor frame (counter-clockwise rotor) and their
signals (M, T) resampled to `samples_per_rev` samples per revolution (the authors
averaged per encoder bin). Model: p_m(t_k) = Re Σ_{s,h} A_sh G_msh e^{i 2hΩ t_k} with
G = e^{−i 2hΩ d_ms / c} / (4π d_ms) and A = α e^{iψ}. The unknowns are fitted by
nonlinear least squares with L-BFGS (torch.optim.LBFGS, strong-Wolfe line search) on
(Re A, Im A), with a ridge λ Σ|A|² that picks a low-energy solution where the ring is
under-determined (λ = `ridge` × the mean energy one unit of |A| puts into the data).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from rotorloc.sim.constants import HARMONICS, HOVER_SHAFT_RATE_RAD_S, SAMPLES_PER_REV, SPEED_OF_SOUND_M_S
from rotorloc.sim.sources import SourceModel, ring_positions


@dataclass(frozen=True)
class FitConfig:
    harmonics: tuple[float, ...] = HARMONICS
    shaft_rate_rad_s: float = HOVER_SHAFT_RATE_RAD_S
    samples_per_rev: int = SAMPLES_PER_REV
    speed_of_sound_m_s: float = SPEED_OF_SOUND_M_S
    ridge: float = 1e-3  # λ relative to the mean energy of one unknown's column of the model
    max_iter: int = 3000
    tolerance: float = 1e-12


@dataclass
class FitResult:
    model: SourceModel
    relative_residual: float  # ‖model − data‖ / ‖data‖
    iterations: int


def transfer_matrix(mic_positions: np.ndarray, source_positions: np.ndarray, cfg: FitConfig) -> torch.Tensor:
    """G (M, S, H): free-field response of each source harmonic at each microphone."""
    mic = torch.as_tensor(mic_positions, dtype=torch.float64)
    src = torch.as_tensor(source_positions, dtype=torch.float64)
    d = torch.linalg.vector_norm(mic[:, None, :] - src[None, :, :], dim=-1)  # (M, S)
    if (d < 1e-6).any():
        raise ValueError("a microphone coincides with a source point; move it off the source rings")
    k = 2 * torch.tensor(cfg.harmonics, dtype=torch.float64) * cfg.shaft_rate_rad_s / cfg.speed_of_sound_m_s
    return torch.exp(-1j * k * d[..., None]) / (4 * math.pi * d[..., None])


def fit_source_model(
    mic_positions: np.ndarray,
    signals: np.ndarray,
    source_positions: np.ndarray | None = None,
    cfg: FitConfig | None = None,
    initial: np.ndarray | None = None,
) -> FitResult:
    """Fit α, ψ (S, H) to recordings; `signals` (M, T) at `samples_per_rev` per revolution."""
    cfg = cfg or FitConfig()
    source_positions = ring_positions() if source_positions is None else np.asarray(source_positions, float)
    mic_positions = np.asarray(mic_positions, float)
    signals = np.asarray(signals, float)
    if mic_positions.ndim != 2 or mic_positions.shape[1] != 2:
        raise ValueError(f"mic_positions must be (M, 2) in m, got {mic_positions.shape}")
    if signals.ndim != 2 or signals.shape[0] != mic_positions.shape[0]:
        raise ValueError(f"signals must be (M, T) with M = {mic_positions.shape[0]} microphones, got {signals.shape}")
    if signals.shape[1] < cfg.samples_per_rev:
        raise ValueError(
            f"signals need at least one revolution ({cfg.samples_per_rev} samples), got {signals.shape[1]}"
        )
    if not np.isfinite(signals).all():
        raise ValueError("signals contain NaN or inf")
    g = transfer_matrix(mic_positions, source_positions, cfg)  # (M, S, H)
    t = torch.arange(signals.shape[1], dtype=torch.float64) / cfg.samples_per_rev * (2 * math.pi)  # shaft angle
    basis = torch.exp(1j * 2 * torch.tensor(cfg.harmonics, dtype=torch.float64)[:, None] * t[None, :])  # (H, T)
    y = torch.as_tensor(signals)
    n_src, n_h = source_positions.shape[0], len(cfg.harmonics)
    x0 = np.zeros((n_src, n_h, 2)) if initial is None else np.stack([initial.real, initial.imag], -1)
    x = torch.tensor(x0, dtype=torch.float64, requires_grad=True)
    scale = float((y**2).sum())
    # mean energy of the signal one unit of |A| produces: Σ_t |G|² cos² ≈ |G|² T / 2
    column_energy = float((g.abs() ** 2).sum(0).mean()) * signals.shape[1] / 2
    lam = cfg.ridge * column_energy
    opt = torch.optim.LBFGS(
        [x],
        max_iter=cfg.max_iter,
        tolerance_grad=cfg.tolerance,
        tolerance_change=cfg.tolerance,
        history_size=50,
        line_search_fn="strong_wolfe",
    )
    steps = [0]

    def closure():
        opt.zero_grad()
        a = torch.complex(x[..., 0], x[..., 1])  # (S, H)
        coeff = torch.einsum("msh,sh->mh", g, a)
        pred = (coeff @ basis).real
        loss = (((pred - y) ** 2).sum() + lam * (x**2).sum()) / scale
        loss.backward()
        steps[0] += 1
        return loss

    opt.step(closure)
    with torch.no_grad():
        a = torch.complex(x[..., 0], x[..., 1])
        pred = (torch.einsum("msh,sh->mh", g, a) @ basis).real
        resid = float((pred - y).norm() / y.norm())
    a_np = a.detach().numpy()
    model = SourceModel(
        harmonics=tuple(cfg.harmonics),
        positions_m=source_positions,
        amplitude=np.abs(a_np),
        phase_rad=np.angle(a_np),
        name="fitted",
        provenance={
            "fit": "L-BFGS",
            "relative_residual": resid,
            "microphones": int(mic_positions.shape[0]),
            "ridge": cfg.ridge,
        },
    )
    return FitResult(model=model, relative_residual=resid, iterations=steps[0])


def synthesize_free_field(
    model: SourceModel, mic_positions: np.ndarray, n_samples: int, cfg: FitConfig | None = None
) -> np.ndarray:
    """The model's free-field signals at rotor-frame positions (M, 2) → (M, n_samples)."""
    cfg = cfg or FitConfig(harmonics=model.harmonics)
    g = transfer_matrix(mic_positions, model.positions_m, cfg)
    a = model.complex_amplitude()
    t = torch.arange(n_samples, dtype=torch.float64) / cfg.samples_per_rev * (2 * math.pi)
    basis = torch.exp(1j * 2 * torch.tensor(model.harmonics, dtype=torch.float64)[:, None] * t[None, :])
    return (torch.einsum("msh,sh->mh", g, a) @ basis).real.numpy()
