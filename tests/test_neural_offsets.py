"""Rotor constants: training sees them as the companion does, the common one is removed exactly."""

from __future__ import annotations

import dataclasses
import math

import torch
from rotorloc.models.neural.config import NET_PRESETS
from rotorloc.models.neural.data import rotor_offsets, simulate_offset_windows
from rotorloc.models.neural.network import Localizer, common_offset, phase_channels, rotate_harmonics
from rotorloc.sim.phase_loop import realize_phase
from rotorloc.sim.presets import preset
from rotorloc.sim.scene import Scene

ALIGNED = dataclasses.replace(NET_PRESETS["tiny"], phase_harmonics=(1, 2, 4, 6), align_common_offset=True)


def _windows(offsets: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    scene = Scene()
    st = scene.tensors(torch.float64)
    cmd = preset("offset").phase_samples(scene.period_samples)
    pos = torch.tensor([[1.5, 2.0], [3.0, 3.5]], dtype=torch.float64)
    az = torch.tensor([0.3, 2.0], dtype=torch.float64)
    sig, ph = simulate_offset_windows(st, pos, az, cmd, offsets)
    return sig, ph, realize_phase(cmd, math.inf, scene.period_s)


def _relative() -> torch.Tensor:
    d = torch.tensor([[0.2, -0.1, 0.3, -0.4], [0.0, 0.5, -0.5, 0.1]], dtype=torch.float64)[..., None]
    return d - torch.atan2(torch.sin(d).sum(1), torch.cos(d).sum(1))[:, None]  # zero circular mean


def test_common_constant_is_found_and_rotated_out_of_the_sound():
    rel, common = _relative(), torch.tensor([1.3, -2.9], dtype=torch.float64)
    s1, p1, ref = _windows(rel + common[:, None, None])
    s0, _, _ = _windows(rel)
    c = common_offset(p1, ref)
    torch.testing.assert_close(c, common)
    rotated = rotate_harmonics(s1, c, ALIGNED)
    assert (rotated - s0).norm() / s0.norm() < 3e-3  # the harmonics' bands overlap a little
    assert (s1 - s0).norm() / s0.norm() > 0.5  # …and without the rotation it is another sound


def test_aligned_network_ignores_a_common_constant():
    torch.manual_seed(0)
    model = Localizer(ALIGNED).double().eval()
    rel, common = _relative(), torch.tensor([2.0, -1.0], dtype=torch.float64)
    s1, p1, ref = _windows(rel + common[:, None, None])
    s0, p0, _ = _windows(rel)
    az = torch.tensor([0.3, 2.0], dtype=torch.float64)
    out1, out0 = model(s1, p1, az, ref), model(s0, p0, az, ref)
    assert (out1 - out0).abs().max() < 1e-3 * out0.abs().max()


def test_phasor_channels_are_2pi_periodic_and_paired():
    ph = torch.randn(2, 4, 16)
    ch = phase_channels(ph, (1, 2))
    assert ch.shape == (2, 16, 16)
    torch.testing.assert_close(ch, phase_channels(ph + 2 * math.pi, (1, 2)), atol=1e-5, rtol=0)
    torch.testing.assert_close(ch[:, 2], torch.cos(2 * ph[:, 0]))  # rotor 0, k = 2, cos
    assert phase_channels(ph, ()) is ph  # the paper's radians


def test_rotor_offsets_are_a_common_constant_plus_a_bounded_spread():
    off = rotor_offsets(4000, 4, torch.Generator().manual_seed(0), torch.float64, spread_rad=0.5)
    spread = off - off.mean(1, keepdim=True)
    assert off.shape == (4000, 4, 1)
    assert spread.abs().max() <= 1.0 and spread.abs().max() > 0.3
    assert off[:, 0].min() < -math.pi + 0.5 and off[:, 0].max() > math.pi - 0.5  # common: the circle


def test_equalized_plan_has_one_hover_rate_for_all_rotors():
    from rotorloc.models.neural.plan_param import equalize_rates_
    from rotorloc.sim.modulation import hover_rate

    beta = torch.tensor([[6.4, 0.2, -0.1], [5.9, -0.2, -0.4], [6.7, 0.0, -0.2], [0.0, 0.0, 0.0]], dtype=torch.float64)
    before = hover_rate(beta[:3], 147.4)
    assert before.max() - before.min() > 0.01  # rad/s: 0.6 rad of drift between rotors a minute
    equalize_rates_(beta)
    rates = hover_rate(beta[:3], 147.4)
    torch.testing.assert_close(rates, rates.mean().expand(3))
    assert beta[3].abs().sum() == 0  # an unmodulated rotor stays unmodulated
