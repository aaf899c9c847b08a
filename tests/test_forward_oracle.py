"""The forward model against an independent oracle: pyroomacoustics."""

import math

import numpy as np
import pyroomacoustics as pra
import pytest
import torch
from rotorloc.sim.geometry import Drone, MicArray
from rotorloc.sim.room import Room
from rotorloc.sim.scene import Scene
from rotorloc.sim.sources import SourceModel
from rotorloc.sim.synthesis import render_at, spectrum


def _our_images(room: Room, src: np.ndarray, mic: np.ndarray):
    """Visible image positions and gains of one source for one receiver."""
    s = torch.tensor(src[None], dtype=torch.float64)
    m = torch.tensor(mic[None], dtype=torch.float64)
    out = []
    for im in room.image_maps():
        if bool(room.path_visible(im, s, m)[0, 0]):
            pos = np.array(im.matrix) @ src + np.array(im.offset)
            out.append((pos, im.gain, im.order))
    return out


def test_image_sources_match_pyroomacoustics_shoebox():
    absorption = 0.75  # energy; pyroomacoustics damps amplitude by sqrt(1 − absorption)
    gamma = math.sqrt(1 - absorption)
    pra_room = pra.ShoeBox([5, 4], fs=16000, materials=pra.Material(absorption), max_order=3)
    src = np.array([1.2, 2.9])
    mics = np.array([[3.0, 3.1], [4.4, 0.6]])
    pra_room.add_source(src)
    pra_room.add_microphone_array(mics.T)
    pra_room.image_source_model()
    ps = pra_room.sources[0]
    ours_room = Room.rectangle(5, 4, gamma, max_order=3)
    for mic in mics:
        ours = _our_images(ours_room, src, mic)
        # every visible path of ours is one of pyroomacoustics' images, each exactly once
        assert len(ours) == ps.images.shape[1] == 25
        for pos, gain, order in ours:
            j = np.argmin(np.linalg.norm(ps.images.T - pos, axis=1))
            assert np.linalg.norm(ps.images[:, j] - pos) < 1e-5  # pyroomacoustics stores float32
            assert ps.orders[j] == order
            assert gain == pytest.approx(ps.damping[0, j], rel=1e-6)
        pos = np.array([p for p, _, _ in ours])
        sep = np.linalg.norm(pos[:, None] - pos[None], axis=-1) + np.eye(len(pos))
        assert sep.min() > 1e-3  # no image counted twice (corner images have two wall orders)


@pytest.mark.parametrize("order", [1, 2])
def test_visibility_matches_pyroomacoustics_in_a_sheared_room(order):
    room = Room.sheared(40.0, gamma=0.7, max_order=order)
    corners = np.array(room.vertices_m).T
    pra_room = pra.Room.from_corners(corners, fs=16000, materials=pra.Material(1 - 0.7**2), max_order=order)
    rng = np.random.default_rng(3)
    pts = []
    while len(pts) < 12:
        p = rng.uniform([-2.5, 0.0], [7.5, 5.0])
        if bool(room.contains(torch.tensor(p[None]), margin_m=0.05)[0]):
            pts.append(p)
    src, mics = pts[0], np.array(pts[1:])
    pra_room.add_source(src)
    pra_room.add_microphone_array(mics.T)
    pra_room.image_source_model()
    ps, vis = pra_room.sources[0], pra_room.visibility[0]
    n_hidden = 0
    for k, mic in enumerate(mics):
        ours = np.array([p for p, _, _ in _our_images(room, src, mic)])
        theirs = ps.images[:, vis[k].astype(bool)].T.astype(np.float64)
        assert len(ours) == len(theirs)
        dist = np.linalg.norm(ours[:, None, :] - theirs[None, :, :], axis=-1)
        assert (dist.min(1) < 1e-4).all() and (dist.min(0) < 1e-4).all()
        n_hidden += ps.images.shape[1] - int(vis[k].sum())
    assert n_hidden > 0, "the test geometry should include paths that miss their wall"


def test_steady_tone_matches_pyroomacoustics_in_a_shoebox():
    """One omnidirectional source, one harmonic, first order: pyroomacoustics' simulated
    signal (sinc-interpolated RIR, amplitude damping/r) equals ours × 4π, 40 samples late."""
    fs = 16000
    gamma = 0.6
    h = 1.0  # blade-pass harmonic: 2h × the shaft rate ≈ 46.9 Hz
    drone = Drone(rotor_centres_m=((0.0, 0.0),), spin=(1,))
    model = SourceModel((h,), np.zeros((1, 2)), np.array([[1.0]]), np.array([[0.3]]), name="tone")
    mics = MicArray(((0.7, 0.2), (-0.4, -0.9)))
    pose = torch.tensor([[1.7, 2.2, 0.4]], dtype=torch.float64)
    scene = Scene(drone=drone, mics=mics, room=Room.rectangle(5, 4, gamma, 1), sources=model)
    st = scene.tensors(torch.float64)
    amp, bins = spectrum(st, pose)

    pra.constants.set("rir_hpf_enable", False)
    try:
        room = pra.ShoeBox([5, 4], fs=fs, materials=pra.Material(1 - gamma**2), max_order=1)
        n = fs // 2
        t = np.arange(n) / fs
        omega = 2 * h * scene.drone.shaft_rate_rad_s
        room.add_source([1.7, 2.2], signal=np.cos(omega * t + 0.3))
        c, s = math.cos(0.4), math.sin(0.4)
        mic_world = np.array([[1.7 + c * x - s * y, 2.2 + s * x + c * y] for x, y in mics.positions_m])
        room.add_microphone_array(mic_world.T)
        room.set_sound_speed(scene.speed_of_sound_m_s)
        room.simulate()
        got = room.mic_array.signals
    finally:
        pra.constants.set("rir_hpf_enable", True)
    k = np.arange(2000, 6000)  # steady state: past the longest path and the sinc's support
    ours = 4 * math.pi * render_at(amp, bins, st, torch.tensor((k - 40) / fs)).numpy()
    err = np.abs(got[:, k] - ours).max() / np.abs(ours).max()
    assert err < 2e-3  # pyroomacoustics' 81-tap windowed sinc is the limit
