"""Online drift tracking (models/physics/drift.py): a shaft phase constant that wanders (an angle
integrated from rpm) and a microphone gain that creeps are followed from the windows placed,
within the tracker's own error bars; and the bound says what tracking costs."""

from __future__ import annotations

import math

import numpy as np
import torch
from rotorloc.models.physics.calibration import Calibration
from rotorloc.models.physics.drift import DriftConfig, DriftTracker, steady_state_bound
from rotorloc.models.physics.field_truth import recorded_windows
from rotorloc.sim.config import load_scene
from rotorloc.sim.presets import preset

BASE = load_scene("reference")
PHASES = preset("slow_sine").phase_samples(BASE.period_samples).double()


def test_the_tracker_follows_a_wandering_shaft_phase_and_a_creeping_gain():
    cfg = DriftConfig()
    per_window = cfg.rotor_phase_rad_per_sqrt_s * math.sqrt(BASE.period_s)  # the random walk's step
    truth, tracker = Calibration.nominal(BASE), DriftTracker(BASE, Calibration.nominal(BASE), cfg)
    gen, rng = torch.Generator().manual_seed(3), np.random.default_rng(3)
    for _ in range(8):
        truth.rotor_phase_rad = truth.rotor_phase_rad + np.array([0.0, 2 * per_window, -per_window, 0.0])
        truth.mic_gain_db = truth.mic_gain_db + np.r_[0.0, 0.004, np.zeros(6)]
        pose = torch.tensor([[*rng.uniform(1.5, 3.5, 2), rng.uniform(0, 2 * math.pi)]], dtype=torch.float64)
        sig, reported = recorded_windows(truth, BASE, pose, PHASES, 30.0, gen)
        tracker.update(sig, reported, pose)
    got = tracker.calibration
    frozen_deg = np.degrees(np.abs(truth.rotor_phase_rad)).max()  # 8 windows of 2 steps: ≈ 3.3°
    err_deg = np.degrees(np.abs(got.rotor_phase_rad - truth.rotor_phase_rad))
    assert frozen_deg > 3.0 and err_deg.max() < 0.1 * frozen_deg, (err_deg, frozen_deg)
    std = tracker.std()
    assert np.all(np.abs(got.rotor_phase_rad - truth.rotor_phase_rad) < 4 * std["rotor_phase"])
    assert abs(got.mic_gain_db[1] - truth.mic_gain_db[1]) < 0.02  # it crept 0.032 dB


def test_tracking_costs_less_than_refitting_every_window():
    poses = torch.tensor([[2.0, 3.0, 0.3], [3.4, 1.7, 2.1], [2.5, 2.5, 4.0]], dtype=torch.float64)
    b = steady_state_bound(BASE, poses, PHASES, 30.0)
    assert b["known_m"] < b["tracked_m"] < b["free_m"]
    assert b["tracked_m"] < 1.25 * b["known_m"], b


def test_float32_phases_do_not_widen_the_trackers_model():
    # the companion's phases are float32: their rounding must not run the band to its cap (257
    # terms where slow_sine needs ≈ 20), and what the window says about ν is the float64 phases'
    # (up to σ̂², read from the bins above each support: a scalar)
    truth, pose = Calibration.nominal(BASE), torch.tensor([[2.2, 2.9, 0.7]], dtype=torch.float64)
    sig, reported = recorded_windows(truth, BASE, pose, PHASES, 30.0, torch.Generator().manual_seed(5))
    tracker = DriftTracker(BASE, truth)
    b64, b32 = (tracker.blocks(sig, reported.to(d), pose) for d in (torch.float64, torch.float32))
    assert b32[0][1].shape[0] <= b64[0][1].shape[0], (b32[0][1].shape, b64[0][1].shape)  # rows: 2 M U
    i64, i32 = (tracker.information(sig, None, pose, b)[0] for b in (b64, b32))
    noise_ratio = float((i32 * i64).sum() / (i64 * i64).sum())
    assert abs(noise_ratio - 1) < 0.05, noise_ratio
    assert float((i32 - noise_ratio * i64).abs().max() / i64.abs().max()) < 1e-4
