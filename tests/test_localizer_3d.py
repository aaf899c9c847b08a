"""The likelihood and the bound in a 3-D room (floor, ceiling, order-2 images): poses (x, y, z, yaw)."""

from __future__ import annotations

import pytest
import torch
from rotorloc.models.physics.crb import CRBConfig, information_per_noise, position_coords
from rotorloc.models.physics.spectral_model import SpectralModel
from rotorloc.sim.config import load_scene
from rotorloc.sim.presets import preset
from rotorloc.sim.synthesis import synthesize

ROOM3D = load_scene("room3d-5x5x3")  # 5 × 5 × 3 m, order 2: 25 paths a source; mics 0.1 m below the rotors


def _phases(name: str) -> torch.Tensor:
    return torch.as_tensor(preset(name).phase_samples(ROOM3D.period_samples), dtype=torch.float64)


def test_the_3d_rfft_model_equals_the_3d_synthesis():
    ph = _phases("gradual_frequency")
    poses = torch.tensor([[1.8, 3.1, 1.4, 0.3], [3.2, 1.5, 1.7, 2.0]], dtype=torch.float64)
    sig = synthesize(ROOM3D.tensors(torch.float64, tabulated=False), poses, ph)  # the exact source sum, as the model
    model = SpectralModel(ROOM3D, CRBConfig().spectral)
    assert not model.tabulated  # the bound's model: the exact source sum
    mod = model.modulation(ph.expand(2, *ph.shape))
    fold = model.support(mod.n)
    s = model.rfft_model(poses[:, None], mod, fold)[:, 0]
    x, noise_var = model.measure(sig, fold.bins)
    assert float((s - x).abs().max() / x.abs().max()) < 1e-12
    assert float(noise_var.max()) < 1e-25 * float(sig.pow(2).mean())


def test_the_images_reflected_across_two_parallel_surfaces_ride_with_the_body():
    """What `SpectralProblem` sums once a window (`MLConfig.translation_images_once`): the translation
    images' model is the same at every position of one yaw, the other images' is not."""
    ph = _phases("slow_sine")
    model = SpectralModel(ROOM3D, CRBConfig().spectral)
    st = model.st
    eye = torch.eye(3, dtype=st.img_matrix.dtype)
    fixed = [i for i in range(1, len(st.image_maps)) if torch.equal(st.img_matrix[i], eye)]
    assert len(fixed) == 6  # floor–ceiling, and the two pairs of opposite walls, both orders
    moving = [i for i in range(1, len(st.image_maps)) if i not in fixed]
    mod = model.modulation(ph[None])
    fold = model.support(mod.n)
    poses = torch.tensor([[[1.8, 3.1, 1.4, 0.3], [3.2, 1.5, 1.0, 0.3]]], dtype=torch.float64)
    s = model.rfft_model(poses, mod, fold, images=fixed, direct=False)[0]
    assert float((s[0] - s[1]).abs().max() / s[0].abs().max()) < 1e-12
    v = model.rfft_model(poses, mod, fold, images=moving, direct=False)[0]
    assert float((v[0] - v[1]).abs().max() / v[0].abs().max()) > 0.1


def test_the_3d_fisher_information_matches_the_time_domain_jacobian_over_x_y_z():
    st = ROOM3D.tensors(torch.float64, tabulated=False)  # finite differences want the smooth source sum
    ph = _phases("slow_sine")
    pose = torch.tensor([2.2, 2.9, 1.5, 0.7], dtype=torch.float64)

    def signal(xyz: torch.Tensor) -> torch.Tensor:
        return synthesize(st, torch.cat([xyz, pose[3:]])[None], ph)[0, :, : ROOM3D.period_samples].reshape(-1)

    h = 1e-6
    jac = torch.stack([(signal(pose[:3] + e) - signal(pose[:3] - e)) / (2 * h) for e in torch.eye(3) * h], -1)
    a, _ = information_per_noise(SpectralModel(ROOM3D, CRBConfig().spectral), pose[None], ph)
    assert position_coords(4) == (0, 1, 2) and a.shape == (1, 3, 3)
    torch.testing.assert_close(a[0], jac.T @ jac, rtol=1e-6, atol=0)
    # the height is observable (the floor and ceiling images move with z), if less well than x:
    # its standard deviation is 5.2 × x's here
    var = torch.linalg.inv(a[0]).diagonal()
    assert 1.0 < float((var[2] / var[0]).sqrt()) < 10.0


def test_a_3d_pose_of_the_wrong_width_is_refused_by_the_bound():
    with pytest.raises(ValueError, match="expected 3"):
        position_coords(5)


def test_the_3d_ml_fit_searches_x_y_z_and_refines_noiseless_windows_below_a_millimetre():
    import math

    from rotorloc.models.harness import simulate_windows
    from rotorloc.models.physics.lm_solver import FitStatus
    from rotorloc.models.physics.ml_estimator import MaximumLikelihoodLocalizer

    ml = MaximumLikelihoodLocalizer(ROOM3D)
    lo, hi = ml._box()  # 0.93 m from the walls, 0.3 m from floor and ceiling
    torch.testing.assert_close(lo, torch.tensor([0.93, 0.93, 0.3]), rtol=0, atol=2e-6)
    torch.testing.assert_close(hi, torch.tensor([4.07, 4.07, 2.7]), rtol=0, atol=2e-6)
    assert ml.grid.shape == (25 * 5, 3)  # the plan's 5 × 5 at heights 0.5, 1.0, …, 2.5 m
    truth, az = torch.tensor([[1.8, 3.1, 1.4], [3.2, 1.5, 1.7]]), torch.tensor([0.3, 2.0])
    ph = torch.as_tensor(preset("slow_sine").phase_samples(ROOM3D.period_samples), dtype=torch.float32)
    sig, real = simulate_windows(ROOM3D.tensors(torch.float32), truth, az, ph, math.inf, math.inf)
    with torch.no_grad():  # from 9 cm off in x, y and z (the companion's tracking start)
        fit = ml.fit(sig, real, az, initial_m=(truth + 0.05)[:, None])
    assert (fit.status == int(FitStatus.CONVERGED)).all(), fit.status
    assert float((fit.position_m - truth).norm(dim=-1).max()) < 1e-3
    assert fit.covariance_m2.shape == (2, 3, 3)
