"""Band-limited resampling of captured audio onto the model's sample times.

The model samples 128 times per nominal revolution (f_s = 3003.7 Hz); the device runs at
44.1/48 kHz, and the window must start at an instant fixed by the rotor telemetry, not on
a device sample. Each output sample at time t is the windowed-sinc interpolation

    y(t) = Σ_n x[n] · 2 f_c sinc(2 f_c (t − t_n)) · w((t − t_n) / H)

with cutoff f_c = `cutoff_fraction` × f_s/2 (the anti-aliasing low-pass: nothing above
the model's Nyquist folds back) and a Kaiser window w of half-width H seconds.
"""

from __future__ import annotations

import math

import numpy as np

DEFAULT_CUTOFF_FRACTION = 0.9  # of the output Nyquist frequency
DEFAULT_ZERO_CROSSINGS = 16  # of the low-pass sinc on each side
KAISER_BETA = 8.0  # stop-band ≈ −80 dB


def kernel_half_width_s(
    out_rate_hz: float,
    cutoff_fraction: float = DEFAULT_CUTOFF_FRACTION,
    zero_crossings: int = DEFAULT_ZERO_CROSSINGS,
) -> float:
    """H: the input span needed on each side of an output sample."""
    fc = cutoff_fraction * out_rate_hz / 2
    return zero_crossings / (2 * fc)


def resample_at(
    x: np.ndarray,
    in_rate_hz: float,
    t_in0_s: float,
    t_out_s: np.ndarray,
    out_rate_hz: float,
    cutoff_fraction: float = DEFAULT_CUTOFF_FRACTION,
    zero_crossings: int = DEFAULT_ZERO_CROSSINGS,
) -> np.ndarray:
    """x (N, C) sampled at t_in0 + n/in_rate → (C, T) at the times t_out (T,), seconds.

    Output times must lie at least `kernel_half_width_s` inside the input span.
    """
    fc = cutoff_fraction * out_rate_hz / 2
    half = zero_crossings / (2 * fc)
    pos = (np.asarray(t_out_s, dtype=np.float64) - t_in0_s) * in_rate_hz  # fractional input index
    h = int(math.ceil(half * in_rate_hz))
    first = np.floor(pos).astype(np.int64) - h + 1  # (T,)
    if first.min() < 0 or first.max() + 2 * h > x.shape[0]:
        raise ValueError(
            f"resample_at: output times need {half * 1e3:.1f} ms of input on each side; "
            f"input covers {x.shape[0] / in_rate_hz:.3f} s"
        )
    taps = first[:, None] + np.arange(2 * h)[None, :]  # (T, 2h)
    dt = (taps - pos[:, None]) / in_rate_hz  # seconds from the output instant
    w = np.kaiser(2 * h + 1, KAISER_BETA)
    u = np.clip(dt / half, -1.0, 1.0)
    window = np.interp(u, np.linspace(-1, 1, 2 * h + 1), w)
    kern = 2 * fc / in_rate_hz * np.sinc(2 * fc * dt) * window  # (T, 2h)
    return np.einsum("tk,tkc->ct", kern, x[taps].astype(np.float64))
