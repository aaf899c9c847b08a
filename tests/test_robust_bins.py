"""The likelihood survives the room's other sources (`models.physics.robust_bins`)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from rotorloc.models.physics.calibration import Calibration
from rotorloc.models.physics.field_truth import recorded_windows
from rotorloc.models.physics.ml_estimator import FitStatus, MaximumLikelihoodLocalizer, MLConfig
from rotorloc.models.physics.robust_bins import RobustConfig, bin_weights
from rotorloc.models.physics.spectral_model import SpectralModel
from rotorloc.sim.config import load_scene
from rotorloc.sim.constants import MODEL_RATE_HZ
from rotorloc.sim.interference import InterferenceConfig, RoomInterference, Tone
from rotorloc.sim.presets import preset

SCENE = load_scene("reference")
N = SCENE.period_samples
BLADE_PASS_HZ = 16 * MODEL_RATE_HZ / N


def _with_tone(sig: torch.Tensor, hz: float, level_db: float) -> torch.Tensor:
    out = sig.clone()
    for b in range(sig.shape[0]):
        cfg = InterferenceConfig((Tone(hz, level_db),), reference_power_pa2=float(sig[b].pow(2).mean()))
        src = RoomInterference(cfg, sig.shape[1], MODEL_RATE_HZ, seed=b)
        out[b] += torch.as_tensor(src.render(1.7 * b, sig.shape[-1]))
    return out


def test_a_tone_bin_is_excised_and_a_noisier_band_down_weighted_when_asked():
    gen = torch.Generator().manual_seed(5)
    e = -torch.rand(1, 8, 58, generator=gen, dtype=torch.float64).log()  # unit exponentials: residuals in noise units
    e[..., 40:] *= 5.0  # coloured noise: 5 × the floor in the top bins
    e[..., 16] = 300.0  # a tone on the blade-pass bin
    beta = bin_weights(e, RobustConfig())[0, 0]
    assert float(beta[16]) == 0.0
    assert int((beta == 0).sum()) == 1  # nothing else excised: the noisy band's bins are judged by its level
    assert bool((beta[beta > 0] == 1).all())  # by default only excision: broad excess is refused, not weighted
    coloured = bin_weights(e, RobustConfig(coloured_noise=True))[0, 0]
    assert float(coloured[16]) == 0.0
    assert float(coloured[:30].mean()) > 0.75  # the floor: ≈ 1 (κ̂ ≥ 1 from 136 residuals scatters ≈ 10 %)
    assert float(coloured[46:].mean()) == pytest.approx(0.2, rel=0.25)  # 1/κ, κ ≈ 5


def test_the_noise_level_is_barely_moved_by_an_off_band_tone():
    ph = preset("slow_sine").phase_samples(N).double()
    pose = torch.tensor([[2.5, 2.5, 0.4]] * 4, dtype=torch.float64)
    sig, _ = recorded_windows(Calibration.nominal(SCENE), SCENE, pose, ph, 30.0, torch.Generator().manual_seed(1))
    model = SpectralModel(SCENE)
    fold = model.support(model.modulation(ph[None].float()).n)
    _, clean = model.measure(sig.float(), fold.bins)
    # bin 85, among the noise bins: a mean over them rose 27× at −20 dB (3.7× at −30 dB)
    ratio = {lv: model.measure(_with_tone(sig, 250.0, lv).float(), fold.bins)[1] / clean for lv in (-30, -20)}
    assert float(ratio[-30].max()) < 1.12
    assert 1.0 < float(ratio[-20].min()) and float(ratio[-20].max()) < 1.4


def test_the_localizer_reads_the_noise_level_again_once_a_tone_is_subtracted():
    """A −20 dB tone at 250 Hz raises σ̂² 1.0–1.4× (above); the localizer subtracts it
    (`room_noise.find_tones`) and reads σ̂² again without it: the same windows' level without
    the tone, within the median's scatter (3 %), so the covariance is not inflated by the tone."""
    ph = preset("slow_sine").phase_samples(N).double()
    pose = torch.tensor([[2.5, 2.5, 0.4], [1.8, 3.2, 2.0], [3.1, 2.0, 4.4]], dtype=torch.float64)
    gen = torch.Generator().manual_seed(1)
    sig, reported = recorded_windows(Calibration.nominal(SCENE), SCENE, pose, ph, 30.0, gen)
    loc = MaximumLikelihoodLocalizer(SCENE)
    az = pose[:, 2].float()
    plain = loc.fit(sig.float(), reported.float(), az)
    toned = loc.fit(_with_tone(sig, 250.0, -20.0).float(), reported.float(), az)
    raised = loc.prepare(_with_tone(sig, 250.0, -20.0).float(), reported.float(), az).noise_var / plain.noise_var
    assert float(raised.min()) > 1.05  # what σ̂² was before the tone's subtraction
    ratio = toned.noise_var / plain.noise_var
    assert float((ratio - 1).abs().max()) < 0.05, ratio
    assert (toned.status == int(FitStatus.CONVERGED)).all()


def test_a_tone_at_the_blade_pass_no_longer_refuses_every_window():
    """The field table: one tone at −30 dB cost 8–11 cm with every window refused. At −20 dB on
    the blade pass (measured with `benchmarks/bench_interference.py`: 122 cm, 0 % published before)."""
    ph = preset("slow_sine").phase_samples(N).double()
    pos = torch.tensor([[2.5, 2.5], [1.8, 3.2], [3.1, 2.0]], dtype=torch.float64)
    az = torch.tensor([0.3, 2.0, 4.4], dtype=torch.float64)
    gen = torch.Generator().manual_seed(3)
    poses = torch.cat([pos, az[:, None]], -1)
    sig, reported = recorded_windows(Calibration.nominal(SCENE), SCENE, poses, ph, 30.0, gen)
    sig = _with_tone(sig, BLADE_PASS_HZ, -20.0).float()
    plain = MaximumLikelihoodLocalizer(SCENE, MLConfig(robust=RobustConfig(enabled=False)))
    at_truth = plain.fit(sig, reported.float(), az.float(), initial_m=pos.float()[:, None])
    assert (at_truth.status == int(FitStatus.RESIDUAL_MISMATCH)).all()  # the tone alone fails the χ² test
    est = MaximumLikelihoodLocalizer(SCENE).estimate(sig, reported.float(), az.float())
    assert bool(est.ok.all()), est.why
    err = (est.position_m.double() - pos).norm(dim=-1)
    assert float(err.max()) < 0.08
    e = est.position_m.double() - pos
    nees = [float(ei @ torch.linalg.solve(ci.double(), ei)) for ei, ci in zip(e, est.covariance_m2, strict=True)]
    assert np.mean(nees) < 8.0 and math.isfinite(np.mean(nees))  # 2 when honest; 3 windows scatter
