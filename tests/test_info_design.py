"""Information design: the bound falls along the gradient and the plan obeys the hard limits."""

from __future__ import annotations

import torch
from rotorloc.models.physics.info_design import DesignConfig, design_phases
from rotorloc.sim.limits import check_plan
from rotorloc.sim.scene import Scene


def test_design_lowers_the_bound_and_returns_a_feasible_plan():
    scene = Scene()
    poses = torch.tensor([[1.8, 3.0, 0.4], [3.2, 1.6, 2.5]], dtype=torch.float64)
    plan, history = design_phases(scene, poses, DesignConfig(steps=3))
    assert history[-1] < 0.97 * history[0], history
    assert check_plan(plan) == []
    assert plan.beta.shape == (4, 10)
