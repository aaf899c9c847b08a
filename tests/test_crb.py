"""The Cramér–Rao bound: Fisher information from the rfft bins equals the time-domain one."""

from __future__ import annotations

import math

import numpy as np
import torch
from rotorloc.models.physics.crb import CRBConfig, bound_map, fisher_information, information_per_noise
from rotorloc.models.physics.spectral_model import SpectralModel
from rotorloc.sim.presets import preset
from rotorloc.sim.scene import Scene
from rotorloc.sim.synthesis import synthesize

SCENE = Scene()


def _phases(name: str) -> torch.Tensor:
    return torch.as_tensor(preset(name).phase_samples(SCENE.period_samples), dtype=torch.float64)


def test_fisher_information_matches_time_domain_jacobian_of_synthesis():
    # the exact source sums: forward-mode (dual) poses do not `requires_grad`, so the tabulated
    # radiation (an approximation, built with random draws that vmap refuses) would be taken
    st = SCENE.tensors(torch.float64, tabulated=False)
    ph = _phases("gradual_frequency")
    pose = torch.tensor([1.7, 3.2, 0.7], dtype=torch.float64)

    def signal(xy: torch.Tensor) -> torch.Tensor:
        return synthesize(st, torch.cat([xy, pose[2:]])[None], ph)[
            0, :, : SCENE.period_samples
        ].reshape(-1)

    # central differences of the time-domain synthesis (float64, h = 1 µm: error ≈ (kh)² ≈ 1e-11);
    # independent of the autograd modes the synthesis' render supports
    h = 1e-6
    eye = torch.eye(2, dtype=torch.float64) * h
    jac = torch.stack([(signal(pose[:2] + e) - signal(pose[:2] - e)) / (2 * h) for e in eye], -1)
    a_time = jac.T @ jac  # Σ_k ∂s ∂sᵀ over one period (σ² F)
    power_time = signal(pose[:2]).pow(2).mean()
    a, power = information_per_noise(SpectralModel(SCENE, CRBConfig().spectral), pose[None], ph)
    torch.testing.assert_close(a[0], a_time, rtol=1e-6, atol=0)
    torch.testing.assert_close(power[0], power_time, rtol=1e-9, atol=0)


def test_bound_falls_tenfold_per_20_db_and_adds_over_identical_windows():
    model = SpectralModel(SCENE, CRBConfig().spectral)
    poses = torch.tensor([[2.0, 3.0, 0.3], [3.5, 1.2, 4.0]], dtype=torch.float64)
    f25, var25 = fisher_information(model, poses, _phases("slow_sine"), 25.0)
    f45, _ = fisher_information(model, poses, _phases("slow_sine"), 45.0)
    torch.testing.assert_close(f45, 100 * f25, rtol=1e-9, atol=0)
    assert (var25 > 0).all()
    bm = bound_map(SCENE, _phases("slow_sine"), 25.0, np.array([[2.0, 3.0]]), np.zeros(4))
    assert math.isclose(bm.rms_aggregated_m[0], bm.rms_single_m[0, 0] / 2, rel_tol=1e-9)
    # the calibration: centimetres per window at 25 dB, well below a decimetre
    assert 0.005 < bm.rms_single_m[0, 0] < 0.1


def test_an_unknown_yaw_keeps_the_position_information_and_only_widens_the_bound():
    """F over (x, y, α): its (x, y) block is F over (x, y); the position marginal of its inverse
    (the bound when the heading is uncertain too) is no smaller, and larger where α and (x, y)
    are coupled."""
    from rotorloc.models.physics.crb import position_coords, rms_bound_m

    model = SpectralModel(SCENE, CRBConfig().spectral)
    poses = torch.tensor([[2.0, 3.0, 0.3], [1.1, 1.4, 2.0]], dtype=torch.float64)
    f_xy, _ = fisher_information(model, poses, _phases("slow_sine"), 25.0)
    f_xya, _ = fisher_information(model, poses, _phases("slow_sine"), 25.0, coords=position_coords(3, with_yaw=True))
    assert f_xya.shape == (2, 3, 3)
    torch.testing.assert_close(f_xya[:, :2, :2], f_xy, rtol=1e-9, atol=0)
    known, unknown = rms_bound_m(f_xy), rms_bound_m(f_xya, n_position=2)
    assert (unknown >= known * (1 - 1e-12)).all() and float((unknown / known).max()) > 1.001, (known, unknown)
