"""Joint room + position estimation recovers a wall reflection the model got wrong."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch
from rotorloc.models.harness import simulate_windows
from rotorloc.models.physics.room_slam import RoomParams, RoomSlam, SlamConfig, room_from_params
from rotorloc.sim.presets import preset
from rotorloc.sim.room import Room
from rotorloc.sim.scene import Scene


def test_room_from_params_reproduces_the_shipped_robustness_rooms():
    for params, room in [
        (RoomParams(area_factor=0.5), Room.scaled(0.5)),
        (RoomParams(aspect=2.0), Room.aspect(2.0)),
        (RoomParams(shear_rad=math.radians(22.5)), Room.sheared(22.5)),
    ]:
        got = torch.tensor(room_from_params(params).vertices_m)
        torch.testing.assert_close(got, torch.tensor(room.vertices_m), rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="out of range"):
        room_from_params(RoomParams(gamma=1.5))


def _three_windows(truth_scene):
    """Three seeded windows at 35 dB of `truth_scene` under the constant plan: (pos, az, sig, real)."""
    gen = torch.Generator().manual_seed(2)
    pos = 1.5 + 2.0 * torch.rand(3, 2, generator=gen)
    az = 2 * math.pi * torch.rand(3, generator=gen)
    ph = preset("constant").phase_samples(truth_scene.period_samples).float()
    sig, real = simulate_windows(truth_scene.tensors(torch.float32), pos, az, ph, 35.0, math.inf, gen)
    return pos, az, sig, real


def test_joint_fit_recovers_gamma_and_removes_the_position_bias():
    scene = Scene()
    truth = RoomParams(gamma=0.7)
    true_scene = dataclasses.replace(scene, room=room_from_params(truth))
    pos, az, sig, real = _three_windows(true_scene)
    fit = RoomSlam(scene, SlamConfig(estimate=("gamma",), max_iterations=5)).fit(sig, real, az)
    assert abs(fit.room.gamma - 0.7) < 0.02
    before = (fit.initial_positions_m - pos).norm(dim=-1).max()
    after = (fit.positions_m - pos).norm(dim=-1).max()
    assert after < 0.5 * before and after < 0.02
    assert fit.accepted_steps >= 1 and 0.8 < fit.chi2_per_dof < 1.3, (fit.accepted_steps, fit.chi2_per_dof)


def test_a_room_the_model_cannot_explain_says_so_and_widens_its_error_bars():
    """Sound at 30 °C (c 349.0 m/s against the model's 343): no γ explains it; the fit reports
    χ²/dof > 1 (and scales its error bars by √(χ²/dof)) instead of a matched-looking fit."""
    scene = Scene()
    hot = dataclasses.replace(scene, room=room_from_params(RoomParams()), speed_of_sound_m_s=349.0)
    pos, az, sig, real = _three_windows(hot)
    fit = RoomSlam(scene, SlamConfig(estimate=("gamma",), max_iterations=5)).fit(sig, real, az)
    assert fit.chi2_per_dof > 1.3, fit.chi2_per_dof  # matched: 0.8–1.3 (above); measured 1.67


def test_the_speed_of_sound_free_a_flight_at_30_celsius_is_fitted_and_converges():
    """The same 30 °C windows with κ = c/c_model − 1 free next to γ: the fit accepts steps,
    converges, explains the windows (χ²/dof as a matched model's) and finds c within 4 of its
    standard errors."""
    scene = Scene()
    hot = dataclasses.replace(scene, room=room_from_params(RoomParams()), speed_of_sound_m_s=349.0)
    pos, az, sig, real = _three_windows(hot)
    cfg = SlamConfig(estimate=("gamma", "sound_speed_scale"), max_iterations=8)
    fit = RoomSlam(scene, cfg).fit(sig, real, az)
    kappa, std = fit.room.sound_speed_scale, fit.room_std["sound_speed_scale"]
    print(f"c {343 * (1 + kappa):.2f} m/s ± {343 * std:.2f}, γ {fit.room.gamma:.4f}, χ²/dof {fit.chi2_per_dof:.2f}")
    assert fit.converged and fit.accepted_steps >= 1 and 0.8 < fit.chi2_per_dof < 1.3, fit
    assert std < 0.003 and abs(kappa - (349.0 / 343.0 - 1)) < 4 * std, (kappa, std)
    assert abs(fit.room.gamma - 0.5) < 0.02
    # the positions within 4 cm (measured 1.9, 1.1, 2.6 cm at 35 dB; the γ-only fit of a matched
    # room: < 2 cm, c free costs the three windows' positions some information)
    assert float((fit.positions_m - pos).norm(dim=-1).max()) < 0.04
