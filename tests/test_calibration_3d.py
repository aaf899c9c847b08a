"""Calibration in the 3-D room (models/physics/calibration.py, nuisance_bound.py): every
surface's absorption per octave band (floor and ceiling included), the microphones' heights,
the room's height, positions (x, y, z) and the speed of sound; the calibration file's version 3."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch
from rotorloc.models.physics.calibration import Calibration, CalibrationError
from rotorloc.models.physics.crb import CRBConfig
from rotorloc.models.physics.nuisance_bound import (
    ABSORPTION_BANDS_HZ,
    absorbed_room,
    nuisance_jacobian,
    shifted_mics,
    stretched_room,
    surface_absorption,
    with_sound_speed,
)
from rotorloc.models.physics.spectral_model import SpectralModel
from rotorloc.sim.config import load_scene
from rotorloc.sim.presets import preset

ROOM3D = load_scene("room3d-5x5x3")  # walls γ 0.5, concrete floor, plasterboard ceiling, order 2
# first order (7 paths a source): the columns' checks at a quarter of the cost, the same code
ORDER1 = dataclasses.replace(ROOM3D, room=dataclasses.replace(ROOM3D.room, max_order=1))
PHASES = preset("constant").phase_samples(ROOM3D.period_samples).double()  # unmodulated: the cheapest model
POSES = torch.tensor([[2.0, 3.0, 1.4, 0.3]], dtype=torch.float64)
GROUPS_3D = ("surface_absorption", "mic_position", "room_scale", "sound_speed")
FLOOR, CEILING = ROOM3D.room.n_walls, ROOM3D.room.n_walls + 1


def _spectrum(scene, poses=POSES):
    model = SpectralModel(scene, CRBConfig().spectral)
    mod = model.modulation(PHASES.expand(len(poses), *PHASES.shape))
    return model.rfft_model(poses[:, None], mod, model.support(mod.n))[:, 0]


def _close(analytic, numeric, tol=1e-5):
    err = (analytic - numeric).abs().max() / analytic.abs().max()
    assert err < tol, float(err)


def test_the_3d_columns_are_the_derivatives_of_the_moved_surfaces_microphones_room_and_air():
    jac = nuisance_jacobian(ORDER1, POSES, PHASES, GROUPS_3D)
    assert jac.n_pos == 3 and jac.names[:3] == ["x", "y", "z"]
    assert jac.jac.shape[-1] == 3 + 6 * 2 + 8 * 3 + 3 + 1

    def col(name):
        return jac.jac[..., jac.names.index(name)]

    a0 = surface_absorption(ORDER1.room)
    np.testing.assert_allclose(a0[FLOOR], [0.01, 0.03])  # concrete_floor's 125 and 250 Hz bands
    h = 1e-5
    for surface, band in [(FLOOR, 1), (CEILING, 0)]:
        d = np.zeros_like(a0)
        d[surface, band] = h
        rooms = [absorbed_room(ORDER1.room, a0 + s * d) for s in (1, -1)]
        plus, minus = (_spectrum(dataclasses.replace(ORDER1, room=r)) for r in rooms)
        _close(col(f"surface_absorption[{surface},{ABSORPTION_BANDS_HZ[band]:g}Hz]"), (plus - minus) / (2 * h))
    # the floor's 125 Hz band is clipped to α = 0 at the lowest harmonics (extrapolated below
    # 125 Hz), so its column is smaller than the 250 Hz band's there, but not zero
    assert col(f"surface_absorption[{FLOOR},125Hz]").abs().max() > 0
    off = np.zeros((ORDER1.mics.n_mics, 3))
    off[5, 2] = 1e-5
    numeric = (_spectrum(shifted_mics(ORDER1, off)) - _spectrum(shifted_mics(ORDER1, -off))) / 2e-5
    _close(col("mic_position[5,z]"), numeric, 1e-4)
    e = torch.tensor([0.0, 0.0, 1e-5, 0.0], dtype=torch.float64)
    _close(col("z"), (_spectrum(ORDER1, POSES + e) - _spectrum(ORDER1, POSES - e)) / 2e-5, 1e-4)
    ds = np.array([0.0, 0.0, 1e-5])
    room = [dataclasses.replace(ORDER1, room=stretched_room(ORDER1.room, s * ds)) for s in (1, -1)]
    _close(col("room_scale[2]"), (_spectrum(room[0]) - _spectrum(room[1])) / 2e-5, 1e-4)
    air = [_spectrum(with_sound_speed(ORDER1, s * 1e-6)) for s in (1, -1)]
    _close(col("sound_speed[0]"), (air[0] - air[1]) / 2e-6, 1e-4)
    # a 3-D room has no per-wall γ column: its walls are surfaces with materials
    assert not any(n.startswith("wall_gamma") for n in nuisance_jacobian(ORDER1, POSES, PHASES, ("wall_gamma",)).names)


def test_a_3d_calibration_moves_the_surfaces_the_microphones_heights_and_the_air(tmp_path):
    cal = Calibration.nominal(ROOM3D)
    assert cal.wall_gamma.shape == (0,) and cal.surface_absorption.shape == (6, 2)
    assert cal.mic_offset_m.shape == (8, 3) and cal.room_scale.shape == (3,)
    nominal = cal.scene_for(ROOM3D)  # nominal: the scene itself
    assert nominal.room == ROOM3D.room and nominal.mics == ROOM3D.mics and nominal.speed_of_sound_m_s == 343.0
    cal.surface_absorption[CEILING] = [0.4, 0.5]
    cal.mic_offset_m[2] = [1e-3, -2e-3, 3e-3]
    cal.room_scale[2] = 0.01
    cal.sound_speed_scale[0] = 0.017
    scene = cal.scene_for(ROOM3D)
    moved = scene.mics.positions(torch.float64, dim=3) - ROOM3D.mics.positions(torch.float64, dim=3)
    np.testing.assert_allclose(moved.numpy(), cal.mic_offset_m, atol=1e-12)
    assert scene.room.ceiling_m == pytest.approx(3.03, abs=1e-12)
    assert scene.speed_of_sound_m_s == pytest.approx(343.0 * 1.017, abs=1e-9)
    np.testing.assert_allclose(scene.room.ceiling_material.absorption_at([125.0, 250.0]), [0.4, 0.5])
    np.testing.assert_allclose(surface_absorption(scene.room)[:FLOOR], surface_absorption(ROOM3D.room)[:FLOOR])
    back = Calibration.load(cal.save(tmp_path / "cal.json"), ROOM3D)
    np.testing.assert_array_equal(back.surface_absorption, cal.surface_absorption)
    np.testing.assert_array_equal(back.mic_offset_m, cal.mic_offset_m)
    assert back.sound_speed_scale[0] == 0.017
    data = json.loads((tmp_path / "cal.json").read_text())
    assert data["version"] == 3
    for change, message in [
        ({"surface_absorption": [[0.5, 1.5]] * 6}, r"surface_absorption must be \(surfaces, 2\) energy absorptions"),
        ({"sound_speed_scale": [0.5]}, "sound_speed_scale must be one fraction"),
        ({"mic_offset_m": np.zeros((8, 2)).tolist()}, r"mic_offset_m has shape \(8, 2\), the scene needs \(8, 3\)"),
    ]:
        (tmp_path / "bad.json").write_text(json.dumps(data | change))
        with pytest.raises(CalibrationError, match=message):
            Calibration.load(tmp_path / "bad.json", ROOM3D)


def test_a_version_2_file_of_a_3d_room_reads_with_its_walls_as_flat_absorption(tmp_path):
    """Before version 3 a 3-D room's calibration had one γ per wall and (x, y) offsets: its walls
    become the flat absorption 1 − γ², floor and ceiling nominal, the offsets z = 0."""
    old = {
        "format": "rotorloc-calibration",
        "version": 2,
        "mic_gain_db": [0.0] + [0.5] * 7,
        "mic_phase_rad": [0.0] * 8,
        "rotor_phase_rad": [0.0] * 4,
        "source_gain_db": Calibration.nominal(ROOM3D).source_gain_db.tolist(),
        "source_phase_rad": Calibration.nominal(ROOM3D).source_phase_rad.tolist(),
        "wall_gamma": [0.6, 0.5, 0.4, 0.5],
        "mic_offset_m": [[1e-3, 0.0]] * 8,
        "room_scale": [0.0, 0.0, 0.0],
    }
    (tmp_path / "v2.json").write_text(json.dumps(old))
    cal = Calibration.load(tmp_path / "v2.json", ROOM3D)
    np.testing.assert_allclose(cal.surface_absorption[0], [0.64, 0.64])
    np.testing.assert_allclose(cal.surface_absorption[2], [0.84, 0.84])
    np.testing.assert_array_equal(cal.surface_absorption[FLOOR:], surface_absorption(ROOM3D.room)[FLOOR:])
    np.testing.assert_array_equal(cal.mic_offset_m[:, 2], 0.0)
    assert cal.mic_offset_m[3, 0] == 1e-3 and cal.sound_speed_scale[0] == 0.0
