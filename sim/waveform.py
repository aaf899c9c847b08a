"""Explicit periodic phase waveforms, for modulations the cosine basis cannot express.

The cosine basis of `sim.modulation` gives φ as a pure sine series: it has no constant
term and no cosine terms in φ (no sine terms in φ̇). A modulation that needs them — the
paper's sines shifted in time by r·90° per rotor, or a recorded phase trace — is held
here as samples of φ on the uniform period grid, and φ̇, φ̈ come from its Fourier
series (spectral differentiation, exact for a band-limited waveform):

    φ(t) = Σ_m c_m e^{i 2π m t / T_p}
    φ̇(t) = Σ_m (i 2π m / T_p) c_m e^{i 2π m t / T_p}
    φ̈(t) = Σ_m −(2π m / T_p)² c_m e^{i 2π m t / T_p}

The Nyquist bin of an even-length sample set is dropped (it has no well-defined
derivative); a waveform sampled densely enough has nothing there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np
import torch
from rotorloc.sim.constants import PERIOD_S, PERIOD_SAMPLES

GRID_SAMPLES = PERIOD_SAMPLES
"""Samples per period on the grid the forward model consumes (`sim.constants.PERIOD_SAMPLES`)."""


@runtime_checkable
class Modulation(Protocol):
    """Anything the forward model, the plots and the limit checks can sample."""

    name: str
    period_s: float

    @property
    def n_rotors(self) -> int: ...

    def phase_samples(self, n: int = GRID_SAMPLES) -> torch.Tensor: ...

    def rate_samples(self, n: int = GRID_SAMPLES) -> torch.Tensor: ...

    def accel_samples(self, n: int = GRID_SAMPLES) -> torch.Tensor: ...


def _resampled_spectrum(samples: torch.Tensor, n: int, derivative: int, period_s: float) -> torch.Tensor:
    """Trigonometric interpolation of periodic samples (..., N) onto n points, d-th derivative."""
    n_in = samples.shape[-1]
    spectrum = torch.fft.rfft(samples, dim=-1)  # (..., N//2+1)
    n_bins = min(n_in // 2, n // 2) + 1
    spectrum = spectrum[..., :n_bins].clone()
    if n_in % 2 == 0 and n_bins == n_in // 2 + 1:
        spectrum[..., -1] = 0.0  # Nyquist bin of the input: see module docstring
    if n % 2 == 0 and n_bins == n // 2 + 1:
        spectrum[..., -1] = 0.0
    if derivative:
        m = torch.arange(n_bins, dtype=samples.dtype, device=samples.device)
        spectrum = spectrum * (1j * 2.0 * math.pi * m / period_s) ** derivative
    return torch.fft.irfft(spectrum, n=n, dim=-1) * (n / n_in)


@dataclass(eq=False)
class SampledModulation:
    """φ given as samples on the uniform grid over [0, T_p): `samples_rad` (R, N), rad."""

    samples_rad: np.ndarray
    period_s: float = PERIOD_S
    name: str = "sampled"
    provenance: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.samples_rad = np.asarray(self.samples_rad, dtype=np.float64)
        if self.samples_rad.ndim != 2 or self.samples_rad.shape[1] < 3:
            raise ValueError(
                f"samples_rad must have shape (rotors, samples per period ≥ 3), got {self.samples_rad.shape}"
            )
        if not (math.isfinite(self.period_s) and self.period_s > 0):
            raise ValueError(f"period_s must be a positive finite number of seconds, got {self.period_s}")

    @property
    def n_rotors(self) -> int:
        return int(self.samples_rad.shape[0])

    def _sample(self, n: int, derivative: int) -> torch.Tensor:
        return _resampled_spectrum(torch.from_numpy(self.samples_rad), n, derivative, self.period_s)

    def phase_samples(self, n: int = GRID_SAMPLES) -> torch.Tensor:
        """φ (R, n) in rad on the period grid."""
        return self._sample(n, 0)

    def rate_samples(self, n: int = GRID_SAMPLES) -> torch.Tensor:
        """φ̇ (R, n) in rad/s."""
        return self._sample(n, 1)

    def accel_samples(self, n: int = GRID_SAMPLES) -> torch.Tensor:
        """φ̈ (R, n) in rad/s²."""
        return self._sample(n, 2)
