"""The tabulated rotor radiation (`sim.radiation_table`): exact where it matters, and honest."""

import math

import numpy as np
import pytest
import torch
from rotorloc.sim.dataset import GridSpec, pose_grid
from rotorloc.sim.modulation import period_grid, phase
from rotorloc.sim.radiation_table import listeners, ring_sum
from rotorloc.sim.scene import Scene
from rotorloc.sim.sources import SourceModel
from rotorloc.sim.synthesis import synthesize


@pytest.fixture(scope="module")
def scene():
    return Scene()


def _near_wall_poses() -> torch.Tensor:
    """Grid corners and wall-hugging poses (the paper's 0.93 m margin) plus a few interior ones."""
    grid = pose_grid(Scene(), GridSpec())
    x, y = grid[:, 0], grid[:, 1]
    edge = (np.minimum(x, 5 - x) < 0.95) | (np.minimum(y, 5 - y) < 0.95)
    rng = np.random.default_rng(3)
    pick = np.concatenate([rng.choice(np.nonzero(edge)[0], 48, replace=False), rng.choice(len(grid), 16)])
    return torch.as_tensor(grid[pick], dtype=torch.float32)


def _plan():
    beta = torch.zeros(4, 10)
    beta[:, 0] = torch.tensor([40.0, -30.0, 20.0, 35.0])
    beta[:, 4] = torch.tensor([5.0, 8.0, -6.0, 4.0])
    return phase(beta, period_grid(dtype=torch.float32))


@pytest.mark.parametrize("modulated", [False, True])
def test_tabulated_radiation_matches_the_source_sum_next_to_the_walls(scene, modulated):
    poses = _near_wall_poses()
    st = scene.tensors(torch.float32)
    rho, *_ = listeners(poses, st.mics_body, st.centre_body, st.img_matrix[1:], st.img_offset[1:])
    rho0 = st.radiation_table(1).rho0_m
    assert (rho < rho0).any(), "no listener inside the table radius: the exact fallback is not exercised"
    ph = _plan() if modulated else None
    table = synthesize(st, poses, ph)
    exact = synthesize(scene.tensors(torch.float32, tabulated=False), poses, ph)
    err = (table - exact).norm(dim=-1) / exact.norm(dim=-1)
    assert float(err.max()) < 1e-5, float(err.max())


def test_table_lookup_matches_the_ring_sum_at_random_listeners(scene):
    st = scene.tensors(torch.float64)
    table = st.radiation_table(3)
    gen = torch.Generator().manual_seed(7)
    rho = table.rho0_m + torch.rand(300, generator=gen, dtype=torch.float64) * 12
    phi = (torch.rand(300, generator=gen, dtype=torch.float64) - 0.5) * 4 * math.pi  # any angle, wrapped
    for r in range(4):
        got = table.lookup(torch.full((300,), int(table.layout_of_rotor[r])), rho, phi)
        rel = st.src_body[r] - st.centre_body[r]
        want = ring_sum(
            rel,
            st.amp,
            st.omega_h,
            rho[:, None] * torch.stack([phi.cos(), phi.sin()], -1),
            scene.speed_of_sound_m_s,
            st.delta_scale_s,
            3,
        )
        got = torch.complex(got[..., 0, :], got[..., 1, :])
        scale = want.abs().amax(dim=(0, 2))[:, None]  # per harmonic
        assert float(((got - want).abs() / scale).max()) < 2 * table.max_error + 1e-12


def test_rotors_of_one_spin_share_a_table(scene):
    st = scene.tensors(torch.float32)
    table = st.radiation_table(1)
    assert table.values.shape[0] == 2
    spins = torch.tensor(scene.drone.spin)
    same = spins[:, None] == spins[None, :]
    assert torch.equal(table.layout_of_rotor[:, None] == table.layout_of_rotor[None, :], same)


def test_a_pattern_too_rough_to_tabulate_is_refused_with_the_way_out():
    # a 2-source "rotor" 0.5 m wide at 500 × blade-pass: ka ≈ 200, far past what the grid resolves
    model = SourceModel((500.0,), np.array([[0.5, 0.0], [-0.5, 0.0]]), np.array([[1.0], [1.0]]), np.zeros((2, 1)))
    st = Scene(sources=model).tensors(torch.float32)
    with pytest.raises(ValueError, match="too rough to tabulate.*tabulated=False"):
        synthesize(st, torch.tensor([[2.5, 2.5, 0.0]]), n_samples=16)
    assert torch.isfinite(
        synthesize(
            Scene(sources=model).tensors(torch.float32, tabulated=False), torch.tensor([[2.5, 2.5, 0.0]]), n_samples=16
        )
    ).all()


def test_forward_mode_jacobian_in_pose_takes_the_exact_sum(scene):
    """Dual (forward-mode) poses do not `requires_grad`; they must still skip the table (its
    interpolant is only C⁰) and give the exact derivative."""
    st = scene.tensors(torch.float64)
    pose = torch.tensor([1.7, 3.2, 0.7], dtype=torch.float64)
    ph = _plan().double()

    def signal(xy):
        return synthesize(st, torch.cat([xy, pose[2:]])[None], ph, n_samples=64)[0].reshape(-1)

    jac = torch.autograd.functional.jacobian(signal, pose[:2], strategy="forward-mode", vectorize=True)
    h = 1e-6
    exact = scene.tensors(torch.float64, tabulated=False)
    fd_exact = torch.stack(
        [
            (
                synthesize(exact, torch.cat([pose[:2] + e, pose[2:]])[None], ph, n_samples=64)[0].reshape(-1)
                - synthesize(exact, torch.cat([pose[:2] - e, pose[2:]])[None], ph, n_samples=64)[0].reshape(-1)
            )
            / (2 * h)
            for e in torch.eye(2, dtype=torch.float64) * h
        ],
        -1,
    )
    assert float((jac - fd_exact).norm() / fd_exact.norm()) < 1e-6
