"""The configured localizer, behind `models.harness.Estimator`.

Resolved through the estimator registry `models.estimators` when it exists; otherwise the
known estimators by name: `physics`/`ml` (maximum likelihood on the forward model,
models/physics) and `neural` (a checkpoint directory, default the shipped one). A
checkpoint that cannot be loaded raises `EstimatorLoadError` — the daemon refuses to start.
"""

from __future__ import annotations

import importlib
from typing import Any

from sim.scene import Scene


class EstimatorLoadError(RuntimeError):
    """The configured estimator cannot be built; the message says which and why."""


def load_estimator(name: str, scene: Scene, checkpoint: str | None = None) -> Any:
    try:
        registry = importlib.import_module("models.estimators")
    except ModuleNotFoundError:
        registry = None
    try:
        if registry is not None and hasattr(registry, "load_estimator"):
            return registry.load_estimator(name, scene=scene, checkpoint=checkpoint)
        if name in ("physics", "ml"):
            from models.physics.ml_estimator import MaximumLikelihoodLocalizer

            return MaximumLikelihoodLocalizer(scene)
        if name == "neural":
            from models.neural.estimator import SHIPPED_DIR, NeuralEstimator

            return NeuralEstimator.load(checkpoint or SHIPPED_DIR)
    except (OSError, ValueError, KeyError, RuntimeError) as exc:
        where = f" from {checkpoint}" if checkpoint else ""
        raise EstimatorLoadError(f"localizer.estimator {name!r}{where} failed to load: {exc}") from exc
    raise EstimatorLoadError(f"localizer.estimator {name!r} is unknown (known: physics, ml, neural)")
