"""`SceneTensors.build` shares the body's caches (direct path, rotors' radiation tables) between
scenes that differ only in their room (sim/scene.py), and with no scene of another body."""

from __future__ import annotations

import dataclasses

import torch
from rotorloc.sim.config import load_scene

BASE = load_scene("reference")


def test_a_room_with_other_walls_shares_the_bodys_caches_and_another_body_does_not():
    moments = BASE.tensors(torch.float64).direct_moments(3)  # (1, R, 1, M, H, J)
    walls = dataclasses.replace(BASE.room, reflection=tuple(0.5 * g for g in BASE.room.reflection))
    assert dataclasses.replace(BASE, room=walls).tensors(torch.float64).direct_moments(3) is moments
    # another body is computed afresh: the source moments are linear in the sources' amplitudes
    src = dataclasses.replace(BASE.sources, amplitude=2 * BASE.sources.amplitude)
    louder = dataclasses.replace(BASE, sources=src).tensors(torch.float64).direct_moments(3)
    torch.testing.assert_close(louder, 2 * moments)
    faster = dataclasses.replace(BASE, speed_of_sound_m_s=1.01 * BASE.speed_of_sound_m_s)
    assert not torch.allclose(faster.tensors(torch.float64).direct_moments(3), moments)
    single = BASE.tensors(torch.float32).direct_moments(3)
    assert single.dtype == torch.complex64 and single is not moments
