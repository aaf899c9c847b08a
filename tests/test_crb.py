"""The Cramér–Rao bound: Fisher information from the rfft bins equals the time-domain one."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import oracle_direct_sum as oracle
import pytest
import torch
from rotorloc.models.physics.crb import CRBConfig, bound_map, fisher_information, information_per_noise
from rotorloc.models.physics.spectral_model import SpectralModel
from rotorloc.sim.presets import preset
from rotorloc.sim.scene import Scene
from rotorloc.sim.synthesis import synthesize

SCENE = Scene()
ORACLE = oracle.load_setup()


def _phases(name: str) -> torch.Tensor:
    return torch.as_tensor(preset(name).phase_samples(SCENE.period_samples), dtype=torch.float64)


def test_fisher_information_matches_time_domain_jacobian_of_synthesis():
    # the exact source sums: forward-mode (dual) poses do not `requires_grad`, so the tabulated
    # radiation (an approximation, built with random draws that vmap refuses) would be taken
    st = SCENE.tensors(torch.float64, tabulated=False)
    ph = _phases("gradual_frequency")
    pose = torch.tensor([1.7, 3.2, 0.7], dtype=torch.float64)

    def signal(xy: torch.Tensor) -> torch.Tensor:
        return synthesize(st, torch.cat([xy, pose[2:]])[None], ph)[0, :, : SCENE.period_samples].reshape(-1)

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
    # the bound itself: central differences of the independent direct sum (tests/oracle_direct_sum.py)
    ours = bound_map(SCENE, _phases("constant"), 25.0, np.array([[2.0, 3.0]]), np.zeros(1)).rms_single_m[0, 0]
    assert ours == pytest.approx(_oracle_bound(ORACLE, [2.0, 3.0, 0.0], 25.0), rel=1e-4)
    # which a 10 % change of the walls' reflection (γ 0.5 → 0.45) would fail
    assert abs(ours / _oracle_bound(replace(ORACLE, gamma=0.45), [2.0, 3.0, 0.0], 25.0) - 1) > 1e-3


def _oracle_bound(setup, pose, snr_db: float, phase_fn=None) -> float:
    fisher, _ = oracle.fisher_fd(setup, np.asarray(pose), snr_db, phase_fn)
    return float(np.sqrt(np.trace(np.linalg.inv(fisher))))


@pytest.mark.slow
def test_the_modulated_bound_is_the_oracles():
    """slow_sine (paper §VIII-D: 20° at one cycle per period) through the oracle's
    sample-by-sample sum (five evaluations of a period, ≈ 5–20 s each)."""
    phi = oracle.sine_phases(ORACLE, np.full(4, np.radians(20.0)), np.ones(4))
    bm = bound_map(SCENE, _phases("slow_sine"), 25.0, np.array([[2.0, 3.0]]), np.array([0.3]))
    assert bm.rms_single_m[0, 0] == pytest.approx(_oracle_bound(ORACLE, [2.0, 3.0, 0.3], 25.0, phi), rel=1e-4)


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
