"""The alignment measurement's expanded cost (`companion.alignment.offset_costs`) is the direct sum
over every shift, microphone and sample of the model it replaced, on noisy windows of both rooms."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from rotorloc.companion.alignment import DEFAULT_SPAN_S, DEFAULT_STEP_S, measure_offset, offset_costs
from rotorloc.models.harness import simulate_windows
from rotorloc.sim.config import load_scene
from rotorloc.sim.demo import PAPER_ROOM, ROOM_3D
from rotorloc.sim.presets import preset
from rotorloc.sim.synthesis import spectrum

SNR_DB = 20.0  # the demo's sensor noise


def direct_costs(amp: torch.Tensor, bins: torch.Tensor, x: np.ndarray, rate_hz: float, period_s: float, deltas):
    """Σ_{m,τ} (x − Re Σ_q a_mq e^{i2πq(τ+δ)/T_p})² from the (D, M, T) array of model samples."""
    q = bins.double()
    tau = torch.arange(x.shape[-1], dtype=torch.float64) / rate_hz
    basis = torch.exp(2j * math.pi * q[:, None] * tau[None, :] / period_s)  # (Q, T)
    rot = torch.exp(2j * math.pi * q[None, :] * deltas[:, None] / period_s)  # (D, Q)
    model = torch.einsum("mq,dq,qt->dmt", amp.to(torch.complex128), rot, basis).real
    return ((model - torch.as_tensor(x, dtype=torch.float64)[None]) ** 2).sum((1, 2)).numpy()


def parabola_offset(cost: np.ndarray, deltas: torch.Tensor, step_s: float) -> float:
    i = int(np.argmin(cost))
    c0, c1, c2 = cost[i - 1], cost[i], cost[i + 1]
    return float(deltas[i] + 0.5 * (c0 - c2) / (c0 - 2 * c1 + c2) * step_s)


@pytest.mark.parametrize("room", [PAPER_ROOM, ROOM_3D])
def test_expanded_cost_is_the_direct_sum_and_gives_the_same_offset(room):
    sc = load_scene(room)
    # the exact source sum (the 3-D radiation table takes 20–40 s to build where it is not cached)
    st = sc.tensors(torch.float64, tabulated=False)
    gen = torch.Generator().manual_seed(3)
    truth = torch.tensor([[2.1, 2.9, 1.3]] if st.dim == 3 else [[2.1, 2.9]], dtype=torch.float64)
    az = torch.tensor([0.7], dtype=torch.float64)
    ph = torch.as_tensor(preset("slow_sine").phase_samples(sc.period_samples), dtype=torch.float64)
    sig, real = simulate_windows(st, truth, az, ph, SNR_DB, math.inf, gen)
    estimate = (truth[0] + 0.02).tolist()  # the fit is never exactly the truth
    amp, bins = spectrum(st, torch.tensor([[*estimate, 0.7]], dtype=torch.float64), real[0])
    deltas = torch.arange(-DEFAULT_SPAN_S, DEFAULT_SPAN_S + DEFAULT_STEP_S / 2, DEFAULT_STEP_S, dtype=torch.float64)
    x = sig[0].numpy()
    want = direct_costs(amp[0], bins, x, sc.model_rate_hz, sc.period_s, deltas)
    got = offset_costs(amp[0], bins, x, sc.model_rate_hz, sc.period_s, deltas)
    assert np.max(np.abs(got - want)) < 1e-10 * want.max()
    assert np.ptp(want) > 1e-3 * want.max()  # the shifts are told apart: the comparison is not of flat curves
    z = estimate[2] if st.dim == 3 else None
    delta = measure_offset(st, x, real[0].numpy(), estimate[0], estimate[1], 0.7, sc.model_rate_hz, z_m=z)
    assert abs(delta - parabola_offset(want, deltas, DEFAULT_STEP_S)) < 1e-12  # ≪ 0.01 µs
    assert abs(delta) < 10e-6  # no clock offset in these windows: the 2 cm position error leaves a few µs
