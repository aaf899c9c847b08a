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
    CalibrationConfig,
    CalibrationError,
    calibrate,
)
from rotorloc.models.physics.field_truth import AIR, SOUND_SPEED_30C_SCALE, drawn_tolerances, recorded_windows
from rotorloc.models.physics.nuisance_bound import GROUPS, calibration_information, nuisance_jacobian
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
    (tmp_path / "bad.json").write_text(json.dumps(data | {"mic_offset_m": [0.0] * 8}))
    with pytest.raises(CalibrationError, match=r"mic_offset_m must be one \(x, y\) per microphone"):
        Calibration.load(tmp_path / "bad.json")
    (tmp_path / "bad.json").write_text(json.dumps(data | {"room_scale": [0.3, 0.0]}))
    with pytest.raises(CalibrationError, match="room_scale must lie within"):
        Calibration.load(tmp_path / "bad.json", BASE)
    (tmp_path / "bad.json").write_text(json.dumps(data).replace("1", "NaN", 1)[:-5])
    with pytest.raises(CalibrationError, match="not JSON"):
        Calibration.load(tmp_path / "bad.json")


def test_a_version_1_file_reads_with_the_airframes_microphones_and_the_surveyed_room(tmp_path):
    cal = _perturbed(1)
    assert np.abs(cal.mic_offset_m).max() > 1e-3 and np.abs(cal.room_scale).max() > 1e-3
    data = json.loads(cal.save(tmp_path / "cal.json").read_text())
    old = {k: v for k, v in data.items() if k not in ("mic_offset_m", "room_scale")} | {"version": 1}
    (tmp_path / "v1.json").write_text(json.dumps(old))
    back = Calibration.load(tmp_path / "v1.json", BASE)
    assert back.mic_offset_m.shape == (BASE.mics.n_mics, 2) and not back.mic_offset_m.any()
    assert back.room_scale.shape == (2,) and not back.room_scale.any()
    np.testing.assert_array_equal(back.mic_gain_db, cal.mic_gain_db)
    # the perturbed scene moves the microphones and the walls by what the file says
    scene = cal.scene_for(BASE)
    moved = np.asarray(scene.mics.positions_m) - np.asarray(BASE.mics.positions_m)
    np.testing.assert_allclose(moved, cal.mic_offset_m, atol=1e-12)
    width = max(x for x, _ in scene.room.vertices_m) / max(x for x, _ in BASE.room.vertices_m)
    assert width == pytest.approx(1 + cal.room_scale[0], abs=1e-12)


@pytest.mark.slow
def test_a_calibration_flight_recovers_the_airframe_and_the_room():
    """The field tolerances at once (microphone positions ±3 mm and the room ±2 % included):
    nominal, the localizer misplaces or refuses every window; a 2-spot × 3-azimuth calibration flight
    determines every nuisance as well as its bound allows, and fresh windows are localized within
    2.5× the matched model (measured 3.41 cm against 1.59 cm: six windows leave the room's size
    uncertain to ≈ 0.35 %; the 12-window flight of benchmarks/bench_reality.py reaches 1.07×)."""
    truth = _perturbed(2)
    sig, ph, az, pos = _windows(truth, [(1.6, 1.6), (3.4, 3.0)], 3, 30.0, seed=1)
    cal, fitted = calibrate(BASE, sig, ph, az, lambda sc: build_estimator("ml", sc))
    assert cal.fit["joint"]["converged"] and cal.fit["joint"]["chi2_per_dof"] < 1.2, cal.fit
    # every nuisance (microphone positions and the room's dimensions included) within 4 σ of its
    # Cramér–Rao bound for this flight: the fit is as good as the flight allows
    poses = torch.cat([pos, az[:, None]], -1)
    real = ph + torch.as_tensor(truth.rotor_phase_rad)[:, None]
    jac = nuisance_jacobian(truth.scene_for(BASE), poses, real, GROUPS)
    keep = jac.columns(GROUPS)
    std = np.sqrt(np.diag(np.linalg.inv(calibration_information(jac.fisher(30.0), keep).numpy())))
    names = [jac.names[i] for i in keep[2:]]
    diff = cal.vector(GROUPS) - truth.vector(GROUPS)
    angle = np.array(["phase" in n for n in names])  # a phase is known modulo 2π (radians)
    diff[angle] = np.remainder(diff[angle] + np.pi, 2 * np.pi) - np.pi
    z = diff / std
    print("calibration z-scores, largest:", sorted(zip(np.abs(z).round(2), names, strict=True))[-4:])
    assert np.abs(z).max() < 4, sorted(zip(np.abs(z).round(1), names, strict=True))[-3:]
    assert np.abs(truth.room_scale).max() > 0.005 and np.abs(truth.mic_offset_m).max() > 1e-3  # drawn, not nominal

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
    print(f"test windows: nominal {nominal_cm:.1f} cm, calibrated {calibrated_cm:.2f} cm, matched {matched_cm:.2f} cm")
    assert calibrated_ok == 1.0 and calibrated_cm <= 2.5 * matched_cm, (calibrated_cm, matched_cm)
    assert calibrated_cm < 0.1 * nominal_cm


def test_a_flight_at_30_celsius_calibrated_from_the_20_celsius_model_recovers_the_speed_of_sound():
    """c ∝ √T: at 30 °C sound is 1.7 % faster (348.8 m/s) than the model's 343 m/s (≈ 20 °C).
    A 2-spot × 2-azimuth flight, the walls' γ and c free: the fit converges, explains the
    windows (χ²/dof ≈ 1) and finds c within 3 σ of its Cramér–Rao bound for this flight."""
    truth = drawn_tolerances(BASE, np.random.default_rng(0), (AIR,))
    assert truth.sound_speed_scale[0] == pytest.approx(SOUND_SPEED_30C_SCALE) and SOUND_SPEED_30C_SCALE > 0.016
    sig, ph, az, pos = _windows(truth, [(1.6, 1.6), (3.4, 3.0)], 2, 30.0, seed=0)
    groups = ("wall_gamma", "sound_speed")
    cfg = CalibrationConfig(body_groups=("sound_speed",), joint_groups=groups)
    cal, fitted = calibrate(BASE, sig, ph, az, lambda sc: build_estimator("ml", sc), cfg=cfg)
    assert cal.fit["joint"]["converged"] and cal.fit["joint"]["chi2_per_dof"] < 1.2, cal.fit
    poses = torch.cat([pos, az[:, None]], -1)
    jac = nuisance_jacobian(truth.scene_for(BASE), poses, ph + torch.as_tensor(truth.rotor_phase_rad)[:, None], groups)
    keep = jac.columns(groups)
    sigma = float(np.sqrt(np.linalg.inv(calibration_information(jac.fisher(30.0), keep).numpy())[-1, -1]))
    assert jac.names[keep[-1]] == "sound_speed[0]" and sigma < 0.003  # the flight resolves 30 °C at > 5 σ
    err = float(cal.sound_speed_scale[0] - truth.sound_speed_scale[0])
    print(
        f"c: fitted {cal.fit['speed_of_sound_m_s']:.2f} m/s, truth {343 * (1 + SOUND_SPEED_30C_SCALE):.2f}, "
        f"σ {343 * sigma:.2f} m/s, z {err / sigma:+.2f}"
    )
    # within 3 σ of the truth (measured +0.61 σ), and far nearer it than the model's 20 °C
    assert abs(err) < 3 * sigma and abs(err) < 0.25 * SOUND_SPEED_30C_SCALE, (err, sigma)
    assert cal.fit["speed_of_sound_m_s"] == pytest.approx(BASE.speed_of_sound_m_s * (1 + cal.sound_speed_scale[0]))
    np.testing.assert_allclose(cal.wall_gamma, truth.wall_gamma, atol=0.05)
    assert float((fitted - pos).norm(dim=-1).max()) < 0.05
