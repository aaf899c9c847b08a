"""Multi-measurement aggregation by the geometric median (paper §VII, eq. 10).

ŷ = argmin_y Σ_j w_j ‖y − p_j‖, by Weiszfeld's iteration from the (weighted) mean:
y ← Σ_j (w_j / ‖p_j − y‖) p_j / Σ_j (w_j / ‖p_j − y‖). Batched over leading dimensions,
differentiable (a fixed number of iterations, distances floored at `eps`), so a model can
be trained through it (paper: "training through the aggregation").

`huber_fuse`: when each estimate comes with a covariance (the ML localizer's), the fix weighs
them by their information and down-weights outliers on their Mahalanobis distance.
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


HUBER_K = 2.5  # Mahalanobis distance beyond which a window's weight falls as k/d (≈ 95 % efficient)
HUBER_ITERATIONS = 20


def huber_fuse(
    points: torch.Tensor,
    covariances: torch.Tensor,
    k: float = HUBER_K,
    iterations: int = HUBER_ITERATIONS,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Information-weighted fusion robust to outliers: (ŷ (…, D), its covariance (…, D, D), weights (…, J)).

    Iteratively reweighted least squares of the Huber loss on each estimate's Mahalanobis distance
    d_j = √((p_j − y)ᵀ Σ_j⁻¹ (p_j − y)), from the geometric median:

        y ← (Σ_j ω_j Σ_j⁻¹)⁻¹ Σ_j ω_j Σ_j⁻¹ p_j,   ω_j = min(1, k / d_j),

    so windows that agree with their covariances are averaged by their information and one
    that lies far outside its own ellipse counts as a point at distance k. Covariance
    (Σ_j ω_j Σ_j⁻¹)⁻¹, inflated by the Birge ratio max(1, Σ_j ω_j d_j² / (D (J − 1))) when the
    windows scatter more than their covariances say. points (…, J, D), covariances (…, J, D, D).
    """
    if covariances.shape != (*points.shape, points.shape[-1]):
        want = (*points.shape, points.shape[-1])
        raise ValueError(f"covariances must have shape {want}, got {tuple(covariances.shape)}")
    info = torch.linalg.inv(covariances)  # (…, J, D, D)
    y = geometric_median(points)
    w = torch.ones(points.shape[:-1], dtype=points.dtype, device=points.device)
    for _ in range(iterations):
        r = points - y[..., None, :]
        d = torch.einsum("...ji,...jik,...jk->...j", r, info, r).clamp_min(0).sqrt()
        w = torch.where(d > k, k / d.clamp_min(DISTANCE_FLOOR), torch.ones_like(d))
        a = (w[..., None, None] * info).sum(-3)
        y = torch.linalg.solve(a, (w[..., None, None] * info @ points[..., None]).sum(-3))[..., 0]
    r = points - y[..., None, :]
    d2 = torch.einsum("...ji,...jik,...jk->...j", r, info, r)
    n, dim = points.shape[-2], points.shape[-1]
    birge = ((w * d2).sum(-1) / (dim * max(n - 1, 1))).clamp_min(1.0) if n > 1 else torch.ones(points.shape[:-2])
    cov = torch.linalg.inv((w[..., None, None] * info).sum(-3)) * birge[..., None, None]
    return y, cov, w
