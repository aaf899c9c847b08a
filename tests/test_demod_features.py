"""Rotor-separable features: distinct modulations separate the rotors, a common one cannot."""

from __future__ import annotations

import torch
from rotorloc.models.physics.demod_features import RotorDemodulator
from rotorloc.sim.presets import preset
from rotorloc.sim.scene import Scene
from rotorloc.sim.synthesis import render

SCENE = Scene()


def _leakage(modulation: str) -> tuple[float, float]:
    """(worst leakage ‖b_{r'≠r}‖/‖b_r‖ of single-rotor signals, separability) at one pose."""
    demod = RotorDemodulator(SCENE)
    ph = preset(modulation).phase_samples(SCENE.period_samples).float()[None]
    model = demod.model
    mod = model.modulation(ph)
    pose = torch.tensor([[[1.6, 3.1, 0.4]]])
    amp = model.rotor_amplitudes(pose, mod)[:, 0]  # (1, R, M, Q)
    bins = (model.st.bin_h[:, None] + mod.n[None, :]).reshape(-1)
    worst = 0.0
    for r in range(amp.shape[1]):
        sig = render(amp[:, r], bins, model.st, 1025)
        b = demod.features(sig, ph)[0]  # (R, M, H)
        own = b[r].abs().pow(2).sum().sqrt()
        other = torch.cat([b[:r], b[r + 1 :]]).abs().pow(2).sum().sqrt()
        worst = max(worst, float(other / own))
    return worst, float(demod.separability(ph)[0])


def test_distinct_modulations_separate_the_rotors():
    leak, sep = _leakage("gradual_frequency")
    assert leak < 0.1
    assert sep > 1e-3


def test_one_modulation_for_all_rotors_is_not_separable():
    leak, sep = _leakage("constant")
    assert sep < 1e-6
    assert leak > 0.5


def test_features_have_the_documented_shape():
    demod = RotorDemodulator(SCENE)
    ph = preset("offset").phase_samples(SCENE.period_samples).float().expand(2, 4, -1)
    b = demod.features(torch.randn(2, 8, 1025), ph)
    assert b.shape == (2, 4, 8, 4) and b.is_complex()
