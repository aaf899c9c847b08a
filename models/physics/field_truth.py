"""A field airframe and room: the truth a calibration must find, drawn within the tolerances a
real drone is built and surveyed to (`TOLERANCES`), and what the drone records in it.

Used by the tests and `benchmarks/bench_reality.py`; `Calibration` (models/physics/calibration.py)
holds the draw, so the matched model of a benchmark is the truth's own scene and corrections.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from rotorloc.models.physics.calibration import Calibration
from rotorloc.sim.scene import Scene

TOLERANCES = (
    "mic gain ±1 dB",
    "mic phase ±5°",
    "mic position ±3 mm",
    "encoder ±5°",
    "source ±3 dB, ±30°",
    "γ per wall",
    "room ±2 %",
)
AIR = "c at 30 °C"  # not a build tolerance: the day's air (`drawn_tolerances` draws it when asked)
SOUND_SPEED_30C_SCALE = math.sqrt((273.15 + 30.0) / (273.15 + 20.0)) - 1.0  # c ∝ √T; the model's 343 m/s ≈ 20 °C


def drawn_tolerances(
    base: Scene, rng: np.random.Generator, kinds: tuple[str, ...] = TOLERANCES, gamma_range=(0.3, 0.7)
) -> Calibration:
    """A field airframe and room drawn within the tolerances `kinds` (each of `TOLERANCES`, or
    `AIR`; the others nominal), as the truth a calibration must find; gauges (mic 0, rotor 0)
    stay nominal. In a 3-D room "γ per wall" draws every surface (walls, floor, ceiling) an
    amplitude reflection in `gamma_range` at each of the bands 125 and 250 Hz (so it differs
    between harmonics), and the microphones' offsets are (x, y, z)."""
    c = Calibration.nominal(base)
    m, r = len(c.mic_gain_db), len(c.rotor_phase_rad)
    if "mic gain ±1 dB" in kinds:
        c.mic_gain_db = np.concatenate([[0], rng.uniform(-1, 1, m - 1)])
    if "mic phase ±5°" in kinds:
        c.mic_phase_rad = np.concatenate([[0], np.radians(rng.uniform(-5, 5, m - 1))])
    if "encoder ±5°" in kinds:
        c.rotor_phase_rad = np.concatenate([[0], np.radians(rng.uniform(-5, 5, r - 1))])
    if "source ±3 dB, ±30°" in kinds:
        c.source_gain_db = rng.uniform(-3, 3, c.source_gain_db.shape)
        c.source_phase_rad = np.radians(rng.uniform(-30, 30, c.source_gain_db.shape))
    if "γ per wall" in kinds:
        c.wall_gamma = rng.uniform(*gamma_range, len(c.wall_gamma))
        c.surface_absorption = 1.0 - rng.uniform(*gamma_range, c.surface_absorption.shape) ** 2
    if "mic position ±3 mm" in kinds:
        c.mic_offset_m = rng.uniform(-3e-3, 3e-3, c.mic_offset_m.shape)
    if "room ±2 %" in kinds:
        c.room_scale = rng.uniform(-0.02, 0.02, c.room_scale.shape)
    if AIR in kinds:
        c.sound_speed_scale = np.array([SOUND_SPEED_30C_SCALE])
    return c


def recorded_windows(
    truth: Calibration,
    base: Scene,
    poses: torch.Tensor,
    phases: torch.Tensor,
    snr_db: float,
    generator: torch.Generator,
) -> tuple[torch.Tensor, torch.Tensor]:
    """What the drone records at poses (B, 3) — (B, 4) = (x, y, z, yaw) in a 3-D room — in the
    truth's world with commanded phases (R, N):
    (signals (B, M, T) through the microphones' complex gains with sensor noise, the phases (B, R, N)
    its encoders report — the realized ones less the truth's shaft phase constants)."""
    from rotorloc.models.harness import simulate_windows
    from rotorloc.sim.noise import add_sensor_noise

    n = base.period_samples
    st = truth.scene_for(base).tensors(torch.float64)
    clean, real = simulate_windows(st, poses[:, :-1], poses[:, -1], phases, math.inf, math.inf, generator)
    x = torch.fft.rfft(clean[..., :n], dim=-1) * torch.as_tensor(truth.mic_gains())[:, None]
    sig = torch.fft.irfft(x, n=n, dim=-1)
    sig = add_sensor_noise(torch.cat([sig, sig[..., : clean.shape[-1] - n]], -1), snr_db, generator)
    return sig, real - torch.as_tensor(truth.rotor_phase_rad)[:, None]
