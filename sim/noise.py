"""Sensor noise and phase noise at a given signal-to-noise ratio (paper §VIII-F).

Sensor SNR is a power ratio over the window. For microphone samples x (…, M, T):

    SNR_dB = 10 log₁₀( P_x / σ² ),   P_x = mean over the window of x²   (all M·T samples)

so white Gaussian noise of standard deviation σ = √(P_x · 10^(−SNR/10)) is added
(expected SNR exact; the measured SNR of one draw scatters by ≈ 4.3/√(M T/2) dB,
0.07 dB for 8 × 1025 samples).

The authors' code used the norm as a standard deviation, σ_a = ‖x‖₂ / 10^(s/10) with
‖x‖₂² = Σ x² = N P_x over the N samples the norm ran over. Its true SNR is therefore

    SNR_true = 10 log₁₀( P_x / σ_a² ) = 2 s − 10 log₁₀ N   (dB).

For a norm over one microphone's window, N = 1025 and SNR_true = 2s − 30.11 dB; over all
8 microphones, N = 8200 and SNR_true = 2s − 39.14 dB. REFERENCE.md's "≈ 2·SNR − 31 dB"
lies closest to the per-microphone case (exactly 31 dB would be N ≈ 1259); the axis of
their norm decides, so the conversions below take N explicitly. Their training range
"25–35 dB" is, with N = 1025, a true 19.9–39.9 dB.

Phase SNR is the same power ratio for the rotor phases, with the noise coloured by the
shaft-angle loop (`sim.phase_loop.realize_phase`).
"""

from __future__ import annotations

import math

import torch
from rotorloc.sim.constants import PERIOD_S
from rotorloc.sim.phase_loop import ShaftAngleLoopConfig, realize_phase

WINDOW_DIMS = (-2, -1)
"""The window a sensor SNR is defined over: microphones × samples."""


def sensor_noise_std(signal: torch.Tensor, snr_db: float | torch.Tensor) -> torch.Tensor:
    """σ (…) of white noise giving SNR `snr_db` over each window of `signal` (…, M, T)."""
    snr = torch.as_tensor(snr_db, dtype=signal.dtype, device=signal.device)
    power = signal.detach().pow(2).mean(dim=WINDOW_DIMS)
    return torch.sqrt(power * torch.pow(10.0, -snr / 10.0))


def add_sensor_noise(
    signal: torch.Tensor,
    snr_db: float | torch.Tensor,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """signal + white Gaussian noise at `snr_db` (float, or tensor broadcasting to (…)); inf = none.

    Batched over leading dims; `generator` makes it reproducible. The noise is a constant
    to autograd (its scale is computed from the detached signal).
    """
    if signal.dim() < 2:
        raise ValueError(f"signal must be (…, microphones, samples), got shape {tuple(signal.shape)}")
    sigma = sensor_noise_std(signal, snr_db)  # (…)
    noise = torch.randn(signal.shape, generator=generator, dtype=signal.dtype)
    return signal + noise.to(signal.device) * sigma[..., None, None]


def measured_snr_db(signal: torch.Tensor, noisy: torch.Tensor) -> torch.Tensor:
    """10 log₁₀( mean x² / mean (y − x)² ) over each window (…)."""
    p_signal = signal.pow(2).mean(dim=WINDOW_DIMS)
    p_noise = (noisy - signal).pow(2).mean(dim=WINDOW_DIMS)
    return 10.0 * torch.log10(p_signal / p_noise)


def authors_snr_to_true_snr_db(authors_snr_db: float, norm_samples: int) -> float:
    """True power SNR of the authors' σ = ‖x‖₂/10^(s/10): 2 s − 10 log₁₀ N (dB)."""
    if norm_samples < 1:
        raise ValueError(f"norm_samples must be ≥ 1 (samples the norm ran over), got {norm_samples}")
    return 2.0 * authors_snr_db - 10.0 * math.log10(norm_samples)


def true_snr_to_authors_snr_db(true_snr_db: float, norm_samples: int) -> float:
    """Inverse of `authors_snr_to_true_snr_db`: s = (SNR_true + 10 log₁₀ N)/2."""
    if norm_samples < 1:
        raise ValueError(f"norm_samples must be ≥ 1 (samples the norm ran over), got {norm_samples}")
    return 0.5 * (true_snr_db + 10.0 * math.log10(norm_samples))


def authors_sensor_noise(
    signal: torch.Tensor,
    authors_snr_db: float,
    generator: torch.Generator | None = None,
    norm_dims: tuple[int, ...] = (-1,),
) -> torch.Tensor:
    """signal + noise with the authors' σ = ‖x‖₂ / 10^(s/10), the norm over `norm_dims`.

    For reproducing their numbers; prefer `add_sensor_noise` for anything new.
    """
    norm = signal.detach().pow(2).sum(dim=norm_dims, keepdim=True).sqrt()
    noise = torch.randn(signal.shape, generator=generator, dtype=signal.dtype).to(signal.device)
    return signal + noise * norm / 10.0 ** (authors_snr_db / 10.0)


def add_phase_noise(
    commanded_phase: torch.Tensor,
    phase_snr_db: float | torch.Tensor,
    generator: torch.Generator | None = None,
    period_s: float = PERIOD_S,
    config: ShaftAngleLoopConfig | None = None,
) -> torch.Tensor:
    """Realized phases (…, R, N) through the shaft-angle loop at phase SNR `phase_snr_db`.

    See `sim.phase_loop.realize_phase` (straight-through gradient, noise in the forward
    pass only, as in the paper).
    """
    return realize_phase(commanded_phase, phase_snr_db, period_s, config, generator)
