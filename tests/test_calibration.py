"""In-situ calibration (models/physics/calibration.py): its file, its correction of a window,
and the fit recovering a perturbed airframe and room from a simulated calibration flight."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from rotorloc.models.estimators import build_estimator
from rotorloc.models.harness import simulate_windows
from rotorloc.models.physics.calibration import (
    Calibration,
    CalibrationError,
    calibrate,
    drawn_tolerances,
    recorded_windows,
)
from rotorloc.sim.config import load_scene
from rotorloc.sim.presets import preset

BASE = load_scene("reference")
N = BASE.period_samples


def _perturbed(seed: int) -> Calibration:
    """The issue's field tolerances: gains ±1 dB, phases ±5°, encoders ±5°, sources ±3 dB / ±30°, γ 0.4–0.6."""
    return drawn_tolerances(BASE, np.random.default_rng(seed), gamma_range=(0.4, 0.6))


def _windows(truth: Calibration, spots, n_az: int, snr_db: float, seed: int):
    """What the drone records in the truth's world, and the phases its encoders report."""
    gen = torch.Generator().manual_seed(seed)
    ph = preset("slow_sine").phase_samples(N).double()
    az = torch.tensor(np.tile(np.linspace(0, 2 * math.pi, n_az, endpoint=False), len(spots)))
    pos = torch.tensor(np.repeat(np.asarray(spots, dtype=float), n_az, 0))
    sig, reported = recorded_windows(truth, BASE, torch.cat([pos, az[:, None]], -1), ph, snr_db, gen)
    return sig, reported, az, pos


def test_correction_undoes_the_microphone_gains_and_the_encoder_offsets():
    truth = _perturbed(0)
    gen = torch.Generator().manual_seed(0)
    clean, real = simulate_windows(
        BASE.tensors(torch.float64),
        torch.tensor([[2.0, 3.0]]),
        torch.tensor([0.4]),
        preset("slow_sine").phase_samples(N).double(),
        math.inf,
        math.inf,
        gen,
    )
    x = torch.fft.rfft(clean[..., :N], dim=-1) * torch.as_tensor(truth.mic_gains())[:, None]
    recorded = torch.fft.irfft(x, n=N, dim=-1)
    reported = real - torch.as_tensor(truth.rotor_phase_rad)[:, None]
    sig, ph = truth.correct(torch.cat([recorded, recorded[..., :1]], -1), reported, N)
    torch.testing.assert_close(sig, clean, rtol=0, atol=1e-12 * float(clean.abs().max()))
    torch.testing.assert_close(ph, real, rtol=0, atol=1e-12)


def test_a_calibration_file_reads_back_and_bad_ones_say_what_is_wrong(tmp_path):
    cal = _perturbed(1)
    path = cal.save(tmp_path / "cal.json")
    back = Calibration.load(path, BASE)
    np.testing.assert_array_equal(back.source_phase_rad, cal.source_phase_rad)
    data = json.loads(path.read_text())
    for change, message in [
        ({"format": "x"}, "not a rotorloc calibration"),
        ({"version": 7}, "version 7"),
        ({"mic_gain_db": [0.0, 1.0]}, r"mic_gain_db has shape \(2,\)"),
        ({"wall_gamma": [0.5, 0.5, 1.5, 0.5]}, r"wall_gamma must lie in \[0, 1\)"),
        ({"rotor_phase_rad": "north"}, "rotor_phase_rad is not an array of numbers"),
    ]:
        (tmp_path / "bad.json").write_text(json.dumps(data | change))
        with pytest.raises(CalibrationError, match=message):
            Calibration.load(tmp_path / "bad.json", BASE)
    (tmp_path / "bad.json").write_text(json.dumps(data).replace("1", "NaN", 1)[:-5])
    with pytest.raises(CalibrationError, match="not JSON"):
        Calibration.load(tmp_path / "bad.json")


@pytest.mark.slow
def test_a_calibration_flight_recovers_the_airframe_and_the_room():
    """The field tolerances at once: nominal, the localizer misplaces or refuses every window; after
    a 2-spot × 3-azimuth calibration flight it localizes fresh windows at ≤ 1.5× the matched model."""
    truth = _perturbed(2)
    sig, ph, az, _ = _windows(truth, [(1.6, 1.6), (3.4, 3.0)], 3, 30.0, seed=1)
    cal, fitted = calibrate(BASE, sig, ph, az, lambda sc: build_estimator("ml", sc))
    assert cal.fit["joint"]["converged"] and cal.fit["joint"]["chi2_per_dof"] < 1.2, cal.fit
    assert np.abs(cal.mic_gain_db - truth.mic_gain_db).max() < 0.05
    assert np.degrees(np.abs(cal.mic_phase_rad - truth.mic_phase_rad)).max() < 0.5
    assert np.degrees(np.abs(cal.rotor_phase_rad - truth.rotor_phase_rad)).max() < 0.2
    assert np.abs(cal.wall_gamma - truth.wall_gamma).max() < 0.02

    test_sig, test_ph, test_az, test_pos = _windows(truth, [(2.2, 3.6), (3.0, 1.5)], 3, 30.0, seed=2)

    def rms_cm(scene_cal: Calibration, scene) -> tuple[float, float]:
        s, p = scene_cal.correct(test_sig, test_ph, N)
        est = build_estimator("ml", scene).estimate(s.float(), p.float(), test_az.float())
        err = (torch.as_tensor(est.position_m, dtype=torch.float64) - test_pos).norm(dim=-1)
        return 100 * float(err.pow(2).mean().sqrt()), float(np.mean(np.asarray(est.ok)))

    nominal_cm, nominal_ok = rms_cm(Calibration.nominal(BASE), BASE)
    matched_cm, _ = rms_cm(truth, truth.scene_for(BASE))
    calibrated_cm, calibrated_ok = rms_cm(cal, cal.scene_for(BASE))
    assert nominal_cm > 10 * matched_cm or nominal_ok < 0.5, (nominal_cm, nominal_ok)
    assert calibrated_ok == 1.0 and calibrated_cm <= 1.5 * matched_cm, (calibrated_cm, matched_cm)
