"""The forward model against an oracle that shares no code with it (`tests/oracle_direct_sum.py`:
the paper's direct sum in NumPy), and the oracle itself against pyroomacoustics and its own
closed form. Each agreement is paired with a perturbation that the comparison must catch."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import oracle_direct_sum as oracle
import pyroomacoustics as pra
import pytest
import torch
from rotorloc.sim.presets import preset
from rotorloc.sim.room import Room
from rotorloc.sim.scene import Scene
from rotorloc.sim.synthesis import synthesize

SETUP = oracle.load_setup()
POSES = np.array([[1.7, 3.1, 0.7], [3.6, 1.2, 4.0], [1.0, 1.05, 2.2]])
# four rotors with four different modulations, a constant offset on two (paper §VI, one term each)
PHI = oracle.sine_phases(
    SETUP, np.radians([20.0, 10.0, 20.0 / 3, 5.0]), np.array([1, 2, 3, 4]), np.radians([0.0, 90.0, 0.0, 270.0])
)
EXACT = 1e-8  # float64 on both sides: observed ≤ 1e-10 of the peak (the trigonometric interpolation of φ)


def _ours(scene: Scene, poses: np.ndarray, phases=None, n_samples=None, t0_s=0.0, tabulated=True) -> np.ndarray:
    st = scene.tensors(torch.float64, tabulated=tabulated)
    ph = None if phases is None else torch.as_tensor(phases)
    return synthesize(st, torch.as_tensor(poses), ph, n_samples=n_samples, t0_s=t0_s).numpy()


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a - b).max() / np.abs(b).max())


def test_the_closed_form_of_the_oracle_equals_its_sample_by_sample_sum():
    direct = oracle.signals(SETUP, POSES[0], n_samples=96, t0_s=0.05)
    assert _rel(oracle.steady_signals(SETUP, POSES[0], 96, 0.05), direct) < 1e-12


@pytest.mark.parametrize("tabulated", [False, True])
def test_modulated_synthesis_matches_the_direct_sum(tabulated):
    """Four rotors × 256 sources × 4 harmonics, direct path and first-order images, each rotor
    modulated differently, evaluated part-way through the period."""
    ph = oracle.grid_samples(SETUP, PHI, len(SETUP.spin))
    want = oracle.signals(SETUP, POSES[0], PHI, n_samples=192, t0_s=0.1234)
    got = _ours(Scene(), POSES[:1], ph, n_samples=192, t0_s=0.1234, tabulated=tabulated)[0]
    assert _rel(got, want) < EXACT


@pytest.mark.parametrize("order", [1, 2])
def test_unmodulated_synthesis_matches_the_direct_sum_to_second_order(order):
    setup = SETUP.with_room(max_order=order)
    scene = Scene(room=Room.rectangle(*setup.room_m, setup.gamma, max_order=order))
    got = _ours(scene, POSES)
    for k, pose in enumerate(POSES):
        assert _rel(got[k], oracle.steady_signals(setup, pose)) < EXACT
    # the second order matters at this tolerance: without it the signal is ≈ 1 % off
    if order == 2:
        assert _rel(oracle.steady_signals(SETUP, POSES[0]), got[0]) > 1e3 * EXACT


PERTURBED = {
    "speed of sound 343 → 340 m/s": dict(speed_of_sound_m_s=340.0),
    "γ 0.5 → 0.45": dict(gamma=0.45),
    "spin directions swapped": dict(spin=-SETUP.spin),
    "rotor centres 1 mm out": dict(rotor_centres_m=SETUP.rotor_centres_m * (1 + 0.001 / 0.485)),
    "mic ring turned 0.1°": dict(mics_m=SETUP.mics_m @ np.array(oracle._rot(math.radians(0.1))).T),
}


@pytest.mark.parametrize("change", PERTURBED, ids=list(PERTURBED))
def test_a_perturbed_model_fails_the_comparison(change):
    """The tolerance above is not loose: each of these small changes of the physics moves the
    signal by far more than `EXACT`."""
    got = _ours(Scene(), POSES[:1])[0]
    wrong = oracle.steady_signals(replace(SETUP, **PERTURBED[change]), POSES[0])
    assert _rel(got, wrong) > 100 * EXACT


def test_the_product_rotates_the_whole_body_not_only_the_rings():
    """REFERENCE.md: the authors' code left the rotor centres unrotated; the product rotates them."""
    pose = POSES[1]
    moved = SETUP.rotor_centres_m @ np.array(oracle._rot(-pose[2])).T  # undo α for the centres only
    authors = oracle.steady_signals(replace(SETUP, rotor_centres_m=moved), pose)
    got = _ours(Scene(), pose[None])[0]
    assert _rel(got, oracle.steady_signals(SETUP, pose)) < EXACT
    assert _rel(got, authors) > 0.1


@pytest.mark.parametrize("name", ["slow_sine", "gradual_frequency", "offset"])
def test_the_presets_are_the_papers_sines(name):
    peak = math.radians(20.0)
    r = np.arange(4)
    want = {
        "slow_sine": oracle.sine_phases(SETUP, np.full(4, peak), np.ones(4)),
        "gradual_frequency": oracle.sine_phases(SETUP, peak / (r + 1), r + 1),
        "offset": oracle.sine_phases(SETUP, np.full(4, peak), np.ones(4), np.radians(90.0) * r),
    }[name]
    got = preset(name).phase_samples(Scene().period_samples).numpy()
    np.testing.assert_allclose(got, oracle.grid_samples(SETUP, want, 4), rtol=0, atol=1e-12)


def test_the_oracles_images_are_pyroomacoustics_shoebox_images():
    setup = SETUP.with_room(max_order=3, gamma=0.7)
    src = np.array([1.2, 2.9])
    room = pra.ShoeBox(list(setup.room_m), fs=16000, materials=pra.Material(1 - setup.gamma**2), max_order=3)
    room.add_source(src)
    room.add_microphone_array(np.array([[3.0], [3.1]]))
    room.image_source_model()
    ps = room.sources[0]
    ours = oracle.image_points(setup, src)
    assert len(ours) == ps.images.shape[1] == 25
    for pos, gain in ours:
        j = int(np.argmin(np.linalg.norm(ps.images.T - pos, axis=1)))
        assert np.linalg.norm(ps.images[:, j] - pos) < 1e-5  # pyroomacoustics stores float32
        assert gain == pytest.approx(float(ps.damping[0, j]), rel=1e-6)
