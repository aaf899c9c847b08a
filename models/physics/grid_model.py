"""The forward model on a grid of plan points × heights, each image only where it changes.

At a fixed yaw an image path depends on the position's coordinates through (Mᵀ − I) θ alone
(`SpectralModel.image_axes`): in a box an image off the x walls only on x, one off the floor or
the ceiling only on z, a translation (two parallel surfaces) and the direct path on nothing. So
on the coarse grid (5 × 5 plan points at the height prior) the 24 images of a 3-D shoebox at
order 2 cost 40 + 30 + 100 image evaluations in three forward calls instead of 600 in one
(the x walls' with the floor's and ceiling's, the y walls', the vertical corners'; the direct
path and the translations are the window's `PreparedWindows.fixed`), and on the height line
(one plan point, 24 heights) 8 + 10·24 instead of 24·24: the same S (float32 rounding apart:
`tests/test_ml_3d_search_paths.py`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch

if TYPE_CHECKING:
    from rotorloc.models.physics.ml_estimator import MaximumLikelihoodLocalizer, PreparedWindows

Z_AXIS = 2  # the position's height coordinate
CALL_COST_IMAGE_POSES = 45  # one forward call's fixed cost ≈ this many (image, pose) evaluations (2-core VM:
# ≈ 1.5 ms a call against ≈ 0.033 ms per image and pose: `bench_run_window.py --per-call`, benchmarks/RESULTS.md)


def _representatives(plan: torch.Tensor, axes: tuple[int, ...]) -> tuple[torch.Tensor, torch.Tensor]:
    """(rep (n,), inv (G,)): plan points (B, G, 2) whose coordinates `axes` take each distinct value
    (window 0's pattern, where every window shares it; else all points), and each point's one."""
    g = plan.shape[1]
    every = torch.arange(g, device=plan.device)
    if not axes:
        return every[:1], torch.zeros_like(every)
    if len(axes) == plan.shape[-1]:
        return every, every
    _, inv = torch.unique(plan[0][:, list(axes)], dim=0, return_inverse=True)
    rep = torch.full((int(inv.max()) + 1,), g, device=plan.device).scatter_reduce(0, inv, every, "amin")
    if not torch.equal(plan[:, rep][:, inv][..., list(axes)], plan[..., list(axes)]):
        return every, every  # the windows' grids differ in pattern: no sharing
    return rep, inv


def grid_model(
    loc: MaximumLikelihoodLocalizer, w: PreparedWindows, plan: torch.Tensor, heights: torch.Tensor
) -> tuple[torch.Tensor, float] | None:
    """(S (B, G, Z, M, U) at the plan points (B, G, 2) × heights (B, Z), its cost in whole poses per
    window), or None where the images do not group (`SpectralModel.image_axes`): evaluate all."""
    groups = loc.model.image_axes()
    if groups is None or loc.dim != 3:
        return None
    b, n_z = heights.shape
    fixed = w.fixed  # D + T (B, 1, M, U) where the fit has them (`SpectralProblem.with_fixed`)
    if fixed is not None:
        groups = {axes: images for axes, images in groups.items() if axes}  # the translations: in it
    # one forward call per set of evaluation points: (the plan points' representatives, along z or not)
    every = torch.arange(plan.shape[1], device=plan.device)
    sets: dict[tuple[tuple[int, ...], bool], tuple[torch.Tensor, torch.Tensor, list[int]]] = {}
    if fixed is None:
        sets[((0,), False)] = (every[:1], torch.zeros_like(every), [])  # the direct path's
    for axes, images in groups.items():
        rep, inv = _representatives(plan, tuple(a for a in axes if a != Z_AXIS))
        key = (tuple(rep.tolist()), Z_AXIS in axes and n_z > 1)
        sets.setdefault(key, (rep, inv, []))[2].extend(images)
    _fold_constant_sets(sets)
    n_img, poses = len(loc.model.st.image_maps) - 1, 0.0
    total = None if fixed is None else fixed[:, :, None].expand(-1, plan.shape[1], n_z, -1, -1)
    for (_, on_z), (rep, inv, images) in sets.items():
        zs = heights if on_z else heights[:, :1]  # (B, Z')
        n, nz = len(rep), zs.shape[1]
        xy = plan[:, rep, None].expand(b, n, nz, 2)
        pts = torch.cat([xy, zs[:, None, :, None].expand(b, n, nz, 1)], -1).reshape(b, n * nz, 3)
        direct = total is None  # the first set's call adds it
        s = loc._synth(pts, w.azimuth_rad, w.modulation, w.support, images=images, direct=direct)
        s = s.reshape(b, n, nz, *s.shape[2:])[:, inv]  # (B, G, Z', M, U)
        s = s if on_z else s.expand(-1, -1, n_z, -1, -1)
        total = s if total is None else total + s
        poses += n * nz * len(images) / n_img
    return total, poses


def _fold_constant_sets(sets: dict) -> None:
    """Move the images of a set with one point, not along z, into the set with the fewest points that
    is not along z either, where that costs fewer image evaluations than a forward call of its own
    (`CALL_COST_IMAGE_POSES`): its paths are the same at every point of the other's."""
    for key in [k for k, (rep, _, _) in sets.items() if len(rep) == 1 and not k[1]]:
        others = [k for k in sets if k != key and not k[1]]
        if not others:
            continue
        target = min(others, key=lambda k: len(sets[k][0]))
        if len(sets[target][0]) * len(sets[key][2]) < CALL_COST_IMAGE_POSES:
            sets[target][2].extend(sets.pop(key)[2])
