"""The posterior-mean localizer: its gridded costs, the cut-over to ML, and its gain at 10 dB."""

from __future__ import annotations

import math

import pytest
import torch
from rotorloc.models.harness import simulate_windows
from rotorloc.models.physics.ml_estimator import MaximumLikelihoodLocalizer
from rotorloc.models.physics.posterior_mean import PosteriorConfig, PosteriorMeanLocalizer
from rotorloc.sim.presets import preset
from rotorloc.sim.scene import Scene

SCENE = Scene()


@pytest.fixture(scope="module")
def mmse() -> PosteriorMeanLocalizer:
    return PosteriorMeanLocalizer(SCENE)


def _windows(n: int, seed: int, snr_db: float, modulation: str):
    gen = torch.Generator().manual_seed(seed)
    pos = 0.93 + 3.14 * torch.rand(n, 2, generator=gen)
    az = 2 * math.pi * torch.rand(n, generator=gen)
    ph = torch.as_tensor(preset(modulation).phase_samples(SCENE.period_samples), dtype=torch.float32)
    sig, real = simulate_windows(SCENE.tensors(torch.float32), pos, az, ph, snr_db, math.inf, gen)
    return pos, az, sig, real


def test_the_separable_costs_equal_the_cost_of_each_pose(mmse):
    _, az, sig, real = _windows(2, seed=3, snr_db=15.0, modulation="gradual_frequency")
    ml = mmse.ml
    w = ml.prepare(sig, real, az)
    az_, mod, fold, x = w.azimuth_rad, w.modulation, w.support, w.spectrum
    xs, ys = torch.tensor([1.0, 2.2, 3.9]), torch.tensor([0.95, 2.5, 4.0, 4.05])
    cost, poses = ml.separable_costs(x, az_, mod, fold, mmse.sep, xs, ys)
    gx, gy = torch.meshgrid(xs, ys, indexing="ij")
    grid = torch.stack([gx.reshape(-1), gy.reshape(-1)], -1).expand(2, -1, 2)
    direct = ml._cost(x, ml._synth(grid, az_, mod, fold), fold[3]).reshape(2, 3, 4)
    assert float(((cost - direct) / direct).abs().max()) < 1e-4  # float32 sums of large terms
    assert poses == pytest.approx((3 + 4) / 2)  # half a pose per grid line


def test_a_narrow_posterior_returns_the_ml_fit(mmse):
    _, az, sig, real = _windows(4, seed=5, snr_db=40.0, modulation="slow_sine")
    ml_fit = MaximumLikelihoodLocalizer(SCENE).fit(sig, real, az)
    assert (mmse.spacing(ml_fit.covariance_m2) == 0).all()
    fit = mmse.fit(sig, real, az)
    assert torch.equal(fit.position_m, ml_fit.position_m) and fit.evaluations == ml_fit.evaluations


def test_the_grid_follows_the_narrowest_standard_deviation(mmse):
    cov = torch.diag_embed(torch.tensor([[0.2, 0.2], [0.06, 0.5], [0.04, 0.04], [0.02, 1.0]]) ** 2)
    want = [[0.1, 0.1], [0.075, 0.1], [0.05, 0.05], [0.0, 0.0]]  # an unresolved axis: no grid at all
    assert mmse.spacing(cov).flatten().tolist() == pytest.approx(sum(want, []))
    with pytest.raises(ValueError, match="decreasing"):
        PosteriorMeanLocalizer(SCENE, PosteriorConfig(spacings_m=(0.05, 0.1)))


def test_at_10_db_the_posterior_mean_beats_ml_and_its_covariance_is_calibrated(mmse):
    """offset at 10 dB: ML's outliers are many (exact ML ≈ 2 × the bound, MMSE ≈ 1.7 ×:
    `reports/eval/threshold/`); averaged over the prior E‖θ̂ − θ‖² = E tr Σ̂ for the posterior's own Σ̂."""
    pos, az, sig, real = _windows(48, seed=9, snr_db=10.0, modulation="offset")
    ml_fit = mmse.ml.fit(sig, real, az)
    fit = mmse.fit(sig, real, az)
    # gridded: the windows away from the walls (nearer, an image pins one axis to ≈ 1 cm)
    assert (mmse.spacing(ml_fit.covariance_m2)[:, 0] > 0).float().mean() > 0.5
    err_ml = (ml_fit.position_m - pos).double().norm(dim=-1).pow(2)
    err = (fit.position_m - pos).double().norm(dim=-1).pow(2)
    assert float(err.mean()) < 0.95 * float(err_ml.mean()), (err.mean(), err_ml.mean())  # 0.89 here
    calib = float(err.mean() / fit.covariance_m2.double().diagonal(dim1=-2, dim2=-1).sum(-1).mean())
    assert 0.5 < calib < 1.6, calib


def test_the_registry_builds_it_with_the_ml_fit_options():
    from rotorloc.models.estimators import build_estimator

    est = build_estimator("mmse", SCENE, {"grid_per_sigma": 2.0, "ml_n_starts": 2})
    assert isinstance(est, PosteriorMeanLocalizer)
    assert est.cfg.grid_per_sigma == 2.0 and est.ml.cfg.n_starts == 2
