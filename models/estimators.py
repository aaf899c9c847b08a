"""Estimator registry for `rotorloc eval`: a name → a factory building it for a scene.

Other packages add theirs with `register_estimator` (e.g. the neural localizer loading a
checkpoint from `options["checkpoint"]`); a factory imports its heavy modules lazily.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from rotorloc.models.harness import Estimator
from rotorloc.sim.scene import Scene

EstimatorFactory = Callable[[Scene, dict[str, Any]], Estimator]


@dataclass(frozen=True)
class EstimatorEntry:
    factory: EstimatorFactory
    description: str


ESTIMATORS: dict[str, EstimatorEntry] = {}


def register_estimator(name: str, factory: EstimatorFactory, description: str) -> None:
    """Add `name`; re-registering a name replaces it (so a module can be reloaded)."""
    ESTIMATORS[name] = EstimatorEntry(factory, description)


def build_estimator(name: str, scene: Scene, options: dict[str, Any] | None = None) -> Estimator:
    """The estimator `name` for a model of `scene` (the scene it *assumes*, not the truth)."""
    if name not in ESTIMATORS:
        raise KeyError(f"unknown estimator {name!r}; registered: {', '.join(sorted(ESTIMATORS))}")
    return ESTIMATORS[name].factory(scene, dict(options or {}))


def _ml(scene: Scene, options: dict[str, Any]) -> Estimator:
    from dataclasses import replace

    from rotorloc.models.physics.ml_estimator import MaximumLikelihoodLocalizer, MLConfig

    return MaximumLikelihoodLocalizer(scene, replace(MLConfig(), **options))


register_estimator("ml", _ml, "maximum likelihood: coarse grid + Levenberg–Marquardt on the forward model")


def _mmse(scene: Scene, options: dict[str, Any]) -> Estimator:
    from dataclasses import replace

    from rotorloc.models.physics.ml_estimator import MLConfig
    from rotorloc.models.physics.posterior_mean import PosteriorConfig, PosteriorMeanLocalizer

    ml = {k[3:]: v for k, v in options.items() if k.startswith("ml_")}  # the ML fit's: ml_KEY=VALUE
    own = {k: v for k, v in options.items() if not k.startswith("ml_")}
    return PosteriorMeanLocalizer(scene, replace(PosteriorConfig(), ml=replace(MLConfig(), **ml), **own))


register_estimator(
    "mmse",
    _mmse,
    "posterior mean under a uniform prior on the ML fit's likelihood, gridded where the fit is broad (low SNR)",
)


def _neural(scene: Scene, options: dict[str, Any]) -> Estimator:
    from rotorloc.models.neural.estimator import NeuralEstimator
    from rotorloc.models.neural.shipped import shipped_dir

    return NeuralEstimator.load(options.get("checkpoint", shipped_dir(scene.room.is_3d)), scene=scene)


register_estimator(
    "neural",
    _neural,
    "the paper's neural localizer (options: checkpoint = run dir; default: shipped small, its 3-D one in a 3-D room)",
)


def _demod_net(scene: Scene, options: dict[str, Any]) -> Estimator:
    from rotorloc.models.physics.demod_net import DemodNetEstimator

    return DemodNetEstimator.load(options.get("checkpoint"), scene)  # default: the shipped one for the room


register_estimator(
    "demod-net",
    _demod_net,
    "small MLP on the rotor-separable (demodulated) features (options: checkpoint = model dir)",
)
