"""The companion's drift tracking (models/physics/drift_estimator.py, companion/estimator.py): a
calibrated airframe whose gains ramp and whose shaft phase constants wander after the calibration
is localized near the matched model's RMS with tracking, and refused or biased without; a diverged
tracker returns to the calibration; the configuration loads the tracked estimator."""

from __future__ import annotations

import dataclasses
import json
import logging
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from rotorloc.companion.config import config_from_dict
from rotorloc.companion.estimator import EstimatorLoadError, load_estimator
from rotorloc.models.estimators import build_estimator
from rotorloc.models.physics.calibration import CalibratedEstimator
from rotorloc.models.physics.drift_estimator import DriftTrackingEstimator
from rotorloc.models.physics.field_truth import drawn_tolerances

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import bench_drift  # noqa: E402

BASE = bench_drift.BASE


def _ml(scene):
    return build_estimator("ml", scene)


@pytest.mark.slow
def test_tracking_publishes_a_drifting_airframe_near_the_matched_rms():
    # 16 windows (5.5 s): microphones 2 and 5 ramp ±0.5 dB, the shaft phases walk 0.5°/√s (≈ 1.2° by the end)
    torch.set_num_threads(1)
    out = bench_drift.run(16, 0.5, 0.5, 30.0, seed=0)
    static, tracked, matched = out["static"], out["tracked"], out["matched"]
    assert matched["published"] == 1.0, out
    assert tracked["published"] >= 0.9, out
    assert tracked["rms_cm"] <= 1.5 * matched["rms_cm"], out
    assert 0.5 < tracked["nees"] / 2 < 2.0, out  # its covariance (the tracker's uncertainty in it) honest
    # without tracking the same windows are refused or biased
    assert static["published"] <= 0.8 or static["rms_cm"] > 2 * matched["rms_cm"], out
    assert out["tracker"]["rotor_phase_error_deg"] < 0.25 * out["tracker"]["rotor_phase_wander_deg"], out
    assert out["tracker"]["resets"] == 0


def test_a_diverged_tracker_is_reset_to_the_calibration(caplog):
    # a Kalman filter diverges by being confident and wrong: 3 dB off on microphone 1 (past
    # DriftLimits.mic_gain_db, 2 dB) with a covariance that no window can move
    cal = drawn_tolerances(BASE, np.random.default_rng(1))
    sig, rep, poses = bench_drift.flight([cal], 30.0, seed=1)
    est = DriftTrackingEstimator(_ml, BASE, cal)
    est.tracker.calibration = dataclasses.replace(cal, mic_gain_db=cal.mic_gain_db + np.r_[0.0, 3.0, np.zeros(6)])
    est.tracker.cov, est.tracker.q = est.tracker.cov * 1e-12, est.tracker.q * 0
    with caplog.at_level(logging.WARNING, logger="rotorloc.drift"):
        r = est.fit(sig.float(), rep.float(), poses[:, 2].float(), initial_m=poses[:, None, :2].float())
    assert est.state.resets == 1 and "gain moved 3.00 dB" in est.state.last_reset, est.state
    assert any("reset to the calibration" in m for m in caplog.messages)
    np.testing.assert_allclose(est.tracker.calibration.mic_gain_db, cal.mic_gain_db)
    np.testing.assert_allclose(est.inner.cal.mic_gain_db, cal.mic_gain_db)
    assert torch.isfinite(r.position_m).all()


def test_the_configured_calibration_loads_the_tracked_estimator(tmp_path):
    path = drawn_tolerances(BASE, np.random.default_rng(2)).save(tmp_path / "cal.json")
    tracked = load_estimator("physics", BASE, None, str(path), True)
    assert isinstance(tracked, DriftTrackingEstimator) and tracked.name == "ml+calibration+drift"
    assert isinstance(load_estimator("physics", BASE, None, str(path), False), CalibratedEstimator)
    data = json.loads(path.read_text())
    data["mic_gain_db"] = data["mic_gain_db"][:3]
    (tmp_path / "bad.json").write_text(json.dumps(data))
    with pytest.raises(EstimatorLoadError, match=r"bad\.json: mic_gain_db has shape"):
        load_estimator("physics", BASE, None, str(tmp_path / "bad.json"), True)
    cfg = config_from_dict(
        {"link": {"url": "udpout://127.0.0.1:1"}, "localizer": {"calibration": "cal.json"}}, tmp_path
    )
    assert cfg.localizer.calibration == str(tmp_path / "cal.json") and cfg.localizer.drift_tracking


def test_the_warm_up_teaches_the_tracker_nothing():
    from rotorloc.companion.estimator_worker import warm_up

    cal = drawn_tolerances(BASE, np.random.default_rng(3))
    est = DriftTrackingEstimator(_ml, BASE, cal)
    warm_up(est, BASE)  # synthesized nominal-model windows: not this airframe's
    assert est.state.updates == 0
    np.testing.assert_allclose(est.tracker.calibration.mic_gain_db, cal.mic_gain_db)
