"""Physics, exactness of the fast path, gradients and bad input of the forward model."""

import math

import numpy as np
import pytest
import torch
from rotorloc.sim.geometry import Drone, MicArray
from rotorloc.sim.modulation import period_grid, phase
from rotorloc.sim.room import Room
from rotorloc.sim.scene import Scene
from rotorloc.sim.sources import SourceModel, default_source_model
from rotorloc.sim.synthesis import spectrum, synthesize, synthesize_reference


@pytest.fixture(scope="module")
def scene():
    return Scene()


def _strong_phases(dtype=torch.float64):
    """First harmonic only, at up to 210 rad/s: |φ̈| ≤ 3870 rad/s² (paper limit 4000), |φ| ≈ 11 rad."""
    beta = torch.zeros(4, 10, dtype=dtype)
    beta[:, 0] = torch.tensor([210.0, -150.0, 100.0, 190.0])
    return phase(beta, period_grid(dtype=dtype))


def _plan_phases(scale=1.0, dtype=torch.float64):
    beta = torch.zeros(4, 10, dtype=dtype)
    beta[:, 0] = torch.tensor([30.0, -20.0, 12.0, 25.0]) * scale
    beta[:, 2] = torch.tensor([5.0, 9.0, -7.0, 3.0]) * scale
    beta[:, 9] = torch.tensor([2.0, -1.0, 1.5, 0.5]) * scale
    return phase(beta, period_grid(dtype=dtype))


def _monopole_scene(room: Room, **kw) -> Scene:
    model = SourceModel((1.0, 2.0), np.zeros((1, 2)), np.array([[1.0, 0.3]]), np.array([[0.2, -1.1]]), name="monopole")
    return Scene(sources=model, room=room, **kw)


POSES = torch.tensor([[2.5, 2.5, 0.0], [1.1, 3.7, 2.3], [3.9, 1.05, -0.8]], dtype=torch.float64)


@pytest.mark.parametrize("modulation", ["moderate", "strong"])
def test_fast_path_matches_exact_reference_with_retarded_modulation(scene, modulation):
    ph = _plan_phases() if modulation == "moderate" else _strong_phases()
    ref = synthesize_reference(scene, POSES[1:], ph, n_samples=96, t0_s=0.123)
    for dtype, tol in ((torch.float64, 1e-8), (torch.float32, 1e-4)):
        fast = synthesize(scene.tensors(dtype), POSES[1:].to(dtype), ph.to(dtype), n_samples=96, t0_s=0.123)
        err = (fast.double() - ref).norm(dim=-1) / ref.norm(dim=-1)
        assert err.max() < tol, (dtype, err.max())


def test_fast_path_matches_reference_unmodulated_in_a_sheared_room():
    sc = Scene(room=Room.sheared(30.0, gamma=0.6, max_order=2))
    poses = torch.tensor([[2.6, 2.4, 0.7], [3.5, 3.6, 1.9]], dtype=torch.float64)
    ref = synthesize_reference(sc, poses, None, n_samples=64)
    fast = synthesize(sc.tensors(torch.float64), poses, None, n_samples=64)
    assert ((fast - ref).norm() / ref.norm()) < 1e-10


def test_modulation_is_applied_at_emission_time_not_at_the_receiver(scene):
    """Using one delay per rotor (its centre's) for the modulation, instead of each source's
    own retarded time, is off by more than the fast path's tolerance at a strong modulation:
    the reference comparison above would catch that approximation."""
    ph = _strong_phases()
    st = scene.tensors(torch.float64)
    exact = synthesize(st, POSES[:1], ph, n_samples=256)
    per_rotor_delay = synthesize(st, POSES[:1], ph, n_samples=256, taylor_tol=1.0)  # Taylor order 0
    rel = float((exact - per_rotor_delay).norm() / exact.norm())
    assert rel > 1e-4


def test_spherical_spreading_is_one_over_four_pi_d():
    sc = _monopole_scene(Room.rectangle(20, 20, 0.0, 0))
    st = sc.tensors(torch.float64)
    amp, _ = spectrum(st, torch.tensor([[10.0, 10.0, 0.3]], dtype=torch.float64))
    d = np.linalg.norm(np.array(sc.mics.positions_m) - np.array(sc.drone.rotor_centres_m)[:, None], axis=-1)
    k = 2 * 1.0 * sc.drone.shaft_rate_rad_s / sc.speed_of_sound_m_s
    # four identical monopoles at the rotor centres
    expect = (np.exp(1j * 0.2) * np.exp(-1j * k * d) / (4 * math.pi * d)).sum(0)
    np.testing.assert_allclose(amp[0, :, 0].numpy(), expect, rtol=1e-12)


def test_reflection_orders_scale_with_powers_of_gamma():
    gammas = (0.3, 0.6)
    for order in (1, 2):
        parts = []
        for g in gammas:
            room = Room.rectangle(5, 5, g, order)
            parts.append({m.walls: m.gain for m in room.image_maps()})
        for walls, gain in parts[0].items():
            assert gain == pytest.approx(gammas[0] ** len(walls))
            assert parts[1][walls] == pytest.approx(gammas[1] ** len(walls))
    # the first-order field is linear in γ: p(γ) = p_direct + γ p_1
    pose = torch.tensor([[2.0, 2.7, 0.5]], dtype=torch.float64)
    sig = {
        g: synthesize(Scene(room=Room.rectangle(5, 5, g, 1)).tensors(torch.float64), pose, n_samples=64)
        for g in (0.0, 0.4, 0.8)
    }
    np.testing.assert_allclose((sig[0.8] - sig[0.0]).numpy(), 2 * (sig[0.4] - sig[0.0]).numpy(), rtol=1e-9, atol=1e-15)


def test_gamma_zero_gives_exactly_the_free_field(scene):
    pose = torch.tensor([[1.8, 3.1, 1.0]], dtype=torch.float64)
    room0 = Scene(room=Room.rectangle(5, 5, 0.0, 2)).tensors(torch.float64)
    free = Scene(room=Room.rectangle(5, 5, 0.5, 0)).tensors(torch.float64)
    ph = _plan_phases()
    assert torch.equal(synthesize(room0, pose, ph, n_samples=128), synthesize(free, pose, ph, n_samples=128))


def test_mirror_symmetric_poses_give_mirrored_signals():
    """Mirror the world across x = 2.5: pose (x, y, α) ↦ (5 − x, y, π − α) flips the body's y,
    so microphone m ↔ (8 − m) mod 8 and rotors 0 ↔ 1, 2 ↔ 3 (monopoles at the rotor centres)."""
    sc = _monopole_scene(Room.rectangle(5, 5, 0.5, 2))
    st = sc.tensors(torch.float64)
    ph = _plan_phases(0.5)
    p1 = torch.tensor([[1.6, 2.9, 0.4]], dtype=torch.float64)
    p2 = torch.tensor([[5 - 1.6, 2.9, math.pi - 0.4]], dtype=torch.float64)
    s1 = synthesize(st, p1, ph, n_samples=200)
    s2 = synthesize(st, p2, ph[[1, 0, 3, 2]], n_samples=200)
    mirror = [(8 - m) % 8 for m in range(8)]
    np.testing.assert_allclose(s1[0].numpy(), s2[0, mirror].numpy(), rtol=1e-9, atol=1e-12)


def test_whole_body_rotates_with_azimuth():
    """In free space, a rotation of the whole body leaves every microphone signal unchanged."""
    sc = Scene(room=Room.rectangle(20, 20, 0.0, 0))
    st = sc.tensors(torch.float64)
    a = synthesize(st, torch.tensor([[10.0, 10.0, 0.0]], dtype=torch.float64), n_samples=64)
    b = synthesize(st, torch.tensor([[10.0, 10.0, 1.234]], dtype=torch.float64), n_samples=64)
    np.testing.assert_allclose(a.numpy(), b.numpy(), rtol=1e-9, atol=1e-13)


def test_signal_is_periodic_over_the_modulation_period(scene):
    ph = _plan_phases()
    sig = synthesize(scene.tensors(torch.float64), POSES[:1], ph, n_samples=scene.period_samples + 50)
    np.testing.assert_allclose(sig[..., :50].numpy(), sig[..., scene.period_samples :].numpy(), rtol=1e-10, atol=1e-14)


def test_gradcheck_through_the_modulation_coefficients():
    model = SourceModel(
        (0.5, 1.0),
        np.array([[0.2286, 0.0], [0.0, 0.51]]),
        np.array([[0.01, 0.05], [0.02, 0.03]]),
        np.array([[0.1, 0.7], [-0.4, 1.3]]),
        name="two sources",
    )
    sc = Scene(sources=model, mics=MicArray.ring(2, 0.9144), drone=Drone())
    st = sc.tensors(torch.float64)
    pose = torch.tensor([[2.3, 2.6, 0.9]], dtype=torch.float64)
    grid = period_grid(dtype=torch.float64)

    def f(beta):
        return synthesize(st, pose, phase(beta, grid), n_samples=24)

    beta = (torch.randn(4, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(0)) * 10).requires_grad_()
    assert torch.autograd.gradcheck(f, (beta,), eps=1e-5, atol=1e-7, rtol=1e-4)


def test_gradient_with_respect_to_pose_matches_finite_differences(scene):
    """Poses that need a gradient take the exact source sum (the tabulated radiation's cubic
    interpolant is only C⁰ between cells); the finite differences use that sum too."""
    st = scene.tensors(torch.float64, tabulated=False)
    pose = torch.tensor([[2.2, 2.9, 0.6]], dtype=torch.float64, requires_grad=True)
    w = torch.randn(1, 8, 64, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    loss = (synthesize(st, pose, n_samples=64) * w).sum()
    (g,) = torch.autograd.grad(loss, pose)
    eps = 1e-6
    for i in range(3):
        dp = torch.zeros_like(pose)
        dp[0, i] = eps
        fd = (
            (synthesize(st, pose.detach() + dp, n_samples=64) * w).sum()
            - (synthesize(st, pose.detach() - dp, n_samples=64) * w).sum()
        ) / (2 * eps)
        assert float(g[0, i]) == pytest.approx(float(fd), rel=1e-5, abs=1e-9)


# ---- bad input ----------------------------------------------------------------------------


def test_pose_with_body_outside_the_room_is_refused(scene):
    with pytest.raises(ValueError, match="pose 1 .*outside room"):
        synthesize(scene, torch.tensor([[2.5, 2.5, 0.0], [0.5, 2.5, 0.0]]))


def test_non_finite_pose_is_refused(scene):
    with pytest.raises(ValueError, match="pose 0 is not finite"):
        synthesize(scene, torch.tensor([[float("nan"), 2.5, 0.0]]))


def test_wrong_pose_shape_is_refused(scene):
    with pytest.raises(ValueError, match=r"shape \(B, 3\)"):
        synthesize(scene, torch.zeros(2, 2))


def test_wrong_phase_shape_and_nan_phases_are_refused(scene):
    pose = torch.tensor([[2.5, 2.5, 0.0]])
    with pytest.raises(ValueError, match="rotor phases must have shape"):
        synthesize(scene, pose, torch.zeros(3, 1024))
    bad = torch.zeros(4, 1024)
    bad[2, 7] = float("nan")
    with pytest.raises(ValueError, match="NaN"):
        synthesize(scene, pose, bad)


def test_non_convex_room_is_refused_with_the_vertex():
    l_shape = ((0, 0), (4, 0), (4, 2), (2, 2), (2, 4), (0, 4))
    with pytest.raises(ValueError, match="not convex at vertex 3"):
        Room(l_shape, (0.5,) * 6)


def test_clockwise_polygon_keeps_each_wall_coefficient():
    ccw = Room(((0, 0), (5, 0), (5, 4), (0, 4)), (0.1, 0.2, 0.3, 0.4))
    cw = Room(((0, 0), (0, 4), (5, 4), (5, 0)), (0.4, 0.3, 0.2, 0.1))
    assert {tuple(map(tuple, [w[0], w[1]])): g for w, g in zip(ccw.walls(), ccw.reflection, strict=True)} == {
        tuple(map(tuple, [w[0], w[1]])): g for w, g in zip(cw.walls(), cw.reflection, strict=True)
    }


def test_default_source_model_has_the_published_order_of_magnitude():
    rms = default_source_model().rms_amplitude()
    published = np.array([0.005, 0.05, 0.006, 0.003])
    assert rms.shape == (4,)
    assert ((rms / published > 1 / 3) & (rms / published < 3)).all(), rms


def test_compiled_fast_path_agrees_with_the_eager_one(scene):
    """`scene.tensors(compiled=True)` runs the inner loop through torch.compile (~10–20 s cold);
    40 distinct poses span several of its blocks of poses (`sim.synthesis.EXPAND_BLOCK`)."""
    gen = torch.Generator().manual_seed(3)
    extra = torch.rand(37, 3, dtype=torch.float64, generator=gen) * torch.tensor([3.0, 3.0, 6.0]) + 1.0
    poses = torch.cat([POSES, extra]).float()
    ph = _plan_phases(dtype=torch.float32)
    eager = synthesize(scene.tensors(torch.float32), poses, ph, n_samples=200)
    compiled = synthesize(scene.tensors(torch.float32, compiled=True), poses, ph, n_samples=200)
    assert float((compiled - eager).norm() / eager.norm()) < 1e-5


def test_phases_through_the_noisy_shaft_angle_loop_are_synthesized(scene):
    """Broadband loop noise (5 and 20 dB phase SNR): the sidebands are capped, not refused."""
    from rotorloc.sim.phase_loop import realize_phase

    cmd = _plan_phases()[None]
    st = scene.tensors(torch.float64)
    clean = synthesize(st, POSES[:1], cmd, n_samples=64)
    rel = {}
    for snr in (5.0, 20.0):
        noisy = realize_phase(cmd, snr, scene.period_s, generator=torch.Generator().manual_seed(0))
        sig = synthesize(st, POSES[:1], noisy, n_samples=64)
        assert torch.isfinite(sig).all()
        rel[snr] = float((sig - clean).norm() / clean.norm())
    assert 1e-3 < rel[20.0] < 0.5 and rel[5.0] > 2 * rel[20.0]
