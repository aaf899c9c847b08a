"""The rotor-separable features' network: its training windows are the estimator's windows."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from rotorloc.models.harness import simulate_windows
from rotorloc.models.physics.demod_net import (
    SHIPPED_DIR_3D,
    DemodMLP,
    DemodNetConfig,
    DemodNetEstimator,
    SpectralWindows,
    body_to_room,
    flat_features,
    height_input,
    save,
)
from rotorloc.models.physics.efficiency import CHI2_2_999, window_statistics
from rotorloc.sim.config import load_scene
from rotorloc.sim.dataset import modulation_phases
from rotorloc.sim.noise import add_sensor_noise
from rotorloc.sim.scene import Scene

SCENE = Scene()
ROOM_3D = "room3d-5x5x3"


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


def test_3d_training_features_equal_the_demodulated_synthesized_windows():
    """In a 3-D room the training windows come from the tabulated model: the features of the
    synthesized windows (floor, ceiling, order-2 images) to 1e-4."""
    scene = load_scene(ROOM_3D)
    windows = SpectralWindows(scene, "offset_quadrature")
    gen = torch.Generator().manual_seed(2)
    pos = torch.cat([1.2 + 2.6 * torch.rand(3, 2, generator=gen), 1.0 + torch.rand(3, 1, generator=gen)], -1)
    az = 2 * math.pi * torch.rand(3, generator=gen)
    sig, real = simulate_windows(scene.tensors(torch.float32), pos, az, windows.phases[0], math.inf, math.inf, gen)
    direct = flat_features(windows.demod.features(sig, real))
    fast = windows.features(torch.cat([pos, az[:, None]], -1), torch.full((3,), math.inf), gen)
    assert float((fast - direct).abs().max() / direct.abs().max()) < 1e-4


def test_a_3d_network_outputs_a_height_and_knows_when_it_has_no_barometer(tmp_path):
    cfg = DemodNetConfig(hidden=16, depth=1, scene=ROOM_3D)
    net = DemodMLP(256, cfg, height=True).eval()
    summary = {"centre_m": [2.5, 2.5], "half_span_m": 1.57, "height_centre_m": 1.5, "height_half_span_m": 0.5}
    save(net, cfg, summary, tmp_path)
    scene = load_scene(ROOM_3D)
    est = DemodNetEstimator.load(tmp_path, scene)
    feats, az = torch.randn(4, 256), torch.rand(4)
    h = height_input(torch.tensor([1.0, 2.0, math.nan, 1.5]), 1.5, 0.5)
    torch.testing.assert_close(h, torch.tensor([[-1.0, 1.0], [1.0, 1.0], [0.0, 0.0], [0.0, 1.0]]))
    torch.testing.assert_close(est.net(feats, az, h), net(feats, az, h))
    ph = torch.as_tensor(modulation_phases("offset_quadrature", scene), dtype=torch.float32)
    sig = torch.randn(2, scene.mics.n_mics, 2 * scene.period_samples)
    out = est.estimate(sig, ph, torch.zeros(2), height_prior_m=torch.tensor([1.3]))
    assert out.position_m.shape == (2, 3) and bool(out.ok.all())
    with pytest.raises(ValueError, match="trained in a 3-D room, asked to localize in a 2-D one"):
        DemodNetEstimator.load(tmp_path, SCENE)
    with pytest.raises(ValueError, match="trained in a 2-D room, asked to localize in a 3-D one"):
        DemodNetEstimator(DemodMLP(256, cfg), scene, est.frame, "offset_quadrature")


def test_the_shipped_3d_network_localizes_in_the_3d_room_with_the_barometer():
    """The shipped 3-D demod-net (rotorloc eval demod-train --scene room3d-5x5x3) on windows of
    the room it was trained for, 40 dB, the barometer 0.2 m high: its measured accuracy
    (benchmarks/nets_2d_on_3d.py, benchmarks/RESULTS.md) with a margin; the 2-D net there was
    ≈ 44 cm off horizontally and has no height."""
    scene = load_scene(ROOM_3D)
    est = DemodNetEstimator.load(None, scene)  # the shipped one for a 3-D room
    assert est.net.height and SHIPPED_DIR_3D.name == "demod_net3d"
    gen = torch.Generator().manual_seed(3)
    n = 32
    pos = torch.cat([1.2 + 2.6 * torch.rand(n, 2, generator=gen), 1.0 + torch.rand(n, 1, generator=gen)], -1)
    az = 2 * math.pi * torch.rand(n, generator=gen)
    ph = torch.as_tensor(modulation_phases("offset_quadrature", scene), dtype=torch.float32)
    with torch.no_grad():
        clean, real = simulate_windows(scene.tensors(torch.float32), pos, az, ph, math.inf, math.inf, gen)
        e = est.estimate(add_sensor_noise(clean, 40.0, gen), real, az, height_prior_m=pos[:, 2] + 0.2).position_m - pos
    rms_xy, rms_z = float(e[:, :2].pow(2).sum(-1).mean().sqrt()), float(e[:, 2].pow(2).mean().sqrt())
    assert rms_xy < 0.015 and rms_z < 0.035, (rms_xy, rms_z)  # measured 0.7 and 1.7 cm on 64 windows
