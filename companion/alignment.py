"""Audio-to-telemetry alignment, measured with the modulation as the sync signal.

The window's audio is sampled at the host times TIMESYNC gives for FC times; an error δ in
that mapping (tens to hundreds of µs on a loaded machine) shifts every harmonic by 2π f δ —
at the top harmonic (6Ω ≈ 141 Hz) 100 µs is 0.09 rad, which a likelihood fit reads as a
model mismatch. With the estimated position, the forward model predicts the window (the
rotor phases are known), so δ is the shift that best fits it:

    δ̂ = argmin_δ Σ_{m,k} (x_mk − s_m(τ_k + δ; p̂, α, φ))²,

on a grid of `step_s` over ±`span_s`, refined by a parabola through the best three. The
model is s_m(τ + δ) = Re Σ_q a_mq r_q(δ) b_q(τ) with r_q(δ) = e^{i2πqδ/T_p}, b_q(τ) = e^{i2πqτ/T_p}
(`sim.synthesis.spectrum`), so the cost expands without a (δ, m, τ) array of model samples:

    C(δ) = Σ x² − 2 Re Σ_q r_q X_q + ½ Re Σ_qq' r_q r̄_q' V_qq' + ½ Re Σ_qq' r_q r_q' W_qq',

X_q = Σ_m a_mq Σ_τ x_mτ b_qτ, V = (Σ_m a_mq ā_mq') Σ_τ b_q b̄_q', W = (Σ_m a_mq a_mq') Σ_τ b_q b_q'
(the basis' Gram matrices, cached per bins, window length and rate: `_gram`): O(MQT) once and
O(DQ²) for the D shifts, where the model array took D·M·Q·T. The modulation makes this well
posed: without it the nominal sound repeats every revolution and δ is confounded with the
rotor angle. The localizer keeps the median of recent δ̂ as
the correction of its sampling times. Tolerance: the physics estimator's χ² test accepts
misalignments up to ≈ ±50 µs (0.04 rad at 141 Hz).
"""

from __future__ import annotations

import functools
import math

import numpy as np
import torch
from rotorloc.sim.scene import SceneTensors
from rotorloc.sim.synthesis import spectrum

DEFAULT_SPAN_S = 600e-6
DEFAULT_STEP_S = 25e-6
# The scene tensors' dtype the companion measures with (the model's sum stays complex128): float32
# gives δ̂ within 0.01 µs of float64's on 20 dB windows and took 0.08 s a window instead of
# 0.6 s (paper's room) / 0.9–1.1 s (room3d-5x5x3) at load 13 — float64 alone made every 3-D
# estimate older than the 0.6 s cap (benchmarks/RESULTS.md, "with the height prior"). With the
# expansion (`offset_costs`) 6–8 ms a window at load 1–4, most of it the spectrum at the estimate
# (benchmarks/RESULTS.md, "one window a call in the companion's worker")
ALIGNMENT_DTYPE = torch.float32


GRAM_CACHE_SIZE = 8  # (bins, window, rate) keys: the band, and with it the bins, changes with the plan


@functools.lru_cache(maxsize=GRAM_CACHE_SIZE)
def _gram(bins: tuple[int, ...], n_samples: int, rate_hz: float, period_s: float) -> tuple[torch.Tensor, ...]:
    """The basis b_qτ = e^{i2πqτ/T_p} (Q, T) at τ = k/rate and its Gram matrices Σ_τ b_q b̄_q', Σ_τ b_q b_q' (Q, Q)."""
    q = torch.tensor(bins, dtype=torch.float64)
    tau = torch.arange(n_samples, dtype=torch.float64) / rate_hz
    basis = torch.exp(2j * math.pi * q[:, None] * tau[None, :] / period_s)
    return basis, basis @ basis.conj().T, basis @ basis.T


def offset_costs(
    amp: torch.Tensor, bins: torch.Tensor, signals: np.ndarray, rate_hz: float, period_s: float, deltas: torch.Tensor
) -> np.ndarray:
    """C(δ) (D,) = Σ_{m,τ} (x_mτ − Re Σ_q a_mq e^{i2πq(τ+δ)/T_p})² at the shifts δ (D,) s, for model
    amplitudes a (M, Q) of bins q (Q,) (`sim.synthesis.spectrum`) and the window x (M, T) sampled at
    `rate_hz`: the module's expansion, in float64."""
    x = torch.as_tensor(np.asarray(signals), dtype=torch.float64)
    a = amp.to(torch.complex128)
    basis, g_conj, g_plain = _gram(tuple(int(v) for v in bins.tolist()), x.shape[-1], float(rate_hz), float(period_s))
    proj = (a * (x.to(torch.complex128) @ basis.T)).sum(0)  # X_q (Q,)
    v = (a.T @ a.conj()) * g_conj  # (Q, Q)
    w = (a.T @ a) * g_plain
    rot = torch.exp(2j * math.pi * deltas.to(torch.float64)[:, None] * bins.to(torch.float64)[None, :] / period_s)
    cross = (rot @ proj).real  # (D,)
    energy = 0.5 * (((rot @ v) * rot.conj()).sum(-1).real + ((rot @ w) * rot).sum(-1).real)
    return ((x * x).sum() - 2 * cross + energy).numpy()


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
    with torch.inference_mode():  # (what the scene caches is built outside it: `sim.inference`)
        amp, bins = spectrum(st, pose, torch.as_tensor(phases, dtype=st.dtype))
    deltas = torch.arange(-span_s, span_s + step_s / 2, step_s, dtype=torch.float64)
    cost = offset_costs(amp[0], bins, signals, model_rate_hz, st.scene.period_s, deltas)
    i = int(np.argmin(cost))
    if i == 0 or i == len(cost) - 1:
        return math.nan
    c0, c1, c2 = cost[i - 1], cost[i], cost[i + 1]
    denom = c0 - 2 * c1 + c2
    frac = 0.5 * (c0 - c2) / denom if denom > 0 else 0.0
    return float(deltas[i] + frac * step_s)
