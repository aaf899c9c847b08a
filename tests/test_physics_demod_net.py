"""The rotor-separable features' network: its training windows are the estimator's windows."""

from __future__ import annotations

import math

import numpy as np
import torch
from rotorloc.models.harness import simulate_windows
from rotorloc.models.physics.demod_net import (
    DemodMLP,
    DemodNetConfig,
    DemodNetEstimator,
    SpectralWindows,
    body_to_room,
    flat_features,
    save,
)
from rotorloc.models.physics.efficiency import CHI2_2_999, window_statistics
from rotorloc.sim.scene import Scene

SCENE = Scene()


def test_training_features_equal_the_demodulated_synthesized_windows():
    windows = SpectralWindows(SCENE, "offset_quadrature")
    gen = torch.Generator().manual_seed(0)
    pos = 1.0 + 3.0 * torch.rand(3, 2, generator=gen)
    az = 2 * math.pi * torch.rand(3, generator=gen)
    sig, real = simulate_windows(SCENE.tensors(torch.float32), pos, az, windows.phases[0], math.inf, math.inf, gen)
    direct = flat_features(windows.demod.features(sig, real))
    fast = windows.features(torch.cat([pos, az[:, None]], -1), torch.full((3,), math.inf), gen)
    assert float((fast - direct).abs().max() / direct.abs().max()) < 1e-4


def test_training_noise_has_the_harness_snr():
    windows = SpectralWindows(SCENE, "offset_quadrature")
    gen = torch.Generator().manual_seed(1)
    poses = torch.tensor([[2.0, 2.5, 0.4]]).expand(64, 3)
    clean = windows.features(poses, torch.full((64,), math.inf), gen)
    noisy = windows.features(poses, torch.full((64,), 20.0), gen)
    clean40 = windows.features(poses, torch.full((64,), 40.0), gen)
    ratio = (noisy - clean).pow(2).mean() / (clean40 - clean).pow(2).mean()
    assert 80 < float(ratio) < 125  # 20 dB more noise power (features are linear in the bins)


def test_body_frame_output_rotates_with_the_azimuth():
    centre = torch.tensor([2.5, 2.5])
    p = body_to_room(torch.tensor([[1.0, 0.0]]), torch.tensor([math.pi / 2]), centre, 1.57)
    torch.testing.assert_close(p, torch.tensor([[2.5, 4.07]]))


def test_a_saved_network_localizes_as_before(tmp_path):
    cfg = DemodNetConfig(hidden=16, depth=1)
    net = DemodMLP(256, cfg).eval()
    save(net, cfg, {"centre_m": [2.5, 2.5], "half_span_m": 1.57}, tmp_path)
    est = DemodNetEstimator.load(tmp_path, SCENE)
    assert est.modulation == "offset_quadrature"
    feats, az = torch.randn(4, 256), torch.rand(4)
    torch.testing.assert_close(est.net(feats, az), net(feats, az))


def test_efficiency_statistics_of_an_efficient_estimator_and_of_an_outlier():
    rng = np.random.default_rng(0)
    n = 4000
    fisher = np.tile(np.diag([1e4, 4e4]), (n, 1, 1))  # bound √(1e-4 + 2.5e-5) m
    err = rng.normal(size=(n, 2)) * np.sqrt([1e-4, 2.5e-5])
    err[0] = [0.5, 0.0]  # one window in another basin
    s = window_statistics(err, fisher, np.ones(n, dtype=bool), n_boot=200, seed=0)
    assert s["outliers_all"][0] == 0 and s["outlier_fraction"] < 10 / n  # 1 planted + ≈ 4 (0.1 %) by chance
    assert abs(s["inlier_normalised"] - 1) < 0.03
    assert s["normalised"] > 1.1  # the outlier alone (eᵀFe = 2500) lifts √(mean χ²/2) to 1.15
    lo, hi = s["inlier_normalised_ci"]
    assert lo < s["inlier_normalised"] < hi and hi - lo < 0.1
    assert abs(CHI2_2_999 + 2 * np.log(1e-3)) < 1e-3  # χ²₂ tail: P(eᵀFe > t) = exp(−t/2)
