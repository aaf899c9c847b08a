"""The calibration in a 3-D room (models/physics/calibration3d.py and calibration.py's 3-D parts):
the fit's step lands on the parameter its Jacobian column names, and the first stage with the
floor's and ceiling's images finds the body and each window's height from a barometer's start."""

from __future__ import annotations

import math

import numpy as np
import torch
from rotorloc.models.physics.calibration import Calibration
from rotorloc.models.physics.calibration3d import vertical_images
from rotorloc.models.physics.nuisance_bound import nuisance_jacobian
from rotorloc.sim.config import load_scene
from rotorloc.sim.presets import preset

BASE = load_scene("room3d-5x5x3")
N = BASE.period_samples


def test_the_vertical_images_are_the_floors_and_the_ceilings_to_order_two():
    maps = BASE.tensors(torch.float64).image_maps
    floor, ceiling = BASE.room.n_walls, BASE.room.n_walls + 1
    got = sorted(maps[i].walls for i in vertical_images(BASE))
    assert got == sorted([(floor,), (ceiling,), (floor, ceiling), (ceiling, floor)])


def test_a_step_moves_the_parameter_its_jacobian_column_names():
    """In 3-D the surfaces' absorption columns come between the source's and the microphones'
    positions; the calibration vector must read the step in that order (it once did not: a
    step along the floor's absorption moved a microphone)."""
    ph = preset("slow_sine").phase_samples(N).double()
    pose = torch.tensor([[2.5, 2.5, 1.5, 0.3]], dtype=torch.float64)
    groups = ("mic_gain", "surface_absorption", "mic_position", "room_scale")
    jac = nuisance_jacobian(BASE, pose, ph, groups, images=vertical_images(BASE))
    names = [jac.names[i] for i in jac.columns(groups)[jac.n_pos :]]
    cal = Calibration.nominal(BASE)
    assert len(names) == len(cal.vector(groups))
    for want, field, index in [
        ("surface_absorption[4,125Hz]", "surface_absorption", (4, 0)),
        ("surface_absorption[5,250Hz]", "surface_absorption", (5, 1)),
        ("mic_position[3,z]", "mic_offset_m", (3, 2)),
        ("room_scale[2]", "room_scale", (2,)),
    ]:
        step = np.zeros(len(names))
        step[names.index(want)] = 1e-3
        moved = cal.moved(step, groups)
        delta = getattr(moved, field) - getattr(cal, field)
        assert delta[index] == 1e-3 or math.isclose(delta[index], 1e-3, rel_tol=1e-9), (want, delta)
        assert np.count_nonzero(np.abs(delta) > 1e-12) == 1, (want, delta)
