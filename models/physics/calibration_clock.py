"""Each calibration window's audio-to-telemetry clock offset: a per-window nuisance of the fit.

A window's audio is sampled at the host times TIMESYNC gives for the flight controller's, and
that mapping errs by tens to hundreds of µs on a loaded machine (`companion.alignment`). An
offset δ shifts every bin q of the period's spectrum by 2π q δ / T_p:

    X_q(δ) = X_q e^{i2π q δ / T_p}      (the window's audio advanced by δ; periodic over T_p),

and the rotor harmonics sit at bins proportional to the harmonic, so δ is, to the modulation's
sidebands, one phase 2π δ / T_rev common to all the rotors. The calibration pins rotor 0's
phase constant (`nuisance_bound.GAUGE`): a common phase cannot go there, and without δ the fit
puts it on rotors 1 … R−1 instead. Measured on the demo's seed-1 calibration recording in the
3-D room (JACK + PortAudio, benchmarks/RESULTS.md, "clock offsets"): the truth airframe at the
true poses fitted its windows at χ²/D 1.15–2.3, and at 0.92–1.19 with each window's audio
advanced by 40–130 µs; the encoders came out −0.50 … −0.80° off the drawn ones (−Ω δ), and
0.06° off with the windows aligned. The live localizer measures and removes δ
(`companion.alignment`, its median), so a calibration that leaves it in the encoders is wrong in
flight. The fit therefore carries each window's δ like its position: one more column of its
own, ∂(g S e^{−i2πqδ/T_p})/∂δ = −i 2π q / T_p · g S (the model in the data's frame: analytic,
no model evaluation).

`CalibrationConfig.clock_offsets` (on by default): a calibration with the encoders right leaves
the flight's lateness for the live localizer to remove, which it measures only at estimates it
already has — the 3-D airframe demo (seed 0, JACK, load 1.5) published 0 windows with the offsets
fitted (encoders 0.08° off) and 69 with the old fit (0.73° off: the lateness in the encoders).
So the calibration files the offsets' median, the capture's constant latency
(`fit["capture_delay_us"]`), and the live localizer starts its alignment there
(`calibration.capture_delay_s`, `companion.localizer`).

Gauge: with the source model's phases free (`"source"` in the groups: one phase per ring and
harmonic, `Calibration.source_phase_rad`), a common δ of every window is nearly a phase per
harmonic, so the first window's δ is pinned at 0 and the others are relative to it.
"""

from __future__ import annotations

import math

import torch


def delay_gauge(groups: tuple[str, ...]) -> bool:
    """Whether the first window's offset is pinned (the source model's phases take the common one)."""
    return "source" in groups


def rotation(bins: torch.Tensor, delays_s: torch.Tensor, period_s: float) -> torch.Tensor:
    """e^{i2π q δ_b / T_p} (B, 1, U) for bins q (U,) and offsets δ (B,) s."""
    arg = 2 * math.pi * delays_s.double()[:, None] * bins.double()[None, :] / period_s
    return torch.polar(torch.ones_like(arg), arg)[:, None, :]


def advanced(x: torch.Tensor, bins: torch.Tensor, delays_s: torch.Tensor | None, period_s: float) -> torch.Tensor:
    """The support spectra x (B, M, U) of bins q (U,) with each window's audio advanced by δ_b (None: x)."""
    return x if delays_s is None else x * rotation(bins, delays_s, period_s)


def delayed_model(s: torch.Tensor, bins: torch.Tensor, delays_s: torch.Tensor | None, period_s: float) -> torch.Tensor:
    """A model spectrum (B, M, U) in the raw window's frame: S e^{−i2πqδ/T_p} (None: s)."""
    return s if delays_s is None else s * rotation(bins, delays_s, period_s).conj()


def clock_column(model: torch.Tensor, bins: torch.Tensor, period_s: float) -> torch.Tensor:
    """∂/∂δ of the model g S (B, M, U) seen in the advanced frame: −i 2π q / T_p · g S (B, M, U)."""
    return model * (-2j * math.pi / period_s) * bins.double()[None, None, :]


def advanced_signals(signals: torch.Tensor, delays_s: torch.Tensor, n_grid: int, period_s: float) -> torch.Tensor:
    """Windows (B, M, T ≥ N) advanced by δ_b over one period N (periodic, so exact), tiled to T."""
    x = torch.fft.rfft(signals[..., :n_grid].double(), dim=-1)
    q = torch.arange(x.shape[-1], dtype=torch.float64)
    y = torch.fft.irfft(x * rotation(q, delays_s, period_s), n=n_grid, dim=-1)
    if signals.shape[-1] > n_grid:
        y = torch.cat([y, y[..., : signals.shape[-1] - n_grid]], -1)
    return y.to(signals.dtype)
