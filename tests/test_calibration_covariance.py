"""An honest covariance (models/physics/calibration_covariance.py): what the model leaves unknown
enters the published covariance, so the normalized estimation error squared (NEES) stays at its
dimension where the residual test cannot see the error."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from rotorloc.models.estimators import build_estimator
from rotorloc.models.physics.calibration import CalibratedEstimator, Calibration, CalibrationError
from rotorloc.models.physics.calibration_covariance import (
    nuisance_covariance,
    position_variance_m2,
    propagated,
    survey_variance_m2,
)
from rotorloc.models.physics.field_truth import recorded_windows
from rotorloc.sim.config import load_scene
from rotorloc.sim.presets import preset

BASE = load_scene("reference")
N = BASE.period_samples
ROOM_SURVEY = 0.02  # the room's dimensions known to ±2 % (uniform): σ 2 %/√3
SPOTS = [(2.5, 2.5), (1.8, 3.2), (3.5, 3.5)]  # the middle, off it, and near a corner


def test_the_propagated_term_is_the_estimates_spread_under_the_nuisances_covariance():
    """Linear-Gaussian check of Σ = F_θθ⁻¹ + G Σ_ν Gᵀ: the position fitted with ν fixed at a
    draw ν̂ ~ N(ν, Σ_ν) errs by −G δν, whose sample covariance the formula must give."""
    rng = np.random.default_rng(0)
    a = torch.as_tensor(rng.normal(size=(3, 40, 5)))  # 3 windows, 40 residual rows, (x, y) + 3 nuisances
    info = a.transpose(1, 2) @ a
    nu_cov = nuisance_covariance(info)
    assert torch.allclose(nu_cov, nuisance_covariance(info, 0.5))  # χ²/dof below 1 does not shrink it
    assert torch.allclose(nuisance_covariance(info, 2.0), 2 * nu_cov)
    c0, extra = propagated(info, nu_cov)
    dnu = rng.multivariate_normal(np.zeros(3), nu_cov.numpy(), 20000)
    g = torch.linalg.solve(info[:, :2, :2], info[:, :2, 2:]).numpy()
    err = -np.einsum("jpk,nk->jnp", g, dnu)
    sample = np.einsum("jnp,jnq->jpq", err, err) / len(dnu)
    np.testing.assert_allclose(sample, extra.numpy(), rtol=0.05, atol=1e-3 * float(extra.abs().max()))
    assert position_variance_m2(info, nu_cov) == float(extra.diagonal(dim1=1, dim2=2).mean())
    np.testing.assert_allclose(c0.numpy(), np.linalg.inv(info[:, :2, :2].numpy()))


def _nees(cov_extra_m2: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(NEES with the survey's variance, NEES of the fit alone, χ²/D) of windows at SPOTS in rooms
    off by (±σ, ±σ): the four corners have the survey's second moments exactly, so a sample this
    small measures the covariance, not the luck of its draws. Fitted from the truth (the basin is
    not the question)."""
    gen = torch.Generator().manual_seed(0)
    ph = preset("slow_sine").phase_samples(N).double()
    cal = Calibration.nominal(BASE)
    cal.position_variance_m2 = cov_extra_m2
    est = CalibratedEstimator(lambda sc: build_estimator("ml", sc), BASE, cal)
    sigma = ROOM_SURVEY / math.sqrt(3)
    truths = []
    for sx, sy in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
        truth = Calibration.nominal(BASE)
        truth.room_scale = sigma * np.array([sx, sy], dtype=float)
        truths.append(truth)
    q, q0, ratio = [], [], []
    pos = torch.tensor(SPOTS, dtype=torch.float64)
    for k, truth in enumerate(truths):
        az = torch.tensor([0.4 + 1.7 * k + 0.9 * i for i in range(len(SPOTS))], dtype=torch.float64)
        sig, reported = recorded_windows(truth, BASE, torch.cat([pos, az[:, None]], -1), ph, 30.0, gen)
        r = est.fit(sig.float(), reported.float(), az.float(), initial_m=pos[:, None].clone())
        e = (r.position_m.double() - pos).numpy()
        cov = r.covariance_m2.double().numpy()
        q += [ei @ np.linalg.solve(ci, ei) for ei, ci in zip(e, cov, strict=True)]
        q0 += [ei @ np.linalg.solve(ci - cov_extra_m2 * np.eye(2), ei) for ei, ci in zip(e, cov, strict=True)]
        ratio += r.residual_ratio.tolist()
    return np.array(q), np.array(q0), np.array(ratio)


def test_a_room_known_to_its_survey_is_published_with_an_honest_covariance():
    """The failure this guards against: a room 2 % off the model passes the residual test (χ²/D ≈ 1:
    the stretch is nearly a shift of the position) with σ 3–5× too small (NEES ≫ 2). With the
    survey's ±2 % propagated (`survey_variance_m2` at the same spots), NEES is near 2."""
    probes = torch.tensor([[x, y, 0.0] for x, y in SPOTS], dtype=torch.float64)
    ph = preset("slow_sine").phase_samples(N).double()
    v = survey_variance_m2(BASE, probes, ph, {"room_scale": ROOM_SURVEY / math.sqrt(3)})
    q, q0, ratio = _nees(v)
    print(f"survey σ {100 * math.sqrt(v):.2f} cm; NEES {q.mean():.2f} (fit alone {q0.mean():.2f}); χ²/D {ratio}")
    print("NEES per window", np.round(q, 2))
    assert np.all(np.abs(ratio - 1) < 0.2), ratio  # the residual cannot see it …
    assert q0.mean() > 6.0, q0  # … the fit's own covariance is 2×+ too small in σ …
    assert 0.7 * 2 <= q.mean() <= 1.5 * 2, q  # … the survey's term makes it honest


def test_the_calibrations_variance_is_filed_and_published_with_every_window(tmp_path):
    """File version 3 carries v; versions 1 and 2 read with 0 (the fit's covariance alone, as then);
    a bad v is named. The calibrated estimator publishes the fit's covariance + v I."""
    cal = Calibration.nominal(BASE)
    cal.position_variance_m2 = 4e-4
    path = cal.save(tmp_path / "cal.json")
    data = json.loads(path.read_text())
    assert data["version"] == 3 and Calibration.load(path, BASE).position_variance_m2 == 4e-4
    (tmp_path / "v2.json").write_text(json.dumps(data | {"version": 2}))
    assert Calibration.load(tmp_path / "v2.json", BASE).position_variance_m2 == 0.0
    for bad in (-1e-4, "wide", None, True):
        (tmp_path / "bad.json").write_text(json.dumps(data | {"position_variance_m2": bad}))
        with pytest.raises(CalibrationError, match="position_variance_m2 must be a finite number"):
            Calibration.load(tmp_path / "bad.json", BASE)

    gen = torch.Generator().manual_seed(3)
    ph = preset("slow_sine").phase_samples(N).double()
    pose = torch.tensor([[2.2, 2.9, 0.7]], dtype=torch.float64)
    sig, reported = recorded_windows(Calibration.nominal(BASE), BASE, pose, ph, 30.0, gen)
    start = pose[:, None, :2].clone()
    plain = build_estimator("ml", BASE).fit(sig.float(), reported.float(), pose[:, 2].float(), initial_m=start)
    wrapped = CalibratedEstimator(lambda sc: build_estimator("ml", sc), BASE, cal)
    widened = wrapped.fit(sig.float(), reported.float(), pose[:, 2].float(), initial_m=start)
    torch.testing.assert_close(widened.position_m, plain.position_m)
    torch.testing.assert_close(widened.covariance_m2 - plain.covariance_m2, 4e-4 * torch.eye(2)[None])


def test_the_companion_localizes_on_the_calibration_and_publishes_its_covariance(tmp_path):
    """`localizer.calibration` (relative to the config file) loads the calibrated estimator; its
    windows' covariance, what the localizer aggregates and publishes, is the fit's + v I;
    a bad file stops the daemon with a message naming the field."""
    from rotorloc.companion.config import config_from_dict
    from rotorloc.companion.estimator import EstimatorLoadError, load_estimator
    from rotorloc.companion.estimator_worker import run_window

    cal = Calibration.nominal(BASE)
    cal.position_variance_m2 = 9e-4
    cal.save(tmp_path / "cal.json")
    data = {"link": {"url": "udpout://127.0.0.1:14580"}, "localizer": {"calibration": "cal.json"}}
    cfg = config_from_dict(data, tmp_path)
    assert cfg.localizer.calibration == str(tmp_path / "cal.json")
    gen = torch.Generator().manual_seed(5)
    ph = preset("slow_sine").phase_samples(N).double()
    pose = torch.tensor([[2.6, 2.2, 1.1]], dtype=torch.float64)
    sig, reported = recorded_windows(Calibration.nominal(BASE), BASE, pose, ph, 30.0, gen)
    window = (sig[0].float().numpy(), reported[0].float().numpy(), 1.1)
    pos, ok, _, _, cov = run_window(load_estimator("physics", BASE, None, cfg.localizer.calibration), None, *window)
    pos0, ok0, _, _, cov0 = run_window(load_estimator("physics", BASE), None, *window)
    assert ok and ok0 and np.allclose(pos, pos0)
    np.testing.assert_allclose(cov - cov0, 9e-4 * np.eye(2), atol=1e-9)
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(EstimatorLoadError, match=r"with calibration .*bad.json failed to load: .*bad.json: not JSON"):
        load_estimator("physics", BASE, None, str(tmp_path / "bad.json"))
