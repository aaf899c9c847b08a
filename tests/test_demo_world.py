"""The simulated world's microphones agree with the forward model, through the companion's
own resampling and order tracking (the demo's audio path is physics, not a second model)."""

from __future__ import annotations

import math

import numpy as np
import torch
from rotorloc.companion.alignment import measure_offset
from rotorloc.companion.resample import kernel_half_width_s, resample_at
from rotorloc.companion.telemetry import RotorSample
from rotorloc.companion.windows import window_phases
from rotorloc.sim.config import load_scene
from rotorloc.sim.demo import PAPER_ROOM, ROOM_3D
from rotorloc.sim.demo.world import SimWorld
from rotorloc.sim.governor import govern
from rotorloc.sim.phase_loop import realize_phase
from rotorloc.sim.presets import preset
from rotorloc.sim.synthesis import synthesize

RATE = 48000.0
BLOCK = 4096


def _capture(world: SimWorld, t_w: float, d: float = 0.0) -> np.ndarray:
    """Render in device-sized blocks, resample onto the (angle-domain) window times."""
    sc = world.scene
    fs = sc.model_rate_hz
    half = kernel_half_width_s(fs)
    t0 = t_w - half - 0.01
    n = int((sc.period_s + 2 * half + 0.03) * RATE)
    x = np.concatenate([world.mics.render(t0 + i * BLOCK / RATE, BLOCK).T for i in range(n // BLOCK + 1)])[:n]
    omega = sc.drone.shaft_rate_rad_s
    return resample_at(x, RATE, t0, t_w + np.arange(1025) / (fs * (1 + d / omega)), fs)


def test_world_audio_at_nominal_matches_synthesis():
    world = SimWorld(scene=load_scene(PAPER_ROOM))
    t_w = 2 * world.scene.period_s  # a whole number of revolutions: rotor angle 0
    pose = world.mics.pose(t_w)
    ref = synthesize(world.scene.tensors(torch.float64), torch.tensor([pose], dtype=torch.float64))[0]
    y = _capture(world, t_w)
    assert np.max(np.abs(y - ref.numpy())) / ref.abs().max().item() < 1e-4


def test_world_audio_in_a_plan_matches_synthesis_with_the_tracked_phases():
    world = SimWorld(scene=load_scene(PAPER_ROOM))
    sc, fc = world.scene, world.fc
    plan, _ = govern(preset("slow_sine"))
    t_start = 20 / (sc.drone.shaft_rate_rad_s / (2 * math.pi))
    fc.rotors.advance_to(0.5)
    fc.contract.command.activate(0.5, t_start, plan.beta, plan.offset_rad, plan.period_s)
    fc.contract.hover_rate_rad_s = plan.hover_rate_rad_s(fc.config.limits.shaft_rate_rad_s)
    t_w = t_start + 3 * sc.period_s
    for t in np.arange(0.6, t_w + 0.5, 0.5):
        fc.rotors.advance_to(t)
    hist = [s for s in fc.rotors.history if t_w - 0.01 <= s.t <= t_w + sc.period_s]
    samples = [
        RotorSample(s.t, s.angle_rad, s.rate_rad_s, s.phase_rad, s.phase_cmd_rad, 1, 2, 0.0, "dialect")
        for s in hist[::20]
    ]  # 50 Hz telemetry
    realized = realize_phase(plan.phase_samples(1024).double(), math.inf, plan.period_s).numpy()
    omega = sc.drone.shaft_rate_rad_s
    phases, rms, d = window_phases(samples, t_w, realized, sc.period_s, omega)
    assert rms < 0.01 and d < -0.03  # the plan's hover-rate correction is seen
    pose = world.mics.pose(t_w)
    ref = synthesize(sc.tensors(torch.float64), torch.tensor([pose], dtype=torch.float64), torch.as_tensor(phases))[
        0
    ].numpy()
    err_angle = np.max(np.abs(_capture(world, t_w, d) - ref)) / np.abs(ref).max()
    err_time = np.max(np.abs(_capture(world, t_w, 0.0) - ref)) / np.abs(ref).max()
    assert err_angle < 0.03  # order tracking: one period of the plan in the window
    assert err_time > 2 * err_angle  # plain time-domain sampling is measurably worse


def test_alignment_measurement_recovers_a_known_clock_offset():
    world = SimWorld(scene=load_scene(PAPER_ROOM))
    st = world.scene.tensors(torch.float64)
    plan, _ = govern(preset("slow_sine"))
    ph = realize_phase(plan.phase_samples(1024).double(), math.inf, plan.period_s)
    pose = (2.1, 2.9, 0.7)
    x = synthesize(st, torch.tensor([pose], dtype=torch.float64), ph, t0_s=120e-6)[0].numpy()
    delta = measure_offset(st, x, ph.numpy(), *pose, world.scene.model_rate_hz)
    assert abs(delta - 120e-6) < 3e-6


def test_demo_flies_the_neural_checkpoints_own_plan_unless_told_otherwise():
    from rotorloc.companion.demo import DemoOptions, resolve_plan
    from rotorloc.models.neural.shipped import SHIPPED_DIR, SHIPPED_DIR_3D

    assert resolve_plan(DemoOptions()) == "preset:slow_sine"
    neural = resolve_plan(DemoOptions(estimator="neural"))  # the default room is 3-D
    assert neural == str((SHIPPED_DIR_3D / "plan.json").resolve())
    assert resolve_plan(DemoOptions(estimator="neural", room="reference")) == str((SHIPPED_DIR / "plan.json").resolve())
    assert resolve_plan(DemoOptions(estimator="neural", plan="preset:constant")) == "preset:constant"


def test_the_3d_demo_world_renders_its_height():
    """In the 3-D room (floor, ceiling, order 2) the microphones hear the flight's height, 1.2 m
    at the start, and the alignment is measured at the 3-D estimate."""
    setup = load_scene(ROOM_3D)
    world = SimWorld(scene=setup)
    sc = world.scene
    assert sc.room.is_3d and (sc.room.floor_m, sc.room.ceiling_m) == (setup.room.floor_m, setup.room.ceiling_m)
    assert sc.mics.height_above_rotors_m == setup.mics.height_above_rotors_m < 0  # below the arms
    t_w = 2 * sc.period_s
    pose = world.mics.pose(t_w)
    assert len(pose) == 4 and pose[2] == 1.2  # x, y, z, azimuth
    # the exact source sum on both sides: the 3-D radiation table takes ~20–40 s to build (the
    # demo builds it once, in its warm-up); its accuracy is sim's tests' business
    world.mics.st = sc.tensors(torch.float32, tabulated=False)
    st = sc.tensors(torch.float64, tabulated=False)
    ref = synthesize(st, torch.tensor([pose], dtype=torch.float64))[0]
    y = _capture(world, t_w)
    assert np.max(np.abs(y - ref.numpy())) / ref.abs().max().item() < 1e-4
    lower = synthesize(st, torch.tensor([[*pose[:2], 1.0, pose[3]]], dtype=torch.float64))[0]
    assert np.max(np.abs(y - lower.numpy())) / ref.abs().max().item() > 1e-2  # 20 cm lower is heard
    plan, _ = govern(preset("slow_sine"))
    ph = realize_phase(plan.phase_samples(1024).double(), math.inf, plan.period_s)
    x = synthesize(st, torch.tensor([pose], dtype=torch.float64), ph, t0_s=120e-6)[0].numpy()
    delta = measure_offset(st, x, ph.numpy(), pose[0], pose[1], pose[3], sc.model_rate_hz, z_m=pose[2])
    assert abs(delta - 120e-6) < 3e-6


def test_a_built_airframe_world_hears_its_gains_and_encoder_offsets():
    # the demo's perturbed world (WorldConfig.mic_gains, .encoder_offset_rad): what the companion
    # captures is the forward model through the microphones' complex gains, at the shaft angles the
    # FC reports + the encoder offsets (models.physics.field_truth.recorded_windows' convention)
    from rotorloc.sim.demo.world import WorldConfig

    sc = load_scene(PAPER_ROOM)
    gains = tuple(10 ** (0.05 * m / 20) * np.exp(1j * math.radians(2.0 * m)) for m in range(8))
    offsets = (0.0, math.radians(5.0), math.radians(-3.0), math.radians(4.0))
    world = SimWorld(WorldConfig(mic_gains=gains, encoder_offset_rad=offsets), scene=sc)
    t_w = 2 * sc.period_s  # whole revolutions: the FC reports angle 0
    pose = torch.tensor([world.mics.pose(t_w)], dtype=torch.float64)
    heard = torch.tensor(offsets, dtype=torch.float64)[:, None].expand(-1, sc.period_samples)
    clean = synthesize(sc.tensors(torch.float64), pose, heard)[0, :, : sc.period_samples]
    n = sc.period_samples
    ref = torch.fft.irfft(torch.fft.rfft(clean, dim=-1) * torch.as_tensor(gains)[:, None], n=n, dim=-1).numpy()
    y = _capture(world, t_w)[:, :n]
    assert np.max(np.abs(y - ref)) / np.abs(ref).max() < 1e-4
    plain = _capture(SimWorld(scene=sc), t_w)[:, :n]
    assert np.max(np.abs(plain - ref)) / np.abs(ref).max() > 0.05  # the perturbation is not lost in the tolerance
