"""Where the ML fit's Levenberg–Marquardt runs start, and when it starts again.

The cost is multi-modal on a scale of ≈ λ_min/2 (`ml_estimator`), so the fit starts from the
lowest distinct minima of a coarse grid. Near a wall it also has ridges no local step
crosses: the equivalent sources reach 0.995 m from the body centre, and within ≈ 0.955 m of
a wall the image of a source passes through a microphone where their body-frame offsets
mirror — a 1/d ridge parallel to the wall. The restart policies, applied in this order
after the first fit (`apply_restart_policies`):

0. in a 3-D room every fit is refitted from the lowest minima of its cost along z at its
   (x, y) (`height_starts`): the floor and ceiling images make the cost repeat along z, and a
   neighbouring height's basin can pass the χ² test;
1. a fit that ended near a wall is refitted from both sides of those ridges (accepted or
   not: a fit stuck behind a ridge can pass the χ² test at low SNR);
2. a refused window is refitted from the next grid minima (`retry_starts`);
3. a window still refused is refitted beside every wall (the truth may lie past the ridge of
   a wall the fit never came near: the coarse grid keeps `grid_margin_m` from the walls).

Each refit keeps a window's lower cost.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, NamedTuple

import torch
from rotorloc.models.physics.grid_model import grid_model
from rotorloc.models.physics.lm_solver import FitStatus
from rotorloc.sim.room import Room

if TYPE_CHECKING:
    from rotorloc.models.physics.ml_estimator import FitResult, MaximumLikelihoodLocalizer, PreparedWindows

GRID_EDGE_TOL_M = 1e-6  # a grid point on the grid margin's line is inside it
NEAR_WALL_EXTRA_M = 0.02  # policy 1 refits fits ending within the farthest wall restart + this


class Recording(NamedTuple):
    """The windows as `MaximumLikelihoodLocalizer.fit` got them (what a refit needs)."""

    signals: torch.Tensor  # (B, M, T)
    phases: torch.Tensor  # (B, R, N) or (R, N)
    azimuth_rad: torch.Tensor  # (B,)
    height_prior_m: torch.Tensor | None = None  # (B,) the FC's height (`fit(height_prior_m=)`)
    height_prior_std_m: torch.Tensor | None = None  # (B,) its σ (`fit(height_prior_std_m=)`)
    prepared: PreparedWindows | None = None  # the windows' `loc.prepare` (a refit does not redo it)


def inside_walls(room: Room, points: torch.Tensor, margin_m: float) -> torch.Tensor:
    """(…,) bool: points (…, 2) or (…, 3) lie at least `margin_m` inside every wall (floor and
    ceiling not considered: a 3-D room's heights are the caller's)."""
    if not room.is_3d:
        return room.contains(points, margin_m=margin_m)
    if points.shape[-1] == 2:
        mid = torch.full_like(points[..., :1], (room.floor_m + room.ceiling_m) / 2)
        points = torch.cat([points, mid], -1)
    return room.contains(points, margin_m=margin_m, vertical_margin_m=-math.inf)


def height_levels(room: Room, margin_m: float, spacing_m: float, dtype: torch.dtype, device=None) -> torch.Tensor:
    """Evenly spaced heights ≤ `spacing_m` apart from `margin_m` above the floor to as far below the ceiling (≥ 2)."""
    lo, hi = room.floor_m + margin_m, room.ceiling_m - margin_m
    if hi < lo:
        raise ValueError(f"room {room.name!r}: no height {margin_m} m from both floor and ceiling")
    return torch.linspace(lo, hi, max(math.ceil((hi - lo) / spacing_m) + 1, 2), dtype=dtype, device=device)


def margin_box(room: Room, margin_m: float, dtype: torch.dtype, device=None) -> tuple[torch.Tensor, torch.Tensor]:
    """(lo, hi) (2,) of the room's bounding box shrunk by `margin_m`."""
    v = torch.tensor(room.vertices_m, dtype=dtype, device=device)
    return v.min(0).values + margin_m, v.max(0).values - margin_m


def grid_lines(
    room: Room, margin_m: float, spacing_m: float, dtype: torch.dtype, device=None
) -> tuple[torch.Tensor, torch.Tensor]:
    """(xs, ys): evenly spaced lines ≤ `spacing_m` apart over the box `margin_m` inside the room (≥ 2 each)."""
    lo, hi = margin_box(room, margin_m, dtype, device)
    n = torch.clamp(torch.ceil((hi - lo) / spacing_m).long() + 1, min=2)
    return (
        torch.linspace(float(lo[0]), float(hi[0]), int(n[0]), dtype=dtype, device=device),
        torch.linspace(float(lo[1]), float(hi[1]), int(n[1]), dtype=dtype, device=device),
    )


def grid_points(xs: torch.Tensor, ys: torch.Tensor) -> torch.Tensor:
    """The points (n_x · n_y, 2) of xs × ys, flattened as `meshgrid(…, indexing="ij")`."""
    gx, gy = torch.meshgrid(xs, ys, indexing="ij")
    return torch.stack([gx.reshape(-1), gy.reshape(-1)], -1)


def coarse_grid(
    room: Room,
    margin_m: float,
    spacing_m: float,
    dtype: torch.dtype,
    heights_m: torch.Tensor | None = None,
    device=None,
) -> torch.Tensor:
    """The coarse grid's points (G, 2) at least `margin_m` inside the walls; with `heights_m` (Z,),
    (G·Z, 3): the plan's points at each height."""
    pts = grid_points(*grid_lines(room, margin_m, spacing_m, dtype, device))
    pts = pts[inside_walls(room, pts, margin_m - GRID_EDGE_TOL_M)]
    if not len(pts):
        raise ValueError(f"no feasible coarse-grid point in room {room.name!r} at grid margin {margin_m} m")
    if heights_m is None:
        return pts
    z = heights_m.to(dtype)
    return torch.cat([pts.repeat_interleave(len(z), 0), z.repeat(len(pts))[:, None]], -1)


def plan_at_heights(plan: torch.Tensor, heights_m: torch.Tensor) -> torch.Tensor:
    """(B, G·Z, 3): the plan's points (G, 2) at each window's heights (B, Z) (a height prior's grid)."""
    b, g, nz = heights_m.shape[0], plan.shape[0], heights_m.shape[1]
    xy = plan[None, :, None].expand(b, g, nz, 2)
    return torch.cat([xy, heights_m[:, None, :, None].expand(b, g, nz, 1)], -1).reshape(b, g * nz, 3)


def outside_grid_margin(room: Room, grid: torch.Tensor, margin_m: float) -> torch.Tensor:
    """(G,) bool: the grid points a coarse grid at `margin_m` leaves out."""
    return ~inside_walls(room, grid, margin_m - GRID_EDGE_TOL_M)


def distinct_starts(grid: torch.Tensor, cost: torch.Tensor, k: int, separation_m: float) -> torch.Tensor:
    """The k lowest-cost points (B, k, P) of grid (B, G, P), each ≥ `separation_m` from those before.

    Where fewer distinct points exist the last one is repeated (a duplicate start ends
    where its twin does)."""
    cost = cost.clone()
    starts = []
    for _ in range(k):
        j = cost.argmin(1)  # (B,)
        p = grid[torch.arange(grid.shape[0], device=grid.device), j]  # (B, 2)
        if starts:
            p = torch.where(torch.isinf(cost.min(1).values)[:, None], starts[-1], p)
        starts.append(p)
        near = (grid - p[:, None]).norm(dim=-1) < separation_m
        cost = torch.where(near, torch.inf, cost)
    return torch.stack(starts, 1).clone()


def wall_restarts(
    room: Room, xy: torch.Tensor, distances_m: tuple[float, ...], every_wall: bool = False
) -> torch.Tensor:
    """Starts (B, K, P) at wall distances `distances_m` along the nearest wall's normal from xy (B, P)
    (`every_wall`: along each wall's, (B, W·K, P)); P = 3: the height stays."""
    walls = room.walls()
    a = torch.tensor([w[0] for w in walls], dtype=xy.dtype, device=xy.device)  # (W, 2)
    n = torch.tensor([w[2] for w in walls], dtype=xy.dtype, device=xy.device)  # (W, 2) outward
    if xy.shape[-1] == 3:  # vertical walls: normals in the plan
        a, n = (torch.cat([v, torch.zeros_like(v[:, :1])], -1) for v in (a, n))
    dist_in = -((xy[:, None, :] - a) * n).sum(-1)  # (B, W)
    d = torch.tensor(distances_m, dtype=xy.dtype, device=xy.device)  # (K,)
    if every_wall:
        shift = (dist_in[..., None] - d)[..., None] * n[None, :, None, :]  # (B, W, K, 2)
        return (xy[:, None, None, :] + shift).reshape(xy.shape[0], -1, 2)
    j = dist_in.argmin(1)
    shift = (dist_in.gather(1, j[:, None]) - d[None, :])[..., None] * n[j][:, None, :]  # (B, K, 2)
    return xy[:, None, :] + shift


def keep_better(
    loc: MaximumLikelihoodLocalizer, r: FitResult, redo: torch.Tensor, rec: Recording, starts: torch.Tensor
) -> FitResult:
    """Refit windows `redo` from `starts` (len(redo), K, P); keep each window's lower cost (r is updated)."""
    b = rec.signals.shape[0]
    ph = rec.phases.expand(b, *rec.phases.shape[-2:])[redo]
    beta = None if r.bin_weight is None else r.bin_weight[redo]  # the same β_u: comparable costs
    prior = None if rec.height_prior_m is None else rec.height_prior_m[redo]
    std = None if rec.height_prior_std_m is None else rec.height_prior_std_m[redo]
    prepared = None if rec.prepared is None else rec.prepared.select(redo)
    again = loc.fit(rec.signals[redo], ph, rec.azimuth_rad.reshape(-1)[redo], starts, beta, prior, std, prepared)
    better = _score(loc, again, rec, redo) < _score(loc, r, rec, redo, rows=redo)
    idx = redo[better]
    for name in ("position_m", "covariance_m2", "status", "cost", "noise_var", "iterations", "residual_ratio", "model"):
        getattr(r, name)[idx] = getattr(again, name)[better].to(getattr(r, name).dtype)
    r.evaluations += again.evaluations * len(redo) / b
    return r


def height_starts(loc: MaximumLikelihoodLocalizer, r: FitResult, rec: Recording) -> torch.Tensor:
    """Starts (B, K, 3): the K = `height_restarts` lowest minima of C along z at each fit's (x, y),
    `height_line_m` apart over the allowed heights, away from the fit's own height."""
    cfg = loc.cfg
    lo, hi = loc._box()
    zs = torch.arange(float(lo[2]), float(hi[2]) + 1e-9, cfg.height_line_m, dtype=lo.dtype, device=lo.device)
    line = r.position_m[:, None, :].repeat(1, len(zs), 1)  # (B, Z, 3)
    line[..., 2] = zs
    w = loc.prepare(rec.signals, rec.phases, rec.azimuth_rad) if rec.prepared is None else rec.prepared
    w = w._replace(bin_weight=r.bin_weight)
    # the paths that keep their length along the line once, the floor's and ceiling's along it
    grouped = grid_model(loc, w, r.position_m[:, None, :2], line[..., 2])
    if grouped is None:
        s = loc._synth(line, w.azimuth_rad, w.modulation, w.support)
        r.evaluations += len(zs)
    else:
        s = grouped[0][:, 0]  # (B, Z, M, U)
        r.evaluations += grouped[1]
    cost = loc._cost(w.spectrum, s, w.weights())
    cost = torch.where((line[..., 2] - r.position_m[:, None, 2]).abs() < cfg.height_basin_m, torch.inf, cost)
    return distinct_starts(line, cost, cfg.height_restarts, 2 * cfg.height_basin_m)


def _score(
    loc: MaximumLikelihoodLocalizer, r: FitResult, rec: Recording, redo: torch.Tensor, rows: torch.Tensor | None = None
) -> torch.Tensor:
    """What picks between two fits of windows `redo`: the cost, plus with a height prior its
    penalty (as `_refine` picks among starts), so a restart cannot undo the prior's basin."""
    sel = slice(None) if rows is None else rows
    score = r.cost[sel] / r.noise_var[sel]
    if rec.height_prior_m is not None and r.position_m.shape[-1] == 3:
        dz = r.position_m[sel, 2] - rec.height_prior_m[redo].to(r.position_m.dtype)
        std = loc.cfg.prior_height_std_m if rec.height_prior_std_m is None else rec.height_prior_std_m[redo]
        score = score + (dz / std) ** 2
    return score


def _refused(r: FitResult) -> torch.Tensor:
    return torch.nonzero(r.status != int(FitStatus.CONVERGED))[:, 0]


def apply_restart_policies(
    loc: MaximumLikelihoodLocalizer, r: FitResult, rec: Recording, grid: torch.Tensor, grid_cost: torch.Tensor
) -> FitResult:
    """The three policies of the module docstring, as `loc.cfg` enables them, on the first fit r
    from the coarse grid (B, G, 2) with costs (B, G)."""
    cfg, room = loc.cfg, loc.scene.room
    # 0: the other heights' basins at the fit's (x, y) (with a height prior, compared as `_score` says)
    if room.is_3d and cfg.height_restarts:
        r = keep_better(loc, r, torch.arange(len(r.position_m), device=grid.device), rec, height_starts(loc, r, rec))
    if cfg.wall_restart_m:  # 1: ended near a wall
        near = ~inside_walls(room, r.position_m, max(cfg.wall_restart_m) + NEAR_WALL_EXTRA_M)
        redo = torch.nonzero(near)[:, 0]
        if len(redo):
            r = keep_better(loc, r, redo, rec, wall_restarts(room, r.position_m[redo], cfg.wall_restart_m))
    if cfg.retry_starts > cfg.n_starts:  # 2: refused, the next grid minima
        redo = _refused(r)
        if len(redo):
            more = distinct_starts(grid[redo], grid_cost[redo], cfg.retry_starts, cfg.start_separation_m)
            r = keep_better(loc, r, redo, rec, more[:, cfg.n_starts :])
    if cfg.wall_restart_m:  # 3: still refused, beside every wall
        redo = _refused(r)
        if len(redo):
            starts = wall_restarts(room, r.position_m[redo], cfg.wall_restart_m, every_wall=True)
            r = keep_better(loc, r, redo, rec, starts)
    return r
