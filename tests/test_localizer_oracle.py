"""The maximum-likelihood localizer on windows it did not simulate itself.

The windows come from the independent direct sum (`tests/oracle_direct_sum.py`), the noise
from NumPy, and the bound they are held to from central differences of that oracle — not from
the estimator's spectral model or the project's `crb`. The acceptance interval of the
efficiency statistic is the project's stated efficiency widened by the χ² sampling interval of
the number of windows (`tests/efficiency_interval.py`); a deliberately worse estimator (its
errors inflated to 1.3 × the bound, or biased by 1.5 bound standard deviations) must fail it.
"""

from __future__ import annotations

import math

import numpy as np
import oracle_direct_sum as oracle
import pytest
import torch
from efficiency_interval import (
    bias_along_weakest,
    inflate,
    mahalanobis_interval,
    mahalanobis_statistic,
)
from rotorloc.models.physics.ml_estimator import FitStatus, MaximumLikelihoodLocalizer
from rotorloc.sim.room import Room
from rotorloc.sim.scene import Scene

SETUP = oracle.load_setup()
SNR_DB = 25.0
N_WINDOWS = 192  # enough to tell the stated 1.08 × the bound from 1.3 × at 99 %
ALLOWED_LO, ALLOWED_HI = 0.95, 4.05  # inside the grid's [0.93, 4.07] m (REFERENCE.md)


@pytest.fixture(scope="module")
def unmodulated_fits():
    """Oracle windows at 25 dB (φ = 0: the oracle's closed form), their ML fits and the oracle's Fisher."""
    rng = np.random.default_rng(2026)
    pos = rng.uniform(ALLOWED_LO, ALLOWED_HI, (N_WINDOWS, 2))
    az = rng.uniform(0, 2 * math.pi, N_WINDOWS)
    poses = np.concatenate([pos, az[:, None]], -1)
    clean = oracle.steady_signals(SETUP, poses)  # (N, M, 1025)
    noisy = clean + np.stack([oracle.sensor_noise(c, SNR_DB, rng) for c in clean])
    fisher, _ = oracle.fisher_fd(SETUP, poses, SNR_DB, n_samples=clean.shape[-1])  # the window the fit sees
    fit = _fit(Scene(), noisy, az)
    return pos, fisher, fit, noisy, az


def _fit(scene: Scene, noisy: np.ndarray, az: np.ndarray):
    return MaximumLikelihoodLocalizer(scene).fit(
        torch.as_tensor(noisy, dtype=torch.float32),
        torch.zeros(len(az), len(SETUP.spin), oracle.SAMPLES_PER_REV * oracle.PERIOD_REVS),
        torch.as_tensor(az, dtype=torch.float32),
    )


def test_ml_is_as_efficient_as_stated_on_oracle_windows(unmodulated_fits):
    pos, fisher, fit, _, _ = unmodulated_fits
    assert (fit.status == int(FitStatus.CONVERGED)).all(), fit.status
    err = fit.position_m.double().numpy() - pos
    lo, hi = mahalanobis_interval(N_WINDOWS)
    stat = mahalanobis_statistic(err, fisher)
    assert lo < stat < hi, (stat, lo, hi)
    # the interval has teeth: 1.3 × the bound (what the old 10-window test let through) fails,
    # and so does a bias of 1.5 standard deviations of the bound
    rng = np.random.default_rng(7)
    assert mahalanobis_statistic(inflate(err, fisher, 1.3, rng), fisher) > hi
    assert mahalanobis_statistic(err + bias_along_weakest(fisher, 1.5), fisher) > hi


def test_ml_on_a_perturbed_forward_model_fails_the_efficiency_interval(unmodulated_fits):
    """The same windows fitted with the walls' reflection 10 % off in the estimator's model
    (γ 0.5 → 0.45): the statistic lands far above the interval (≈ 17 against 1.4 on all 192
    windows, measured 2026-12-17), so the first 24 windows suffice."""
    pos, fisher, _, noisy, az = unmodulated_fits
    n = 24
    ref = Scene()
    wrong = Scene(room=Room.rectangle(*SETUP.room_m, 0.45, max_order=ref.room.max_order))
    fit = _fit(wrong, noisy[:n], az[:n])
    err = fit.position_m.double().numpy() - pos[:n]
    assert mahalanobis_statistic(err, fisher[:n]) > mahalanobis_interval(n)[1]


def test_ml_reports_the_oracles_bound_as_its_covariance(unmodulated_fits):
    """The fit's covariance (σ̂² read from the off-support bins times its model's inverse Fisher)
    is the oracle's F⁻¹ on average: its mean over the windows is 1 to within 3 standard errors
    of the windows' own scatter (σ̂² of one window scatters by ≈ 5 %)."""
    _, fisher, fit, _, _ = unmodulated_fits
    ratio = np.sqrt(np.linalg.det(fit.covariance_m2.double().numpy()) * np.linalg.det(fisher))
    margin = 3 * ratio.std(ddof=1) / math.sqrt(len(ratio))
    assert abs(float(ratio.mean()) - 1) < margin, (ratio.mean(), margin)
    # a bound 5 % off (the model's σ² or F that far out) would fail it
    assert margin < 0.05 / 2


@pytest.mark.slow
def test_noiseless_modulated_oracle_windows_are_localized_below_a_millimetre():
    """Four rotors each modulated differently (the oracle's sample-by-sample sum, ≈ 5–20 s a window)."""
    phi = oracle.sine_phases(SETUP, np.radians([20.0, 10.0, 20.0 / 3, 5.0]), np.array([1, 2, 3, 4]))
    poses = np.array([[1.3, 3.4, 0.4], [3.7, 2.1, 5.0]])
    sig = np.stack([oracle.signals(SETUP, p, phi) for p in poses])
    ph = torch.as_tensor(oracle.grid_samples(SETUP, phi, len(SETUP.spin)), dtype=torch.float32)
    fit = MaximumLikelihoodLocalizer(Scene()).fit(
        torch.as_tensor(sig, dtype=torch.float32),
        ph.expand(len(poses), *ph.shape),
        torch.as_tensor(poses[:, 2], dtype=torch.float32),
    )
    assert (fit.status == int(FitStatus.CONVERGED)).all(), fit.status
    assert float((fit.position_m.double().numpy() - poses[:, :2]).__abs__().max()) < 1e-3
