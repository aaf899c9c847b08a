"""The 3-D room: image sources against pyroomacoustics, the fast path against the exact
reference, materials, gradients and bad input."""

import math

import numpy as np
import pyroomacoustics as pra
import pytest
import torch
from rotorloc.sim.geometry import Drone, MicArray
from rotorloc.sim.materials import Material
from rotorloc.sim.modulation import period_grid, phase
from rotorloc.sim.room import Room
from rotorloc.sim.scene import Scene
from rotorloc.sim.sources import SourceModel
from rotorloc.sim.synthesis import spectrum, synthesize, synthesize_reference

# pyroomacoustics' wall names for Room.rectangle's walls 0 (y = 0), 1 (x = W), 2 (y = H), 3 (x = 0)
PRA_WALLS = ("south", "east", "north", "west")
ALPHA = {"south": 0.3, "east": 0.5, "north": 0.64, "west": 0.19, "floor": 0.05, "ceiling": 0.36}


def _box(order: int, w=5.0, d=4.0, h=3.0) -> Room:
    walls = tuple(Material.flat(ALPHA[k]) for k in PRA_WALLS)
    return Room.rectangle(w, d, 0.5, order).extruded(
        0.0, h, Material.flat(ALPHA["floor"]), Material.flat(ALPHA["ceiling"]), walls
    )


def _small_scene(room: Room, height: float = -0.1) -> Scene:
    """Two sources per rotor, two harmonics, three microphones: an exact reference in seconds."""
    model = SourceModel(
        (1.0, 2.0),
        np.array([[0.2286, 0.0], [-0.1, 0.45]]),
        np.array([[0.02, 0.05], [0.03, 0.01]]),
        np.array([[0.1, 0.7], [-0.4, 1.3]]),
        name="two sources",
    )
    mics = MicArray(((0.9, 0.1), (-0.3, 0.8), (0.2, -0.85)), height)
    return Scene(sources=model, mics=mics, room=room)


def _phases(dtype=torch.float64):
    beta = torch.zeros(4, 10, dtype=dtype)
    beta[:, 0] = torch.tensor([30.0, -20.0, 12.0, 25.0])
    beta[:, 2] = torch.tensor([5.0, 9.0, -7.0, 3.0])
    return phase(beta, period_grid(dtype=dtype))


POSES = torch.tensor([[2.4, 2.1, 1.5, 0.3, 0.0, 0.0], [1.6, 2.7, 0.8, 2.0, 0.04, -0.03]], dtype=torch.float64)


def test_box_images_match_pyroomacoustics_3d_shoebox():
    room = _box(2)
    mats = {k: pra.Material(a) for k, a in ALPHA.items()}
    pra_room = pra.ShoeBox([5, 4, 3], fs=16000, materials=mats, max_order=2)
    src = np.array([1.2, 2.9, 1.4])
    pra_room.add_source(src)
    pra_room.add_microphone_array(np.array([[3.0, 3.1, 0.7]]).T)
    pra_room.image_source_model()
    ps = pra_room.sources[0]
    maps = room.image_maps()
    assert len(maps) == ps.images.shape[1] == 25
    for m in maps:
        pos = np.array(m.matrix) @ src + np.array(m.offset)
        j = np.argmin(np.linalg.norm(ps.images.T - pos, axis=1))
        assert np.linalg.norm(ps.images[:, j] - pos) < 1e-5  # pyroomacoustics stores float32
        assert ps.orders[j] == m.order
        assert m.gain == pytest.approx(ps.damping[0, j], rel=1e-6)


def test_exact_reference_sequences_reduce_to_the_box_lattice():
    """Every surface sequence with its visibility test (the exact reference's images) leaves,
    in a box, exactly the 25 lattice images, each once."""
    room = _box(2)
    src = torch.tensor([[1.2, 2.9, 1.4]], dtype=torch.float64)
    rcv = torch.tensor([[3.0, 3.1, 0.7], [4.6, 0.3, 2.9]], dtype=torch.float64)
    lattice = {tuple(np.round(np.array(m.matrix) @ src[0].numpy() + np.array(m.offset), 9)) for m in room.image_maps()}
    for k in range(2):
        seen = []
        for m in room.sequence_image_maps():
            if bool(room.path_visible(m, src, rcv[k : k + 1])[0, 0]):
                seen.append(tuple(np.round(np.array(m.matrix) @ src[0].numpy() + np.array(m.offset), 9)))
        assert len(seen) == len(set(seen)) == 25 and set(seen) == lattice


def test_visibility_matches_pyroomacoustics_in_an_extruded_sheared_room():
    plan = Room.sheared(35.0, gamma=0.7, max_order=2)
    room = plan.extruded(0.0, 2.8, Material.flat(0.1), Material.flat(0.2), Material.flat(1 - 0.7**2))
    pra_room = pra.Room.from_corners(np.array(plan.vertices_m).T, fs=16000, materials=pra.Material(0.51), max_order=2)
    pra_room.extrude(2.8, materials=pra.Material(0.15))
    rng = np.random.default_rng(5)
    pts = []
    while len(pts) < 8:
        p = rng.uniform([-2.5, 0.0, 0.0], [7.5, 5.0, 2.8])
        if bool(room.contains(torch.tensor(p[None]), margin_m=0.05)[0]):
            pts.append(p)
    src, mics = pts[0], np.array(pts[1:])
    pra_room.add_source(src)
    pra_room.add_microphone_array(mics.T)
    pra_room.image_source_model()
    ps, vis = pra_room.sources[0], pra_room.visibility[0]
    s = torch.tensor(src[None], dtype=torch.float64)
    n_hidden = 0
    for k, mic in enumerate(mics):
        m_t = torch.tensor(mic[None], dtype=torch.float64)
        ours = np.array(
            [
                np.array(m.matrix) @ src + np.array(m.offset)
                for m in room.sequence_image_maps()
                if bool(room.path_visible(m, s, m_t)[0, 0])
            ]
        )
        theirs = ps.images[:, vis[k].astype(bool)].T.astype(np.float64)
        assert len(ours) == len(theirs)
        dist = np.linalg.norm(ours[:, None, :] - theirs[None, :, :], axis=-1)
        assert (dist.min(1) < 1e-4).all() and (dist.min(0) < 1e-4).all()
        n_hidden += ps.images.shape[1] - int(vis[k].sum())
    assert n_hidden > 0, "the test geometry should include paths that miss their face"


@pytest.mark.parametrize("modulated", [False, True])
def test_fast_path_matches_exact_reference_in_a_box_at_order_2(modulated):
    room = Room.rectangle(5, 5, 0.5, 2).extruded(0.0, 3.0, "concrete_floor", "ceiling_plasterboard")
    sc = _small_scene(room)
    ph = _phases() if modulated else None
    ref = synthesize_reference(sc, POSES, ph, n_samples=80, t0_s=0.05)
    # the source sum to the band and Taylor tolerances (1e-9); the tabulated radiation
    # (`sim.radiation_table3d`, the default) to its 2e-5 of the largest moment
    for dtype, tabulated, tol in (
        (torch.float64, False, 1e-8),
        (torch.float64, True, 1e-4),
        (torch.float32, True, 1e-4),
    ):
        st = sc.tensors(dtype, tabulated=tabulated)
        fast = synthesize(st, POSES.to(dtype), None if ph is None else ph.to(dtype), 80, 0.05)
        err = (fast.double() - ref).norm(dim=-1) / ref.norm(dim=-1)
        assert err.max() < tol, (dtype, tabulated, err.max())
        assert ("_radiation_tables_3d" in st.__dict__) == tabulated


def test_monopole_in_a_box_is_the_closed_form_image_sum():
    """One monopole per rotor at its centre, order 1: Σ_images Π√(1 − α(f)) e^{−ikd}/(4πd)."""
    room = _box(1)
    model = SourceModel((1.0,), np.zeros((1, 2)), np.array([[1.0]]), np.array([[0.2]]), name="monopole")
    sc = Scene(
        sources=model,
        room=room,
        drone=Drone(rotor_centres_m=((0.0, 0.0),), spin=(1,)),
        mics=MicArray(((0.7, 0.2),), -0.15),
    )
    pose = torch.tensor([[1.7, 2.2, 1.1, 0.4]], dtype=torch.float64)
    amp, _ = spectrum(sc.tensors(torch.float64), pose)
    c, s = math.cos(0.4), math.sin(0.4)
    mic = np.array([1.7 + c * 0.7 - s * 0.2, 2.2 + s * 0.7 + c * 0.2, 1.1 - 0.15])
    src = np.array([1.7, 2.2, 1.1])
    k = 2 * sc.drone.shaft_rate_rad_s / sc.speed_of_sound_m_s
    images = [src] + [
        np.array([-src[0], src[1], src[2]]),
        np.array([10 - src[0], src[1], src[2]]),
        np.array([src[0], -src[1], src[2]]),
        np.array([src[0], 8 - src[1], src[2]]),
        np.array([src[0], src[1], -src[2]]),
        np.array([src[0], src[1], 6 - src[2]]),
    ]
    alpha = [0.0, ALPHA["west"], ALPHA["east"], ALPHA["south"], ALPHA["north"], ALPHA["floor"], ALPHA["ceiling"]]
    expect = sum(
        math.sqrt(1 - a)
        * np.exp(0.2j)
        * np.exp(-1j * k * np.linalg.norm(p - mic))
        / (4 * math.pi * np.linalg.norm(p - mic))
        for p, a in zip(images, alpha, strict=True)
    )
    np.testing.assert_allclose(amp[0, 0, 0].numpy(), expect, rtol=1e-12)


def test_material_interpolation_follows_pyroomacoustics():
    """α(f) at the rotor harmonics (below the lowest band) as pyroomacoustics' octave-band
    interpolator computes it: linear in log₂ f, extrapolated, clipped to [0, 1]."""
    freqs = np.array([23.47, 46.93, 93.87, 140.8, 180.0, 700.0, 9000.0])

    class Bands:  # pyroomacoustics' interpolator, evaluated at our frequencies instead of its centres
        centers, n_bands = freqs, len(freqs)

    for name in ("plasterboard", "concrete_floor", "carpet_cotton", "ceiling_plasterboard"):
        table = pra.parameters.materials_absorption_table[name]
        want = pra.acoustics.OctaveBandsFactory.__call__(Bands(), table["coeffs"], table["center_freqs"])
        np.testing.assert_allclose(Material.named(name).absorption_at(freqs), want, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(Material.named(name).absorption, table["coeffs"])


def test_gradcheck_through_the_phase_coefficients_in_3d():
    sc = _small_scene(Room.rectangle(5, 5, 0.5, 2).extruded(0.0, 3.0, "concrete_floor", "plasterboard"))
    st = sc.tensors(torch.float64)
    grid = period_grid(dtype=torch.float64)

    def f(beta):
        return synthesize(st, POSES[:1], phase(beta, grid), n_samples=16)

    beta = (torch.randn(4, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(0)) * 10).requires_grad_()
    assert torch.autograd.gradcheck(f, (beta,), eps=1e-5, atol=1e-7, rtol=1e-4)


def test_gradcheck_through_the_3d_pose():
    sc = _small_scene(Room.rectangle(5, 5, 0.5, 2).extruded(0.0, 3.0, "concrete_floor", "plasterboard"))
    st = sc.tensors(torch.float64)
    pose = POSES[1:].clone().requires_grad_()
    assert torch.autograd.gradcheck(lambda p: synthesize(st, p, None, n_samples=8), (pose,), eps=1e-6, atol=1e-8)


def test_tilt_moves_the_microphones_below_the_rotor_plane():
    """Roll about the body x axis: a microphone on the +y arm at height h goes to
    (y cos φ − h sin φ, y sin φ + h cos φ) in the body's yaw frame."""
    from rotorloc.sim.propagation import world_points

    sc = Scene(room=_box(1), mics=MicArray(((0.0, 0.9),), -0.1))
    _, _, mics = world_points(
        sc.tensors(torch.float64), torch.tensor([[2.0, 2.0, 1.5, 0.0, 0.1, 0.0]], dtype=torch.float64)
    )
    want = [2.0, 2.0 + 0.9 * math.cos(0.1) + 0.1 * math.sin(0.1), 1.5 + 0.9 * math.sin(0.1) - 0.1 * math.cos(0.1)]
    np.testing.assert_allclose(mics[0, 0].numpy(), want, rtol=1e-12)


# ---- bad input ----------------------------------------------------------------------------


def test_ceiling_below_floor_and_half_a_3d_room_are_refused():
    plan = Room.rectangle(5, 5)
    with pytest.raises(ValueError, match="ceiling_m = 1.0 is not above floor_m = 2.0"):
        plan.extruded(2.0, 1.0, "concrete_floor", "plasterboard")
    with pytest.raises(ValueError, match="both floor_m and ceiling_m"):
        Room(plan.vertices_m, plan.reflection, floor_m=0.0)


def test_absorption_outside_zero_one_is_refused():
    with pytest.raises(ValueError, match=r"absorption\[1\] = 1.2: energy absorption must be in \[0, 1\]"):
        Material((0.1, 1.2))
    with pytest.raises(ValueError, match="must be in"):
        Material.flat(-0.1)
    with pytest.raises(ValueError, match="not one of"):
        Material.named("unobtainium")


def test_non_convex_floor_plan_is_refused():
    l_shape = ((0, 0), (4, 0), (4, 2), (2, 2), (2, 4), (0, 4))
    with pytest.raises(ValueError, match="not convex at vertex 3"):
        Room(
            l_shape,
            (0.5,) * 6,
            floor_m=0.0,
            ceiling_m=3.0,
            floor_material=Material.flat(0.1),
            ceiling_material=Material.flat(0.1),
        )


def test_body_below_the_floor_or_above_the_ceiling_is_refused():
    sc = Scene(room=_box(1), mics=MicArray.ring(8, 0.9144, height_above_rotors_m=-0.3))
    with pytest.raises(ValueError, match="pose 1 .*microphone lies below the floor"):
        synthesize(sc, torch.tensor([[2.5, 2.0, 1.5, 0.0], [2.5, 2.0, 0.2, 0.0]]))
    with pytest.raises(ValueError, match="pose 0 .*rotor disc lies above the ceiling"):
        synthesize(sc, torch.tensor([[2.5, 2.0, 3.05, 0.0]]))
    with pytest.raises(ValueError, match="outside the walls"):
        synthesize(sc, torch.tensor([[0.5, 2.0, 1.5, 0.0]]))


def test_2d_poses_in_a_3d_room_are_refused():
    with pytest.raises(ValueError, match=r"3-D room must have shape \(B, 4\)"):
        synthesize(Scene(room=_box(1)), torch.tensor([[2.5, 2.0, 0.0]]))


def test_3d_setup_file_loads_with_its_materials():
    from rotorloc.sim.config import load_scene

    sc = load_scene("room3d-5x5x3")
    assert sc.room.is_box and sc.room.max_order == 2 and (sc.room.floor_m, sc.room.ceiling_m) == (0.0, 3.0)
    assert sc.mics.height_above_rotors_m == -0.1
    floor, ceiling = sc.room.surface_materials()[-2:]
    assert floor.name == "concrete_floor" and ceiling.name == "ceiling_plasterboard"
    # plasterboard ceiling at the 0.5 × blade-pass harmonic (23.5 Hz): α = 0.2 + 0.05 log₂(125/23.47)
    refl = sc.room.image_reflection([m for m in sc.room.image_maps() if m.walls == (5,)], sc.harmonic_freqs_hz)
    assert refl[0, 0] == pytest.approx(math.sqrt(1 - (0.2 + 0.05 * math.log2(125 / 23.4666844))), rel=1e-9)
