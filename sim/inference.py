"""Caches that outlive an inference-mode call.

`torch.inference_mode` runs a non-differentiable computation with less per-operation work than
`torch.no_grad` (no version counters, no view tracking: the ML fit's many small forward calls,
`models.physics.ml_estimator.MaximumLikelihoodLocalizer.fit`, run 8 % faster in it; benchmarks/RESULTS.md).
A tensor created there is an inference tensor: autograd may never save it for a backward pass,
and it may not be modified in place outside inference mode. So whatever a scene or a module caches
for later calls (tables, the direct path, index patterns) is built with inference mode off, by a
function under `builds_cache`: the same cached tensors whichever call filled them first.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import TypeVar

import torch

F = TypeVar("F", bound=Callable)


def builds_cache(f: F) -> F:
    """f, run with inference mode off when called in it (its results are normal tensors)."""

    @functools.wraps(f)
    def normal(*args, **kwargs):
        if not torch.is_inference_mode_enabled():
            return f(*args, **kwargs)
        with torch.inference_mode(False):
            return f(*args, **kwargs)

    return normal  # type: ignore[return-value]
