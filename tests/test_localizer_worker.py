"""The companion's estimator worker and localizer task: what makes a fix a fix, and which
rejected windows are faults."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from rotorloc.companion.estimator_worker import body_reach_m, run_window
from rotorloc.companion.windows import AudioFault, WindowRejected, check_audio
from rotorloc.models.harness import simulate_windows
from rotorloc.models.physics.ml_estimator import MaximumLikelihoodLocalizer, MLConfig
from rotorloc.models.physics.spectral_model import SpectralConfig
from rotorloc.sim.geometry import Drone, MicArray
from rotorloc.sim.presets import preset
from rotorloc.sim.scene import Scene

ARM_M, BLADE_M, RING_M = 0.125, 0.0635, 0.2  # a 250-class quad: 5-inch blades, mics on a 0.2 m ring
CORNERS = ((-ARM_M, ARM_M), (-ARM_M, -ARM_M), (ARM_M, ARM_M), (ARM_M, -ARM_M))
SMALL = Scene(drone=Drone(rotor_centres_m=CORNERS, rotor_radius_m=BLADE_M), mics=MicArray.ring(8, RING_M))


def test_the_body_reaches_its_farthest_microphone_or_rotor_tip():
    assert body_reach_m(Scene()) == pytest.approx(0.9144, abs=1e-12)  # the reference: its mic ring
    tips = math.hypot(ARM_M, ARM_M) + BLADE_M  # 0.240 m: past the 0.2 m ring
    assert body_reach_m(SMALL) == pytest.approx(tips, abs=1e-12)


def test_a_correct_fix_0_7_m_from_a_wall_is_kept_for_a_small_airframe():
    """A fix 0.7 m from the x = 0 wall of a body that reaches 0.24 m: the body is well inside the
    room, and the worker used to refuse it with the reference airframe's 0.9144 m margin."""
    est = MaximumLikelihoodLocalizer(
        SMALL, MLConfig(search_margin_m=0.3, grid_margin_m=0.5, spectral=SpectralConfig(tabulated=False))
    )
    truth, az = torch.tensor([[0.7, 2.6]]), torch.tensor([0.8])
    ph = torch.as_tensor(preset("constant").phase_samples(SMALL.period_samples), dtype=torch.float32)
    st32 = SMALL.tensors(torch.float32, tabulated=False)
    sig, real = simulate_windows(st32, truth, az, ph, math.inf, math.inf, torch.Generator().manual_seed(3))
    st = SMALL.tensors(torch.float64, tabulated=False)
    pos, ok, _, why, cov = run_window(est, st, sig[0].numpy(), real[0].numpy(), float(az[0]), truth[0].numpy())
    assert ok and why == "", why
    assert float(np.linalg.norm(pos - truth[0].numpy())) < 1e-3
    assert cov.shape == (2, 2) and np.all(np.linalg.eigvalsh(cov) > 0)  # for the aggregation


def test_nan_audio_is_a_fault_and_silence_only_a_rejected_window():
    with pytest.raises(AudioFault, match="NaN"):
        check_audio(np.array([[0.1, np.nan]]))
    with pytest.raises(WindowRejected, match="zeros") as silent:
        check_audio(np.zeros((2, 3)))
    assert not isinstance(silent.value, AudioFault)


def test_a_fix_in_a_3d_room_keeps_the_body_clear_of_walls_floor_and_ceiling():
    from rotorloc.companion.estimator_worker import fix_inside
    from rotorloc.sim.config import load_scene

    room3d = load_scene("room3d-5x5x3")  # 5 × 5 × 3 m; microphones 0.1 m below the rotor plane
    assert fix_inside(room3d, np.array([2.5, 2.5, 1.5]))
    assert fix_inside(room3d, np.array([2.5, 2.5]))  # a 2-D estimator's fix: the walls only
    assert not fix_inside(room3d, np.array([0.8, 2.5, 1.5]))  # the 0.9144 m ring through the wall
    assert not fix_inside(room3d, np.array([2.5, 2.5, 0.08]))  # the microphones through the floor
    assert fix_inside(room3d, np.array([2.5, 2.5, 0.12]))
    assert not fix_inside(room3d, np.array([2.5, np.nan, 1.5]))


def test_the_worker_process_says_when_it_has_loaded_and_warmed_up():
    """`wait_ready` is False while the worker still loads (the demo waits before its clock runs),
    True once its estimator is loaded and warmed up; then it reports that it can track, and
    builds the alignment measurement's tables as its next job."""
    import asyncio

    from rotorloc.companion.estimator_worker import ProcessEstimator, WorkerSpec

    worker = ProcessEstimator(WorkerSpec("physics", "reference"))
    try:
        assert not asyncio.run(worker.wait_ready(0.01)) and not worker.can_track
        assert asyncio.run(worker.wait_ready(300.0)) and worker.can_track
        assert worker.alignment_warmed.result(timeout=120.0) is None  # its next job, without error
    finally:
        worker.close()
