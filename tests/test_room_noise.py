"""Tones between bins and coloured fan noise (`models.physics.room_noise`)."""

from __future__ import annotations

import math

import numpy as np
import torch
from rotorloc.models.physics.calibration import Calibration
from rotorloc.models.physics.field_truth import recorded_windows
from rotorloc.models.physics.ml_estimator import MaximumLikelihoodLocalizer, MLConfig
from rotorloc.models.physics.robust_bins import RobustConfig
from rotorloc.models.physics.room_noise import RoomNoiseConfig, find_tones, noise_profile, tone_spectrum
from rotorloc.sim.config import load_scene
from rotorloc.sim.constants import MODEL_RATE_HZ
from rotorloc.sim.interference import FanNoise, InterferenceConfig, RoomInterference, Tone
from rotorloc.sim.presets import preset

SCENE = load_scene("reference")
N = SCENE.period_samples
M = 8
SUPPORT = torch.arange(58)  # slow_sine's support in the reference room: bins 0 … 57
FAN = FanNoise(-30.0, corner_hz=300.0)  # bench_reality's: as much power as the sensor noise


def _room(tones: tuple[Tone, ...], fan: FanNoise | None, n_windows: int, seed: int = 0) -> np.ndarray:
    """(B, M, N) of the room's sources at unit reference power plus 30 dB sensor noise (1e-3)."""
    rng = np.random.default_rng(1000 + seed)
    out = []
    for b in range(n_windows):
        src = RoomInterference(InterferenceConfig(tones, fan, 1.0), M, MODEL_RATE_HZ, seed=seed + b)
        out.append(src.render(3.1 * b, N) + rng.normal(0, math.sqrt(1e-3), (M, N)))
    return np.stack(out)


def test_the_tone_spectrum_is_the_rfft_of_a_sinusoid_off_the_grid():
    nu, c = 20.45, torch.tensor([[0.3 - 0.2j, -0.1 + 0.05j]], dtype=torch.complex128)
    t = torch.arange(N, dtype=torch.float64)
    x = (c[..., None] * torch.exp(2j * math.pi * nu * t / N)).real * 2  # c e^{iωt} + c.c.
    want = torch.fft.rfft(x, dim=-1)
    got = tone_spectrum(torch.tensor([nu], dtype=torch.float64), c, N, N // 2 + 1)
    assert float((got - want).abs().max() / want.abs().max()) < 1e-9


def test_a_tone_between_bins_is_found_off_the_grid_and_its_leakage_removed():
    x = torch.fft.rfft(torch.as_tensor(_room((Tone(60.0, -20.0),), None, 3)), dim=-1)
    tones, nearest = find_tones(x, N, torch.full((x.shape[0],), 1e-3, dtype=torch.float64), RoomNoiseConfig())
    nu = 60.0 * N / MODEL_RATE_HZ  # 20.46 bins
    assert bool(nearest[:, 20].all() and nearest[:, 21].all())  # the two bins either side: excised
    assert int(nearest.sum()) == 6  # … and no others
    # what is left, 5 … 40 bins from the tone (its leakage was ≈ 8 … 500 × the noise there), is the noise
    left = (x - tones).abs().pow(2).mean(1)[:, list(range(0, 16)) + list(range(26, 60))] / (N * 1e-3)
    assert 0.8 < float(left.mean()) < 1.2, float(left.mean())
    before = x.abs().pow(2).mean(1)[:, 16:26] / (N * 1e-3)
    assert float(before.min()) > 20  # the leakage it removed (≥ 24 × the noise within 5 bins)
    assert float((tones.abs().pow(2).mean(1).argmax(-1) - round(nu)).abs().max()) <= 1


def test_no_tone_is_found_in_noise_alone():
    x = torch.fft.rfft(torch.as_tensor(_room((), FAN, 4)), dim=-1)
    tones, nearest = find_tones(x, N, torch.full((x.shape[0],), 1e-3, dtype=torch.float64), RoomNoiseConfig())
    assert not bool(nearest.any()) and float(tones.abs().max()) == 0.0


def test_the_support_noise_of_fan_noise_is_read_off_the_support():
    """The first-order low-pass at 300 Hz puts 4.3 × the sensor noise at 0 Hz, 3.6 × at 167 Hz
    (the support's top), 2.1 × in the median of the bins above it, where σ̂² is read."""
    x = torch.fft.rfft(torch.as_tensor(_room((), FAN, 24)), dim=-1)
    f = SUPPORT.double() * MODEL_RATE_HZ / N
    a = math.exp(-2 * math.pi * FAN.corner_hz / MODEL_RATE_HZ)  # `RoomInterference`'s filter
    fan = 1e-3 * (1 + a) / (1 - a) * (1 - a) ** 2 / (1 - 2 * a * torch.cos(2 * math.pi * f / MODEL_RATE_HZ) + a * a)
    truth = fan + 1e-3
    sigma2 = torch.full((x.shape[0],), 1e-3 * 2.14, dtype=torch.float64)  # any reference: κ σ̂² is the PSD
    est = noise_profile(x, SUPPORT, sigma2, RoomNoiseConfig()) * sigma2[:, None]
    ratio = est / truth
    assert 0.9 < float(ratio.mean()) < 1.05, float(ratio.mean())  # the log-linear line: −3 … −8 % (convex PSD)
    assert float(ratio.std()) < 0.12  # per window and bin: ≈ 6 %
    white = torch.fft.rfft(torch.as_tensor(_room((), None, 8)), dim=-1)
    kappa = noise_profile(white, SUPPORT, torch.full((8,), 1e-3, dtype=torch.float64), RoomNoiseConfig())
    assert bool((kappa == 1).all())  # white noise: the slope is not significant, the likelihood unchanged


def _windows(scene, n: int, tones, fan, snr_db: float = 30.0, seed: int = 3):
    ph = preset("slow_sine").phase_samples(N).double()
    gen = torch.Generator().manual_seed(seed)
    pos = torch.tensor([[2.5, 2.5], [1.8, 3.2], [3.1, 2.0]], dtype=torch.float64)[:n]
    az = torch.tensor([0.3, 2.0, 4.4], dtype=torch.float64)[:n]
    poses = torch.cat([pos, az[:, None]], -1)
    sig, reported = recorded_windows(Calibration.nominal(scene), scene, poses, ph, snr_db, gen)
    out = sig.clone()
    for b in range(n):
        src = RoomInterference(InterferenceConfig(tones, fan, float(sig[b].pow(2).mean())), M, MODEL_RATE_HZ, seed=b)
        out[b] += torch.as_tensor(src.render(1.7 * b, sig.shape[-1]))
    return pos, az, out.float(), reported.float()


def test_a_tone_between_bins_and_fan_noise_together_are_published_near_the_truth():
    """bench_reality's room sources: a −20 dB tone between bins (60 Hz) and −30 dB fan noise.
    Refused in every window before (χ²/D ≈ 1.8–2.9 for the tone alone at −30 dB)."""
    pos, az, sig, reported = _windows(SCENE, 2, (Tone(60.0, -20.0),), FAN)
    est = MaximumLikelihoodLocalizer(SCENE).estimate(sig, reported, az)
    assert bool(est.ok.all()), est.why
    e = est.position_m.double() - pos
    assert float(e.norm(dim=-1).max()) < 0.08
    nees = [float(ei @ torch.linalg.solve(ci.double(), ei)) for ei, ci in zip(e, est.covariance_m2, strict=True)]
    assert max(nees) < 14.0  # χ²(2) 99.9 %


def test_a_room_unlike_the_model_is_refused_in_fan_noise():
    """The residual test keeps its power: the noise on the support comes from the bins that carry
    no rotor signal, not from the residual, so the γ 0.95 room's residual is not taken for noise
    (it was with `coloured_noise`, which weights bins by their local residual). At 40 dB with fan
    noise as strong as the sensor's (−40 dB): in white noise at 30 dB its χ²/D is 1.5 and 2.7 (the
    test refuses above 1.28), so at bench_reality's levels a γ this wrong is at the edge of what
    the residual can tell from fan noise."""
    wrong = load_scene("gamma-0.95")
    _, az, sig, reported = _windows(wrong, 2, (), FanNoise(-40.0, corner_hz=300.0), snr_db=40.0)
    est = MaximumLikelihoodLocalizer(SCENE, MLConfig(max_iterations=8)).estimate(sig, reported, az)
    assert not bool(est.ok.any()), est.why
    off = MaximumLikelihoodLocalizer(SCENE, MLConfig(max_iterations=8, robust=RobustConfig(coloured_noise=True)))
    assert bool(off.estimate(sig, reported, az).ok.any())  # what the residual-weighted noise model let through
