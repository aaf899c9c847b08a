"""The configured localizer, behind `models.harness.Estimator`.

Built through the estimator registry `models.estimators` (`ml`, `mmse`, `neural`, `demod-net`;
`physics` is `ml`); `checkpoint` is passed to those that load one. An estimator that cannot be
built raises `EstimatorLoadError` — the daemon refuses to start. With a calibration file
(`rotorloc calibrate`, `localizer.calibration`) the estimator localizes on the calibrated airframe
and room, and its covariance carries the calibration's own uncertainty
(`models.physics.calibration.CalibratedEstimator`).
"""

from __future__ import annotations

from typing import Any

from rotorloc.sim.scene import Scene


class EstimatorLoadError(RuntimeError):
    """The configured estimator cannot be built; the message says which and why."""


def load_estimator(name: str, scene: Scene, checkpoint: str | None = None) -> Any:
    from rotorloc.models.estimators import ESTIMATORS, build_estimator

    key = "ml" if name == "physics" else name
    if key not in ESTIMATORS:
        known = ", ".join(["physics", *sorted(ESTIMATORS)])
        raise EstimatorLoadError(f"localizer.estimator {name!r} is unknown (known: {known})")
    try:
        return build_estimator(key, scene, {"checkpoint": checkpoint} if checkpoint else {})
    except (OSError, ValueError, KeyError, RuntimeError, TypeError) as exc:
        where = f" from {checkpoint}" if checkpoint else ""
        raise EstimatorLoadError(f"localizer.estimator {name!r}{where} failed to load: {exc}") from exc


def load_calibrated(name: str, scene: Scene, checkpoint: str | None = None, calibration: str | None = None) -> Any:
    """`load_estimator`, on the airframe and room of the calibration file `calibration` (None: nominal)."""
    if calibration is None:
        return load_estimator(name, scene, checkpoint)
    from rotorloc.models.physics.calibration import CalibratedEstimator, Calibration, CalibrationError

    try:
        cal = Calibration.load(calibration, scene)
    except CalibrationError as exc:
        raise EstimatorLoadError(f"localizer.calibration: {exc}") from None
    load_estimator(name, scene, checkpoint)  # the nominal scene's: its errors name the estimator, not the file
    return CalibratedEstimator(lambda sc: load_estimator(name, sc, checkpoint), scene, cal)
