"""The companion's audio alignment measured against a calibrated estimator's own model."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from rotorloc.companion.alignment import ALIGNMENT_DTYPE
from rotorloc.companion.estimator_worker import run_window
from rotorloc.models.estimators import build_estimator
from rotorloc.models.physics.calibration import CalibratedEstimator
from rotorloc.models.physics.field_truth import drawn_tolerances, recorded_windows
from rotorloc.sim.config import load_scene
from rotorloc.sim.presets import preset

BASE = load_scene("reference")
AIRFRAME = ("mic gain ±1 dB", "mic phase ±5°", "encoder ±5°")


@pytest.mark.parametrize("seed", [1, 2])
def test_an_aligned_window_of_a_calibrated_airframe_measures_no_offset(seed):
    """A window recorded in time (no clock error) by an airframe off the model by its build
    tolerances, localized with its exact calibration: the measured offset δ̂ is the clock's, 0
    (measured 0.3–0.5 µs). Measured on the raw window against the nominal model, the encoders'
    offsets — a phase per rotor — came out as a common delay (−193 and +77 µs with these draws,
    beyond the χ² test's ≈ ±50 µs): the 3-D airframe, calibrated to 0.14°, then flew 34 cm off
    with its windows shifted by the alignment, against 3.9 cm once measured on the corrected window."""
    truth = drawn_tolerances(BASE, np.random.default_rng(seed), AIRFRAME)
    gen = torch.Generator().manual_seed(seed)
    ph = preset("slow_sine").phase_samples(BASE.period_samples).double()
    pose = torch.tensor([[2.2, 2.6, 0.4]], dtype=torch.float64)
    sig, reported = recorded_windows(truth, BASE, pose, ph, 40.0, gen)
    est = CalibratedEstimator(lambda sc: build_estimator("ml", sc), BASE, truth)
    st = BASE.tensors(ALIGNMENT_DTYPE)
    window = (sig[0].float().numpy(), reported[0].float().numpy(), 0.4)
    pos, ok, delta, why, _ = run_window(est, st, *window)
    assert ok, why
    assert np.hypot(*(pos[:2] - [2.2, 2.6])) < 0.02
    assert abs(delta) < 5e-6, delta
