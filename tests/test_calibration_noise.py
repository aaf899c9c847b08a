"""The calibration flight in a room with other sound sources (`calibration` through `room_noise`),
and a fit that stalls saying so."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from rotorloc.models.estimators import build_estimator
from rotorloc.models.physics import calibration
from rotorloc.models.physics.calibration import Calibration, CalibrationConfig, calibrate
from rotorloc.models.physics.field_truth import drawn_tolerances, recorded_windows
from rotorloc.sim.config import load_scene
from rotorloc.sim.constants import MODEL_RATE_HZ
from rotorloc.sim.interference import FanNoise, InterferenceConfig, RoomInterference, Tone
from rotorloc.sim.presets import preset

BASE = load_scene("reference")
N = BASE.period_samples
GROUPS = ("mic_gain", "wall_gamma")  # few: the test is of the noise, not of every nuisance
# a 2-spot × 2-azimuth flight, few iterations (each converges in 3–6)
CFG = CalibrationConfig(body_groups=("mic_gain",), joint_groups=GROUPS, body_iterations=8, joint_iterations=8)
TONE = Tone(77.7, -20.0)  # between bins (ν = 26.49) and between the rotor harmonics
FAN = FanNoise(-30.0, corner_hz=300.0)  # bench_reality's: ≈ 4× the sensor noise on the support


def _flight(truth: Calibration, tones: tuple[Tone, ...], fan: FanNoise | None, seed: int = 0):
    """2 spots × 2 azimuths at 30 dB, slow_sine, with the room's sources at their level re. each window."""
    gen = torch.Generator().manual_seed(seed)
    ph = preset("slow_sine").phase_samples(N).double()
    az = torch.tensor([0.1, 3.3, 0.4, 3.5], dtype=torch.float64)
    pos = torch.tensor([[1.6, 1.6], [1.6, 1.6], [3.4, 3.0], [3.4, 3.0]], dtype=torch.float64)
    sig, reported = recorded_windows(truth, BASE, torch.cat([pos, az[:, None]], -1), ph, 30.0, gen)
    for b in range(sig.shape[0]):
        cfg = InterferenceConfig(tones, fan, float(sig[b].pow(2).mean()))
        room = RoomInterference(cfg, sig.shape[1], MODEL_RATE_HZ, seed + b)
        sig[b] += torch.as_tensor(room.render(7.3 * b, sig.shape[-1]))
    return sig, reported, az, pos


@pytest.mark.parametrize("room", ["tone at −20 dB", "fan noise at −30 dB"])
def test_a_calibration_flight_in_a_room_with_a_tone_or_a_fan_fits_as_in_a_quiet_one(room):
    """The tone between bins (before: χ²/dof 84, the gains 15 σ off) or broadband fan noise (before:
    χ²/dof 1.9 in bench_reality) are the localizer's to remove (`room_noise.cleaned`), in the
    calibration too: the fit explains the flight (χ²/dof within 0.92–1.08, its σ 0.023; measured
    0.955 with the tone, 0.992 with the fan) and every fitted nuisance lies within 3.5 σ of the
    truth (σ the fit's own; measured |z| max 1.82 with the tone, 1.47 with the fan). σ̂² is read
    again once the tones are subtracted: read with the tone's leakage in its bins, it made the
    tone's χ²/dof 0.885, 5 σ below 1."""
    truth = drawn_tolerances(BASE, np.random.default_rng(3), ("mic gain ±1 dB", "γ per wall"))
    tones, fan = ((TONE,), None) if room.startswith("tone") else ((), FAN)
    sig, ph, az, pos = _flight(truth, tones, fan)
    cal, fitted = calibrate(BASE, sig, ph, az, lambda sc: build_estimator("ml", sc), cfg=CFG)
    joint = cal.fit["joint"]
    assert joint["converged"] and not joint["stalled"], joint
    assert 0.92 < joint["chi2_per_dof"] < 1.08, joint
    z = (cal.vector(GROUPS) - truth.vector(GROUPS)) / np.asarray(cal.fit["nuisance_std"])
    print(f"{room}: χ²/dof {joint['chi2_per_dof']:.3f}, |z| max {np.abs(z).max():.2f}")
    assert np.abs(z).max() < 3.5, z.round(2)
    assert np.abs(truth.mic_gain_db).max() > 0.5  # drawn: the nominal start is far off
    assert float((fitted - pos).norm(dim=-1).max()) < 0.25


def test_a_fit_that_cannot_follow_its_gradient_stalls_and_says_so():
    """Sound 15 % faster than the model, past the fit's ±10 % (`calibration.SOUND_SPEED_LIMIT`), the
    fit of c started at that limit (the windows at their true spots): every step is clipped back,
    no step lowers the cost while the undamped one promises much — not converged but stalled
    (before: a damping past 1e8 counted as converged)."""
    truth = Calibration.nominal(BASE)
    truth.sound_speed_scale = np.array([0.15])
    sig, ph, az, pos = _flight(truth, (), None)
    cfg = CalibrationConfig()
    start = Calibration.nominal(BASE)
    start.sound_speed_scale = np.array([calibration.SOUND_SPEED_LIMIT])
    _, noise_var = calibration._measure(BASE, sig, ph, cfg)
    x_full = torch.fft.rfft(sig[..., :N].double(), dim=-1)
    x, beta, _ = calibration._room(BASE, start, ph, None, cfg, x_full, noise_var)
    poses = torch.cat([pos, az[:, None]], -1)
    args = (("sound_speed",), False, False, 5, cfg, x, noise_var, beta)
    cal, _, fit, _, _ = calibration._solve(BASE, start, sig, ph, poses, *args)
    print(fit, cal.sound_speed_scale)
    assert cal.sound_speed_scale[0] == pytest.approx(calibration.SOUND_SPEED_LIMIT)
    assert fit["stalled"] and not fit["converged"], fit
    assert fit["iterations"] == 1, fit
