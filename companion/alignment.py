"""Audio-to-telemetry alignment, measured with the modulation as the sync signal.

The window's audio is sampled at the host times TIMESYNC gives for FC times; an error δ in
that mapping (tens to hundreds of µs on a loaded machine) shifts every harmonic by 2π f δ —
at the top harmonic (6Ω ≈ 141 Hz) 100 µs is 0.09 rad, which a likelihood fit reads as a
model mismatch. With the estimated position, the forward model predicts the window (the
rotor phases are known), so δ is the shift that best fits it:

    δ̂ = argmin_δ Σ_{m,k} (x_mk − s_m(τ_k + δ; p̂, α, φ))²,

on a grid of `step_s` over ±`span_s`, refined by a parabola through the best three. The
modulation makes this well posed: without it the nominal sound repeats every revolution
and δ is confounded with the rotor angle. The localizer keeps the median of recent δ̂ as
the correction of its sampling times. Tolerance: the physics estimator's χ² test accepts
misalignments up to ≈ ±50 µs (0.04 rad at 141 Hz).
"""

from __future__ import annotations

import math

import numpy as np
import torch
from rotorloc.sim.scene import SceneTensors
from rotorloc.sim.synthesis import spectrum

DEFAULT_SPAN_S = 600e-6
DEFAULT_STEP_S = 25e-6
# The scene tensors' dtype the companion measures with (the model's sum stays complex128): float32
# gives δ̂ within 0.01 µs of float64's on 20 dB windows and takes 0.08 s a window instead of
# 0.6 s (paper's room) / 0.9–1.1 s (room3d-5x5x3) at load 13 — float64 alone made every 3-D
# estimate older than the 0.6 s cap (benchmarks/RESULTS.md, "with the height prior")
ALIGNMENT_DTYPE = torch.float32


def measure_offset(
    st: SceneTensors,
    signals: np.ndarray,
    phases: np.ndarray,
    x_m: float,
    y_m: float,
    azimuth_rad: float,
    model_rate_hz: float,
    span_s: float = DEFAULT_SPAN_S,
    step_s: float = DEFAULT_STEP_S,
    z_m: float | None = None,
) -> float:
    """δ̂ (s): the window matches the model at τ + δ̂. NaN when the minimum is at the edge.
    A 3-D scene needs the height `z_m` (m above the floor) of the estimate."""
    xyz = [x_m, y_m] if z_m is None else [x_m, y_m, z_m]
    pose = torch.tensor([[*xyz, azimuth_rad]], dtype=st.dtype)
    with torch.no_grad():
        amp, bins = spectrum(st, pose, torch.as_tensor(phases, dtype=st.dtype))
    amp = amp[0].to(torch.complex128)  # (M, Q)
    period = st.scene.period_s
    q = bins.double()
    tau = torch.arange(signals.shape[-1], dtype=torch.float64) / model_rate_hz
    basis = torch.exp(2j * math.pi * q[:, None] * tau[None, :] / period)  # (Q, T)
    deltas = torch.arange(-span_s, span_s + step_s / 2, step_s, dtype=torch.float64)
    rot = torch.exp(2j * math.pi * q[None, :] * deltas[:, None] / period)  # (D, Q)
    model = torch.einsum("mq,dq,qt->dmt", amp, rot, basis).real  # (D, M, T)
    x = torch.as_tensor(signals, dtype=torch.float64)
    cost = ((model - x[None]) ** 2).sum((1, 2)).numpy()
    i = int(np.argmin(cost))
    if i == 0 or i == len(cost) - 1:
        return math.nan
    c0, c1, c2 = cost[i - 1], cost[i], cost[i + 1]
    denom = c0 - 2 * c1 + c2
    frac = 0.5 * (c0 - c2) / denom if denom > 0 else 0.0
    return float(deltas[i] + frac * step_s)
