"""`sim.propagation.body_surely_inside`, the forward model's quick test that a body is inside the room,
is sufficient for the exact one: where it says yes, no rotor disc or microphone is out."""

from __future__ import annotations

import math

import pytest
import torch
from rotorloc.sim.config import load_scene
from rotorloc.sim.geometry import body_to_world
from rotorloc.sim.propagation import SURELY_INSIDE_MAX_POSES, body_surely_inside, check_inside_exact


def _exact_ok(st, pose: torch.Tensor) -> bool:
    poses = pose[None]
    try:
        check_inside_exact(st, poses, body_to_world(st.centre_body, poses), body_to_world(st.mics_body, poses))
    except ValueError:
        return False
    return True


@pytest.mark.parametrize("room", ["room3d-5x5x3", "reference"])
def test_the_quick_inside_test_never_passes_a_body_that_is_out(room):
    st = load_scene(room).tensors(torch.float32)
    r = st.scene.room
    gen = torch.Generator().manual_seed(4)
    xs = [v[0] for v in r.vertices_m]
    ys = [v[1] for v in r.vertices_m]
    n = 400
    x = min(xs) + (max(xs) - min(xs)) * torch.rand(n, generator=gen)
    y = min(ys) + (max(ys) - min(ys)) * torch.rand(n, generator=gen)
    yaw = 2 * math.pi * torch.rand(n, generator=gen)
    if r.is_3d:
        z = r.floor_m + (r.ceiling_m - r.floor_m) * torch.rand(n, generator=gen)
        tilt = torch.where(torch.rand(n, generator=gen) < 0.2, 0.05, 0.0)  # a fifth tilted: the exact test's
        poses = torch.stack([x, y, z, yaw, tilt, -tilt], -1)
    else:
        poses = torch.stack([x, y, yaw], -1)
    quick = [body_surely_inside(st, p[None]) for p in poses]
    exact = [_exact_ok(st, p) for p in poses]
    assert not any(q and not e for q, e in zip(quick, exact, strict=True))  # sufficient
    assert sum(quick) > 0.2 * n  # and it says yes often: the centre of the room
    assert sum(e and not q for q, e in zip(quick, exact, strict=True)) > 0  # only sufficient: near the walls
    assert not body_surely_inside(st, poses)  # a batch with one body out is not passed
    assert body_surely_inside(st, poses[torch.tensor(quick)][:SURELY_INSIDE_MAX_POSES])
