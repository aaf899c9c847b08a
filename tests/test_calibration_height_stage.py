"""The calibration in a 3-D room (models/physics/calibration3d.py and calibration.py's 3-D parts):
the fit's step lands on the parameter its Jacobian column names, and the first stage with the
floor's and ceiling's images finds the body and each window's height from a barometer's start."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from rotorloc.models.physics.calibration import Calibration, CalibrationConfig, _measure
from rotorloc.models.physics.calibration3d import HEIGHT_PRIOR_STD_M, height_stage, stage_columns, vertical_images
from rotorloc.models.physics.field_truth import recorded_windows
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


def test_the_height_stage_finds_the_body_the_floor_the_ceiling_and_each_windows_height():
    """Truth: microphone gains ±1 dB and phases ±5°, encoders ±5°, the floor's and the ceiling's
    absorption off the nominal, walls that reflect nothing (this stage's model is then the
    truth's), a window at 1.2 m and one at 1.8 m, 25 dB; the flight controller's heights 0.2 m
    high (a barometer's bias). The stage converges and every fitted parameter — each window's
    height and the room's included — lies within 4 σ of the truth (σ: the Cramér–Rao bound of
    the stage's model, the heights' prior included)."""
    rng = np.random.default_rng(3)
    walls = Calibration.nominal(BASE).surface_absorption
    walls[: BASE.room.n_walls] = 1.0
    base = Calibration.nominal(BASE)
    base.surface_absorption = walls
    base = base.scene_for(BASE)  # the model's room: walls that absorb, floor and ceiling nominal
    truth = Calibration.nominal(base)
    truth.mic_gain_db[1:] = rng.uniform(-1, 1, 7)
    truth.mic_phase_rad[1:] = np.radians(rng.uniform(-5, 5, 7))
    truth.rotor_phase_rad[1:] = np.radians(rng.uniform(-5, 5, 3))
    truth.surface_absorption[-2:] = [[0.15, 0.3], [0.4, 0.55]]
    gen = torch.Generator().manual_seed(0)
    ph = preset("slow_sine").phase_samples(N).double()
    pos = torch.tensor([[1.9, 2.4, 1.2], [3.0, 2.7, 1.8]], dtype=torch.float64)
    az = torch.tensor([0.2, 3.4], dtype=torch.float64)
    sig, reported = recorded_windows(truth, base, torch.cat([pos, az[:, None]], -1), ph, 25.0, gen)
    cfg = CalibrationConfig(body_groups=("mic_gain", "mic_phase", "rotor_phase"), body_iterations=10)
    x, noise_var = _measure(base, sig.double(), reported.double(), cfg)
    baro = pos[:, 2] + 0.2
    cal, z, status = height_stage(base, Calibration.nominal(base), reported.double(), az, baro, x, noise_var, cfg)
    assert status["converged"] and status["chi2_per_dof"] < 1.3, status
    # the bound: the stage's model at the truth, whitened by the measured noise, the prior on z
    groups = (*cfg.body_groups, "surface_absorption", "room_scale")
    real = reported.double() + torch.as_tensor(truth.rotor_phase_rad)[:, None]
    poses = torch.cat([pos, az[:, None]], -1)
    jac = nuisance_jacobian(truth.scene_for(base), poses, real, groups, images=vertical_images(base))
    cols = jac.columns(groups)
    names = [jac.names[i] for i in cols[3:]]
    free = np.flatnonzero(stage_columns(names, base.room.n_walls)).tolist()
    g = torch.as_tensor(truth.mic_gains(), dtype=torch.complex128)[None, :, None, None]
    a = g * jac.jac[..., cols] * torch.sqrt(jac.weights / (noise_var[:, None, None] * jac.n_grid))[..., None]
    a_z, a_nu, n = a[..., 2], a[..., 3:][..., free], len(pos)
    rows = [torch.cat([a_z.real.reshape(n, -1), a_z.imag.reshape(n, -1)], 1)]
    nu = torch.cat([a_nu.real.reshape(n, -1, len(free)), a_nu.imag.reshape(n, -1, len(free))], 1)
    big = torch.zeros(nu.shape[1] * n, n + len(free), dtype=torch.float64)
    for j in range(n):
        big[j * nu.shape[1] : (j + 1) * nu.shape[1], j] = rows[0][j]
        big[j * nu.shape[1] : (j + 1) * nu.shape[1], n:] = nu[j]
    info = big.T @ big
    info[range(n), range(n)] += HEIGHT_PRIOR_STD_M**-2
    std = np.sqrt(np.diag(np.linalg.inv(info.numpy())))
    diff = np.concatenate([(z - pos[:, 2]).numpy(), (cal.vector(groups) - truth.vector(groups))[free]])
    labels = [f"z[{j}]" for j in range(n)] + [names[i] for i in free]
    angle = np.array(["phase" in n for n in labels])
    diff[angle] = np.remainder(diff[angle] + np.pi, 2 * np.pi) - np.pi
    score = np.abs(diff / std)
    worst = sorted(zip(score.round(2), labels, strict=True))[-4:]
    print("height stage: z error (cm)", (100 * (z - pos[:, 2])).numpy().round(2), "largest z-scores", worst)
    assert score.max() < 4, sorted(zip(score.round(1), labels, strict=True))[-3:]
    # the barometer's 0.2 m bias is gone (measured: 2.5 and −5.6 cm, within 2 σ)
    assert float((z - pos[:, 2]).abs().max()) < 0.1


def test_heights_that_do_not_match_the_windows_are_refused_by_name():
    from rotorloc.models.estimators import build_estimator
    from rotorloc.models.physics.calibration import calibrate

    sig = torch.zeros(2, BASE.mics.n_mics, N + 1, dtype=torch.float64)
    ph = torch.zeros(2, BASE.drone.n_rotors, N, dtype=torch.float64)
    az = torch.zeros(2, dtype=torch.float64)
    for heights in (torch.tensor([1.2]), torch.tensor([1.2, math.nan])):
        with pytest.raises(ValueError, match="heights_m must be 2 finite heights"):
            calibrate(BASE, sig, ph, az, lambda sc: build_estimator("ml", sc), heights_m=heights)
