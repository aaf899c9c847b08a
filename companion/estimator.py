"""The configured localizer, behind `models.harness.Estimator`.

Built through the estimator registry `models.estimators` (`ml`, `mmse`, `neural`, `demod-net`;
`physics` is `ml`); `checkpoint` is passed to those that load one. An estimator that cannot be
built raises `EstimatorLoadError` — the daemon refuses to start.

With a calibration file (`localizer.calibration`, `rotorloc calibrate`'s JSON) the estimator is the
calibrated one (`models.physics.calibration.CalibratedEstimator`: each window corrected, the
calibrated scene); with `localizer.drift_tracking` (the default) also its drift tracked in flight
(`models.physics.drift_estimator`). On by default because the calibration's constants do not
stay put: a shaft phase integrated from rpm wanders (≈ 0.5°/√s assumed, `DriftConfig`; 0.3° of
encoder error already refuses every window), and a 0.5 dB gain ramp with a shaft phase
walk left 67 % of windows published at 16 cm where tracking published 100 %
(benchmarks/RESULTS.md, bench_drift). Tracking is the physics localizer's, in a 2-D room; elsewhere
the calibration is applied as fitted, and the log says so.
"""

from __future__ import annotations

import logging
from typing import Any

from rotorloc.sim.scene import Scene

log = logging.getLogger("rotorloc.estimator")


class EstimatorLoadError(RuntimeError):
    """The configured estimator cannot be built; the message says which and why."""


def load_estimator(
    name: str,
    scene: Scene,
    checkpoint: str | None = None,
    calibration: str | None = None,
    drift_tracking: bool = False,
) -> Any:
    from rotorloc.models.estimators import ESTIMATORS, build_estimator

    key = "ml" if name == "physics" else name
    if key not in ESTIMATORS:
        known = ", ".join(["physics", *sorted(ESTIMATORS)])
        raise EstimatorLoadError(f"localizer.estimator {name!r} is unknown (known: {known})")

    def factory(sc: Scene) -> Any:
        return build_estimator(key, sc, {"checkpoint": checkpoint} if checkpoint else {})

    try:
        if calibration is None:
            return factory(scene)
        return calibrated(factory, scene, calibration, drift_tracking)
    except (OSError, ValueError, KeyError, RuntimeError, TypeError) as exc:
        where = f" from {checkpoint}" if checkpoint else ""
        where += f" with calibration {calibration}" if calibration else ""
        raise EstimatorLoadError(f"localizer.estimator {name!r}{where} failed to load: {exc}") from exc


def calibrated(factory: Any, scene: Scene, path: str, drift_tracking: bool) -> Any:
    """The calibrated estimator of `path` (a `CalibrationError` names what is wrong), drift-tracked
    where asked and possible."""
    from rotorloc.models.physics.calibration import CalibratedEstimator, Calibration
    from rotorloc.models.physics.drift_estimator import DriftTrackingEstimator

    cal = Calibration.load(path, scene)
    if drift_tracking:
        try:
            return DriftTrackingEstimator(factory, scene, cal)
        except ValueError as exc:  # a 3-D room, an estimator that does not fit a pose
            log.warning("localizer.drift_tracking off: %s; the calibration is applied as fitted", exc)
    return CalibratedEstimator(factory, scene, cal)
