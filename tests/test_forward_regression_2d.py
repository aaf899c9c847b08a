"""The paper's 2-D room reproduces the forward model's outputs from before the 3-D world.

tests/data/forward_2d_regression.npz was written by tests/data/make_forward_2d_regression.py
on main at 63af008 (before floors, ceilings and materials existed); every 2-D path — the
tabulated fast path in float32 and float64, the source sum, the exact reference, a sheared
room at order 2 and a rectangle at order 3 — must still give those numbers to 1e-12.
"""

from pathlib import Path

import numpy as np
import pytest
import torch
from rotorloc.sim.modulation import period_grid, phase
from rotorloc.sim.room import Room
from rotorloc.sim.scene import Scene
from rotorloc.sim.synthesis import spectrum, synthesize, synthesize_reference

SAVED = np.load(Path(__file__).parent / "data" / "forward_2d_regression.npz")
POSES = torch.tensor([[2.5, 2.5, 0.0], [1.1, 3.7, 2.3], [3.9, 1.05, -0.8]], dtype=torch.float64)
POSES_2 = torch.tensor([[2.6, 2.4, 0.7], [3.5, 3.6, 1.9]], dtype=torch.float64)


@pytest.fixture(scope="module")
def phases():
    beta = torch.zeros(4, 10, dtype=torch.float64)
    beta[:, 0] = torch.tensor([30.0, -20.0, 12.0, 25.0])
    beta[:, 2] = torch.tensor([5.0, 9.0, -7.0, 3.0])
    return phase(beta, period_grid(dtype=torch.float64))


def _same(got: torch.Tensor, key: str, tol: float = 1e-12) -> None:
    want = SAVED[key]
    err = np.abs(got.detach().numpy() - want).max() / np.abs(want).max()
    assert err <= tol, (key, err)


def test_reference_room_fast_path_is_unchanged(phases):
    ref = Scene()
    _same(synthesize(ref.tensors(torch.float64), POSES, None, n_samples=64), "ref_fast64_unmod")
    _same(synthesize(ref.tensors(torch.float64), POSES, phases, n_samples=64), "ref_fast64_mod")
    _same(synthesize(ref.tensors(torch.float64, tabulated=False), POSES, phases, n_samples=64), "ref_sum64_mod")
    amp, bins = spectrum(ref.tensors(torch.float64), POSES, phases)
    assert np.array_equal(bins.numpy(), SAVED["ref_spectrum_bins"])
    _same(amp, "ref_spectrum_mod")


def test_reference_room_float32_fast_path_is_bit_for_bit_unchanged(phases):
    got = synthesize(Scene().tensors(torch.float32), POSES.float(), phases.float(), n_samples=64)
    assert np.array_equal(got.numpy(), SAVED["ref_fast32_mod"])


def test_exact_reference_and_higher_orders_are_unchanged(phases):
    _same(synthesize_reference(Scene(), POSES[:2], phases, n_samples=32), "ref_exact_mod")
    sheared = Scene(room=Room.sheared(30.0, gamma=0.6, max_order=2))
    _same(synthesize(sheared.tensors(torch.float64), POSES_2, None, n_samples=64), "sheared2_fast64_unmod")
    _same(synthesize_reference(sheared, POSES_2[:1], phases, n_samples=32), "sheared2_exact_mod")
    rect3 = Scene(room=Room.rectangle(6, 5, 0.7, 3))
    _same(synthesize(rect3.tensors(torch.float64), POSES_2, None, n_samples=64), "rect3_fast64_unmod")
