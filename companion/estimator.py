"""The configured localizer, behind `models.harness.Estimator`.

Built through the estimator registry `models.estimators` (`ml`, `mmse`, `neural`, `demod-net`;
`physics` is `ml`); `checkpoint` is passed to those that load one. An estimator that cannot be
built raises `EstimatorLoadError` — the daemon refuses to start.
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
