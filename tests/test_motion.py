"""The moving drone: the exact trajectory reference and the quasi-static fast model (sim.motion)."""

import numpy as np
import pytest
import torch
from rotorloc.sim.motion import synthesize_moving, synthesize_reference_moving
from rotorloc.sim.room import Room
from rotorloc.sim.synthesis import synthesize_reference
from test_forward_3d import _small_scene

POSE = torch.tensor([[2.4, 2.1, 1.5, 0.3, 0.02, -0.01]], dtype=torch.float64)


@pytest.fixture(scope="module")
def scene():
    return _small_scene(Room.rectangle(5, 5, 0.5, 2).extruded(0.0, 3.0, "concrete_floor", "ceiling_plasterboard"))


def test_a_drone_at_rest_is_the_static_exact_reference(scene):
    moving = synthesize_reference_moving(scene, POSE, torch.zeros(1, 4), n_samples=120, t0_s=0.1)
    static = synthesize_reference(scene, POSE, n_samples=120, t0_s=0.1)
    np.testing.assert_allclose(moving.numpy(), static.numpy(), rtol=0, atol=1e-12 * float(static.abs().max()))


def test_quasi_static_model_recovers_most_of_what_ignoring_motion_costs(scene):
    """0.3 m/s and 30 °/s over 300 samples (0.1 s): the static pose at the window centre errs by
    ≳ 0.3 %; the quasi-static model (3 nodes) leaves under half of that (measured 0.17 % of 0.48 %) (its residual is the
    emission-time shift of the sources, O(v/c), which it leaves out)."""
    rate = torch.tensor([[0.3, 0.1, 0.0, 0.52]], dtype=torch.float64)
    truth = synthesize_reference_moving(scene, POSE, rate, n_samples=300)
    st = scene.tensors(torch.float64, tabulated=False)
    static = synthesize_moving(st, POSE, rate, n_samples=300, nodes=1)
    moving = synthesize_moving(st, POSE, rate, n_samples=300, nodes=3)
    err_static = float((static - truth).norm() / truth.norm())
    err_moving = float((moving - truth).norm() / truth.norm())
    assert err_static > 3e-3 and err_moving < err_static / 2, (err_static, err_moving)


def test_bad_rates_and_a_trajectory_leaving_the_room_are_refused(scene):
    with pytest.raises(ValueError, match=r"rates must have shape \(B, 4\)"):
        synthesize_moving(scene, POSE, torch.zeros(1, 3))
    fast = torch.tensor([[30.0, 0.0, 0.0, 0.0]], dtype=torch.float64)  # 10 m in a window
    with pytest.raises(ValueError, match="outside the walls"):
        synthesize_reference_moving(scene, POSE, fast, n_samples=1025)
