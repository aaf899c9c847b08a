"""Maximum likelihood by analysis-by-synthesis: exact model, noiseless accuracy, efficiency."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from efficiency_interval import inflate, mahalanobis_interval, mahalanobis_statistic
from rotorloc.models.harness import simulate_windows
from rotorloc.models.physics.crb import CRBConfig, fisher_information
from rotorloc.models.physics.ml_estimator import FitStatus, MaximumLikelihoodLocalizer, MLConfig
from rotorloc.models.physics.spectral_model import SpectralConfig, SpectralModel
from rotorloc.sim.config import load_scene
from rotorloc.sim.presets import preset
from rotorloc.sim.scene import Scene
from rotorloc.sim.synthesis import synthesize

SCENE = Scene()


@pytest.fixture(scope="module")
def localizer() -> MaximumLikelihoodLocalizer:
    return MaximumLikelihoodLocalizer(SCENE)


def _phases(name: str, dtype=torch.float32) -> torch.Tensor:
    return torch.as_tensor(preset(name).phase_samples(SCENE.period_samples), dtype=dtype)


def _windows(n: int, seed: int, snr_db: float, modulation: str = "slow_sine", scene: Scene = SCENE):
    gen = torch.Generator().manual_seed(seed)
    pos = 0.95 + 3.1 * torch.rand(n, 2, generator=gen)
    az = 2 * math.pi * torch.rand(n, generator=gen)
    sig, ph = simulate_windows(scene.tensors(torch.float32), pos, az, _phases(modulation), snr_db, math.inf, gen)
    return pos, az, sig, ph


def test_rfft_model_equals_the_forward_model_synthesis():
    ph = _phases("gradual_frequency", torch.float64)
    poses = torch.tensor([[1.2, 3.1, 0.3], [3.9, 1.0, 2.0]], dtype=torch.float64)
    sig = synthesize(SCENE.tensors(torch.float64), poses, ph)
    model = SpectralModel(SCENE, SpectralConfig(band_tol=1e-9, taylor_tol=1e-9, dtype=torch.float64))
    mod = model.modulation(ph.expand(2, *ph.shape))
    fold = model.support(mod.n)
    s = model.rfft_model(poses[:, None], mod, fold)[:, 0]
    x, noise_var = model.measure(sig, fold[0])
    # 1e-8 (160 dB): the synthesis may sum the sources through a tabulated radiation
    assert float((s - x).abs().max() / x.abs().max()) < 1e-8
    assert float(noise_var.max()) < 1e-25 * float(sig.pow(2).mean())  # nothing off the support


def test_the_tabulated_model_equals_the_summed_one():
    ph = _phases("offset_quadrature")
    # one pose 0.95 m from a wall: a microphone's mirror inside the table's radius (summed exactly)
    poses = torch.tensor([[[1.2, 3.1, 0.3], [3.9, 1.0, 2.0], [0.95, 2.5, 0.7]]])
    models = [SpectralModel(SCENE, SpectralConfig(tabulated=t)) for t in (False, True)]
    mod = models[0].modulation(ph[None])
    fold = models[0].support(mod.n)
    exact, table = (m.rfft_model(poses, mod, fold) for m in models)
    assert 0 < float((table - exact).abs().max() / exact.abs().max()) < 2e-5  # the table's 4e-6, float32


def test_the_separable_jacobian_gives_the_same_fit_with_fewer_poses():
    _, az, sig, ph = _windows(6, seed=11, snr_db=25.0, modulation="gradual_frequency")
    fits = [MaximumLikelihoodLocalizer(SCENE, MLConfig(separable_jacobian=s)).fit(sig, ph, az) for s in (False, True)]
    assert float((fits[0].position_m - fits[1].position_m).norm(dim=-1).max()) < 2e-4  # float32 FD Jacobians
    assert fits[1].evaluations < 0.9 * fits[0].evaluations


def test_the_race_does_not_stop_a_start_still_far_from_its_minimum():
    """Window 15 of the efficiency sweep (offset, 20 dB): the start in the true basin stays
    > 50 σ̂² behind another for its first iterations (its first steps are rejected); stopping it
    on its cost alone ends 1.09 m off, in a basin 155 σ̂² worse."""
    from rotorloc.models.physics.efficiency import EfficiencySpec, sweep_windows

    spec = EfficiencySpec(modulations=("offset",), windows=192)
    pos, az, ph = sweep_windows(spec, SCENE, "offset")
    noise = torch.Generator().manual_seed(spec.seed + 2000)  # the sweep's 20 dB draw, first batch
    sig, real = simulate_windows(SCENE.tensors(torch.float32), pos[:32], az[:32], ph, 20.0, math.inf, noise)
    w = slice(15, 16)
    for predicted, (lo, hi) in ((False, (0.8, 1.5)), (True, (0.0, 0.15))):
        fit = MaximumLikelihoodLocalizer(SCENE, MLConfig(race_predicted=predicted)).fit(sig[w], real[w], az[w])
        assert lo <= float((fit.position_m[0] - pos[15]).norm()) < hi, predicted


def test_noise_variance_is_read_from_the_bins_off_the_support():
    model = SpectralModel(SCENE)
    mod = model.modulation(_phases("slow_sine").expand(3, 4, -1))
    fold = model.support(mod.n)
    gen = torch.Generator().manual_seed(5)
    sigma = torch.tensor([0.01, 0.1, 1.0])
    noise = torch.randn(3, 8, 1025, generator=gen) * sigma[:, None, None]
    _, var = model.measure(noise, fold[0])
    torch.testing.assert_close(var, sigma**2, rtol=0.06, atol=0)


def test_the_noise_is_read_next_to_the_support_where_a_filter_shapes_it():
    """The companion resamples its audio through an anti-aliasing low-pass (`companion.resample`,
    cutoff 0.9 × Nyquist): the top of the band carries less noise than the support's bins. Read
    from every off-support bin, σ̂² came out low and the residual test refused a window in eight
    (χ²/D ≈ 1.3 on the demo's flight)."""
    model = SpectralModel(SCENE)
    mod = model.modulation(_phases("slow_sine")[None])
    fold = model.support(mod.n)
    spec = torch.fft.rfft(torch.randn(64, 8, 1024, generator=torch.Generator().manual_seed(6)), dim=-1)
    spec[..., 400:] *= 0.2  # the filter's transition and stop band
    noise = torch.fft.irfft(spec, n=1024, dim=-1)
    _, var = model.measure(noise, fold[0])
    # σ̂² is a median over 192 bins (robust to tones): 3.3 % scatter per window, 1.3 × a mean's
    torch.testing.assert_close(var, torch.ones(64), rtol=0.11, atol=0)
    assert abs(float(var.mean()) - 1) < 0.02  # and unbiased (64 windows: 0.4 % standard error)
    _, var_all = SpectralModel(SCENE, SpectralConfig(local_noise_bins=0)).measure(noise, fold[0])
    assert float(var_all.mean()) < 0.9  # every off-support bin: biased low by the stop band (median 0.86)


def test_noiseless_windows_are_localized_below_a_millimetre(localizer):
    pos, az, sig, ph = _windows(4, seed=0, snr_db=math.inf, modulation="gradual_frequency")
    fit = localizer.fit(sig, ph, az)
    err = (fit.position_m - pos).norm(dim=-1)
    assert (fit.status == int(FitStatus.CONVERGED)).all(), fit.status
    assert float(err.max()) < 1e-3


def test_errors_at_25_db_match_the_inverse_fisher_covariance(localizer):
    """Efficiency: the Mahalanobis errors eᵀ F e of an estimator at κ × the bound average 2κ²
    (κ² χ²₂). Held to the stated κ = 0.88–1.08 widened by the χ² interval of the windows
    (`tests/efficiency_interval.py`): 192 windows tell 1.08 from 1.3 (the old 10 windows' test
    passed up to ≈ 1.3 × the bound)."""
    n_windows = 192
    pos, az, sig, ph = _windows(n_windows, seed=3, snr_db=25.0, modulation="constant")
    fit = localizer.fit(sig, ph, az)
    assert (fit.status == int(FitStatus.CONVERGED)).all(), fit.status
    poses = torch.cat([pos, az[:, None]], -1).double()
    model = SpectralModel(SCENE, CRBConfig().spectral)
    fis, _ = fisher_information(model, poses, _phases("constant", torch.float64), 25.0)
    e = (fit.position_m - pos).double()
    lo, hi = mahalanobis_interval(n_windows)
    stat = mahalanobis_statistic(e.numpy(), fis.numpy())
    assert lo < stat < hi, (stat, lo, hi)
    worse = inflate(e.numpy(), fis.numpy(), 1.3, np.random.default_rng(3))  # a 1.3 × estimator fails
    assert mahalanobis_statistic(worse, fis.numpy()) > hi
    # the estimator's own covariance (σ̂² from the off-support bins) is the same inverse Fisher
    # (over 192 windows: its mean is 1 within 3 standard errors of the windows' scatter)
    ratio = (torch.linalg.det(fit.covariance_m2.double()) * torch.linalg.det(fis)).sqrt()
    assert abs(float(ratio.mean()) - 1) < 3 * float(ratio.std()) / n_windows**0.5, ratio


def test_a_room_unlike_the_model_fails_the_residual_test():
    localizer = MaximumLikelihoodLocalizer(SCENE, MLConfig(max_iterations=8))
    wrong = load_scene("gamma-0.95")
    _, az, sig, ph = _windows(2, seed=7, snr_db=40.0, modulation="constant", scene=wrong)
    fit = localizer.fit(sig, ph, az)
    assert (fit.status != int(FitStatus.CONVERGED)).all(), fit.status  # mismatch or no convergence
    assert (fit.residual_ratio > 2).all(), fit.residual_ratio  # χ²: far more residual than noise
    est = localizer.estimate(sig, ph, az)
    assert not est.ok.any()
    # each refusal says why: its status and the residual against the noise
    assert all(w.split(",")[0] in ("residual_mismatch", "max_iterations", "stalled") and "χ²/D" in w for w in est.why)


def test_a_window_shorter_than_a_period_is_refused(localizer):
    with pytest.raises(ValueError, match="at least one period"):
        localizer.fit(torch.zeros(1, 8, 100), _phases("constant")[None], torch.zeros(1))


def test_windows_on_the_edge_of_the_allowed_grid_converge_in_their_basin(localizer):
    """Grid positions 0.93 m from a wall lie among the ridges where equivalent-source images
    pass through microphones, and half their noise draws put the optimum outside the box."""
    pos = torch.tensor([[0.93, 1.0819], [4.07, 3.1584]]).repeat_interleave(4, 0)
    az = torch.arange(4.0).repeat(2) * math.pi / 2
    gen = torch.Generator().manual_seed(1)
    sig, ph = simulate_windows(SCENE.tensors(torch.float32), pos, az, _phases("slow_sine"), 25.0, math.inf, gen)
    fit = localizer.fit(sig, ph, az)
    assert (fit.status == int(FitStatus.CONVERGED)).all(), fit.status
    assert float((fit.position_m - pos).norm(dim=-1).max()) < 0.15  # bound ≈ 3 cm: no wrong basin


def test_a_window_past_the_ridge_of_a_wall_the_fit_never_neared_is_found():
    """Window 566 of the seed-1 sweep: 0.95 m from the x = 0 wall, between that wall's image
    ridges; every grid start ends at x ≈ 1.44 m (refused, χ² 14 times the noise), far from any
    wall, until the refused fit is restarted beside every wall."""
    gen = torch.Generator().manual_seed(4)
    pos, az = torch.tensor([[0.9525, 3.788]]), torch.tensor([3.8734])
    sig, ph = simulate_windows(SCENE.tensors(torch.float32), pos, az, _phases("slow_sine"), 20.0, math.inf, gen)
    fit = MaximumLikelihoodLocalizer(SCENE).fit(sig, ph, az)
    assert int(fit.status[0]) == int(FitStatus.CONVERGED)
    assert float((fit.position_m[0] - pos[0]).norm()) < 0.05
