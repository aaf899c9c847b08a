"""Multi-measurement aggregation by the geometric median (paper §VII, eq. 10).

ŷ = argmin_y Σ_j w_j ‖y − p_j‖, by Weiszfeld's iteration from the (weighted) mean:
y ← Σ_j (w_j / ‖p_j − y‖) p_j / Σ_j (w_j / ‖p_j − y‖). Batched over leading dimensions,
differentiable (a fixed number of iterations, distances floored at `eps`), so a model can
be trained through it (paper: "training through the aggregation").
"""

from __future__ import annotations

import torch

WEISZFELD_ITERATIONS = 20  # REFERENCE.md: the authors' choice
DISTANCE_FLOOR = 1e-9


def geometric_median(
    points: torch.Tensor,
    weights: torch.Tensor | None = None,
    iterations: int = WEISZFELD_ITERATIONS,
    eps: float = DISTANCE_FLOOR,
) -> torch.Tensor:
    """points (..., J, D), optional weights (..., J) ≥ 0 → (..., D)."""
    if points.dim() < 2:
        raise ValueError(f"points must be (..., J, D), got shape {tuple(points.shape)}")
    if not torch.isfinite(points).all():
        raise ValueError("geometric_median: points contain NaN or inf")
    w = torch.ones(points.shape[:-1], dtype=points.dtype, device=points.device) if weights is None else weights
    if w.shape != points.shape[:-1]:
        raise ValueError(f"weights must have shape {tuple(points.shape[:-1])}, got {tuple(w.shape)}")
    y = (w[..., None] * points).sum(-2) / w.sum(-1, keepdim=True)
    for _ in range(iterations):
        d = torch.linalg.vector_norm(points - y[..., None, :], dim=-1).clamp_min(eps)
        coef = w / d
        y = (coef[..., None] * points).sum(-2) / coef.sum(-1, keepdim=True)
    return y
