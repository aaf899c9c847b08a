"""The bound with nuisance parameters (models/physics/nuisance_bound.py): its Jacobian columns
against finite differences of the forward model, its position part against the plain bound,
and the gauges it claims are exactly the unidentifiable directions."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from rotorloc.models.physics.crb import CRBConfig, SpectralModel, fisher_information, rms_bound_m
from rotorloc.models.physics.nuisance_bound import (
    GROUPS,
    calibration_information,
    identifiability,
    nuisance_jacobian,
    position_bound_m,
    shifted_mics,
    stretched_room,
)
from rotorloc.sim.config import load_scene
from rotorloc.sim.presets import preset
from rotorloc.sim.sources import SOURCES_PER_RING

SCENE = load_scene("reference")
PHASES = preset("slow_sine").phase_samples(SCENE.period_samples).double()
POSES = torch.tensor([[2.0, 3.0, 0.3], [3.4, 1.7, 2.1]], dtype=torch.float64)
CFG = CRBConfig()


@pytest.fixture(scope="module")
def jac():
    return nuisance_jacobian(SCENE, POSES, PHASES)


def _spectrum(scene, phases=PHASES, poses=POSES):
    model = SpectralModel(scene, CFG.spectral)
    mod = model.modulation(torch.as_tensor(phases).expand(len(poses), *PHASES.shape))
    return model.rfft_model(poses[:, None], mod, model.support(mod.n))[:, 0]


def _col(j, name):
    return j.jac[..., j.names.index(name)]


def _close(analytic, numeric):
    err = (analytic - numeric).abs().max() / analytic.abs().max()
    assert err < 1e-5, float(err)


def test_position_part_is_the_plain_bound(jac):
    plain = rms_bound_m(fisher_information(SpectralModel(SCENE, CFG.spectral), POSES, PHASES, 30.0)[0])
    torch.testing.assert_close(position_bound_m(jac.fisher(30.0), [0, 1]), plain, rtol=1e-6, atol=0)


def test_rotor_phase_column_is_the_derivative_of_a_shifted_shaft(jac):
    eps = 1e-5
    shift = torch.zeros_like(PHASES)
    shift[2] = eps
    numeric = (_spectrum(SCENE, PHASES + shift) - _spectrum(SCENE, PHASES - shift)) / (2 * eps)
    _close(_col(jac, "rotor_phase[2]"), numeric)


def test_source_column_is_the_derivative_of_a_scaled_ring(jac):
    eps = 1e-6
    ring = np.arange(SCENE.sources.amplitude.shape[0]) // SOURCES_PER_RING
    scale = np.ones_like(SCENE.sources.amplitude)

    def scaled(e):
        s = scale.copy()
        s[ring == 1, 2] = np.exp(e)
        src = dataclasses.replace(SCENE.sources, amplitude=SCENE.sources.amplitude * s)
        return _spectrum(dataclasses.replace(SCENE, sources=src))

    _close(_col(jac, "source_amp[1,2]"), (scaled(eps) - scaled(-eps)) / (2 * eps))


def test_wall_column_is_the_derivative_of_its_reflection(jac):
    eps = 1e-6
    room = SCENE.room

    def with_gamma(e):
        g = list(room.reflection)
        g[1] += e
        return _spectrum(dataclasses.replace(SCENE, room=dataclasses.replace(room, reflection=tuple(g))))

    _close(_col(jac, "wall_gamma[1]"), (with_gamma(eps) - with_gamma(-eps)) / (2 * eps))


def test_mic_position_column_is_the_derivative_of_a_moved_microphone(jac):
    eps = 1e-5
    off = np.zeros((SCENE.mics.n_mics, 2))
    off[3, 1] = eps
    numeric = (_spectrum(shifted_mics(SCENE, off)) - _spectrum(shifted_mics(SCENE, -off))) / (2 * eps)
    _close(_col(jac, "mic_position[3,y]"), numeric)
    assert _col(jac, "mic_position[3,y]")[:, 2].abs().max() == 0  # microphone 2 does not hear it move


def test_room_scale_column_is_the_derivative_of_a_stretched_room(jac):
    eps = 1e-5

    def stretched(e):
        return _spectrum(dataclasses.replace(SCENE, room=stretched_room(SCENE.room, [e, 0.0])))

    _close(_col(jac, "room_scale[0]"), (stretched(eps) - stretched(-eps)) / (2 * eps))
    wide = stretched_room(SCENE.room, [0.02, -0.01])
    assert max(x for x, _ in wide.vertices_m) == pytest.approx(1.02 * max(x for x, _ in SCENE.room.vertices_m))
    assert max(y for _, y in wide.vertices_m) == pytest.approx(0.99 * max(y for _, y in SCENE.room.vertices_m))


def test_the_gauges_are_the_only_unidentifiable_directions(jac):
    fisher = jac.fisher(30.0)
    every = list(range(len(jac.names)))
    names = jac.names[2:]
    free = identifiability(calibration_information(fisher, every), names)
    assert free["rank"] == len(names) - 3  # common gain, common phase, common shaft phase
    fixed = jac.columns(GROUPS)
    ident = identifiability(calibration_information(fisher, fixed), [jac.names[i] for i in fixed[2:]])
    assert ident["rank"] == ident["parameters"] == len(names) - 3


def test_a_free_nuisance_costs_position_information(jac):
    fisher = jac.fisher(30.0)
    known = position_bound_m(fisher, [0, 1])
    every = position_bound_m(fisher, jac.columns(GROUPS))
    assert torch.all(every > 1.2 * known) and torch.all(torch.isfinite(every))


def test_a_first_order_rectangle_moves_only_its_own_walls_images():
    # the separable path (each image once, a position's difference over its own walls' images) is
    # the same Jacobian as every path evaluated at every moved pose (images named: the general path)
    groups = ("mic_gain", "rotor_phase", "wall_gamma")
    assert SpectralModel(SCENE, CFG.spectral).separable_images() is not None
    for central in (True, False):
        fast = nuisance_jacobian(SCENE, POSES, PHASES, groups, central=central)
        every = nuisance_jacobian(SCENE, POSES, PHASES, groups, central=central, images=list(range(1, 5)))
        assert fast.names == every.names
        scale = every.jac.abs().amax((0, 1, 2))  # each column's size
        assert float(((fast.jac - every.jac).abs().amax((0, 1, 2)) / scale).max()) < 1e-6, central
        torch.testing.assert_close(fast.spectrum, every.spectrum, rtol=1e-12, atol=0)
