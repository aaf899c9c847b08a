"""The 3-D ML localizer's claims at a sampled level: the height search, noiseless
accuracy, and errors at the 3-D Cramér–Rao bound. The full measurement (32 windows a row,
20–60 dB, full search one window a call) is `benchmarks/ml_efficiency_3d.py`
(benchmarks/RESULTS.md); these hold it in seconds."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import torch
from efficiency_interval import bias_along_weakest, inflate, mahalanobis_interval, mahalanobis_statistic
from rotorloc.models.harness import simulate_windows
from rotorloc.models.physics.crb import CRBConfig, fisher_information
from rotorloc.models.physics.lm_solver import FitStatus
from rotorloc.models.physics.ml_estimator import MaximumLikelihoodLocalizer, MLConfig
from rotorloc.models.physics.spectral_model import SpectralModel
from rotorloc.sim.config import load_scene
from rotorloc.sim.presets import preset

ROOM3D = load_scene("room3d-5x5x3")
# benchmarks/ml_efficiency_3d.py's 40–60 dB rows after the height scan (RESULTS.md): √(mean eᵀFe/3)
# 0.95–1.06, bootstrap 95 % intervals within 0.83–1.20; stated as 0.85–1.15, and widened here by the
# test's own windows' χ² sampling interval
STATED_3D_RMS_OVER_CRB = (0.85, 1.15)
N_WINDOWS = 24
SNR_DB = 40.0


@pytest.fixture(scope="module")
def ml() -> MaximumLikelihoodLocalizer:
    return MaximumLikelihoodLocalizer(ROOM3D)


def _phases(dtype=torch.float32) -> torch.Tensor:
    return torch.as_tensor(preset("slow_sine").phase_samples(ROOM3D.period_samples), dtype=dtype)


def test_a_window_the_grid_puts_at_the_wrong_height_is_refitted_below_a_millimetre(ml):
    """Window 23 of the benchmark's seed-0 sweep: every coarse-grid start ends 0.57 m too high (the
    floor and ceiling images repeat the cost along z), refused noiseless and accepted at 50 dB. The
    scan along z at the fit's (x, y) finds the true height's basin."""
    truth, az = torch.tensor([[3.4906, 3.4205, 1.2711]]), torch.tensor([3.8867])
    sig, real = simulate_windows(ROOM3D.tensors(torch.float32), truth, az, _phases(), math.inf, math.inf)
    with torch.no_grad():
        fit = ml.fit(sig, real, az)
        without = MaximumLikelihoodLocalizer(ROOM3D, replace(MLConfig(), height_restarts=0)).fit(sig, real, az)
    assert int(fit.status[0]) == int(FitStatus.CONVERGED)
    assert float((fit.position_m - truth).norm()) < 1e-3
    # the estimator without the height scan: the wrong basin (this test fails for it)
    assert float((without.position_m[0, 2] - truth[0, 2]).abs()) > 0.3


def test_errors_at_40_db_in_the_3d_room_match_the_inverse_fisher_covariance(ml):
    """T = mean eᵀFe/3 ~ κ² χ²_{3N}/3N over N windows (`tests/efficiency_interval.py`, P = 3), held
    to the stated 3-D range widened by that interval. Fitted from 5 cm off the truth in x, y, z (the
    companion's tracking start: the local efficiency; the search is the test above and the
    benchmark). 24 windows (72 degrees of freedom) tell the stated 1.15 from 1.6 × the bound or a
    bias of 3 standard deviations, not from 1.2: that is the benchmark's bootstrap interval's job."""
    gen = torch.Generator().manual_seed(11)
    lo, hi = ml._box()
    xy = lo[:2] + (hi[:2] - lo[:2]) * torch.rand(N_WINDOWS, 2, generator=gen)
    truth = torch.cat([xy, 1.0 + torch.rand(N_WINDOWS, 1, generator=gen)], -1)
    az = 2 * math.pi * torch.rand(N_WINDOWS, generator=gen)
    sig, real = simulate_windows(ROOM3D.tensors(torch.float32), truth, az, _phases(), SNR_DB, math.inf, gen)
    with torch.no_grad():
        fit = ml.fit(sig, real, az, initial_m=(truth + 0.05)[:, None])
    assert (fit.status == int(FitStatus.CONVERGED)).all(), fit.status
    poses = torch.cat([truth, az[:, None]], -1).double()
    fis, _ = fisher_information(SpectralModel(ROOM3D, CRBConfig().spectral), poses, _phases(torch.float64), SNR_DB)
    e, f = (fit.position_m - truth).double().numpy(), fis.numpy()
    low, high = mahalanobis_interval(N_WINDOWS, STATED_3D_RMS_OVER_CRB, dim=3)
    stat = mahalanobis_statistic(e, f)
    assert low < stat < high, (stat, low, high)
    # worse estimators fail: 1.6 × the bound, or a bias of 3 σ along each window's weakest direction (it adds 3 to T)
    assert mahalanobis_statistic(inflate(e, f, 1.6, np.random.default_rng(0)), f) > high
    assert mahalanobis_statistic(e + bias_along_weakest(f, 3.0), f) > high


def test_the_secant_convergence_test_saves_poses_and_keeps_the_tracked_estimates(ml):
    """A tracked fit (the companion's, from 3 cm off) whose last step was short is judged converged
    from the secant-updated Jacobian (`lm_solver`): fewer forward poses, the same positions as the
    exact test's, the covariance within 2k|δ| (≤ 5 %, as a matrix norm) of it."""
    gen = torch.Generator().manual_seed(5)
    n = 6
    truth = torch.tensor([[2.3, 2.6, 1.2]]) + 0.3 * torch.rand(n, 3, generator=gen)
    az = 2 * math.pi * torch.rand(n, generator=gen)
    sig, real = simulate_windows(ml.model.st, truth, az, _phases(), 20.0, math.inf, gen)
    exact = MaximumLikelihoodLocalizer(ROOM3D, replace(ml.cfg, secant_max_step_m=0.0))
    saved = 0.0
    for k in range(n):
        args = (sig[k : k + 1], real[k : k + 1], az[k : k + 1], (truth[k : k + 1] + 0.03)[:, None])
        with torch.no_grad():
            fast, slow = ml.fit(*args), exact.fit(*args)
        torch.testing.assert_close(fast.position_m, slow.position_m, rtol=0, atol=1e-6)
        assert fast.status.tolist() == slow.status.tolist() == [int(FitStatus.CONVERGED)]
        assert (fast.covariance_m2 - slow.covariance_m2).norm() <= 0.05 * slow.covariance_m2.norm()
        assert fast.evaluations <= slow.evaluations
        saved += slow.evaluations - fast.evaluations
    assert saved >= 6  # three poses (the last Jacobian) on at least two windows of six
