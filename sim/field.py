"""Pressure-field pictures: the drone in free space and in the room (paper Fig. 3).

The field at a point x is the same sum as a microphone's (`sim.synthesis.spectrum` with
explicit receivers): p(x, t) = Re Σ_q P_q(x) e^{i 2π q t / T_p}. Points within the outer
source ring of a rotor (0.51 m) are masked as in the paper, where the model has no data.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from pathlib import Path

import numpy as np
import torch
from rotorloc.sim.scene import Scene, SceneTensors
from rotorloc.sim.synthesis import spectrum


def field_spectrum(scene: Scene | SceneTensors, pose: torch.Tensor, points: torch.Tensor, chunk: int = 400):
    """Bin amplitudes (P, Q) at world points (P, 2) for one pose (3,), nominal phases."""
    st = scene if isinstance(scene, SceneTensors) else scene.tensors(torch.float32)
    amps = []
    bins = None
    for i in range(0, points.shape[0], chunk):
        a, bins = spectrum(st, pose[None], None, receivers=points[None, i : i + chunk])
        amps.append(a[0])
    return torch.cat(amps), bins


def pressure_field(scene: Scene, pose, times_s, resolution_m: float = 0.025, extent=None):
    """p on a grid at each time: (T, Ny, Nx), plus (xs, ys) and the mask of unmodelled points."""
    if scene.room.is_3d:
        raise ValueError(
            f"pressure_field draws the 2-D room; {scene.room.name!r} is 3-D (a horizontal slice is not implemented)"
        )
    pose = torch.as_tensor(pose, dtype=torch.float32)
    v = np.array(scene.room.vertices_m)
    (x0, y0), (x1, y1) = (v.min(0), v.max(0)) if extent is None else extent
    xs = np.arange(x0 + resolution_m / 2, x1, resolution_m)
    ys = np.arange(y0 + resolution_m / 2, y1, resolution_m)
    gx, gy = np.meshgrid(xs, ys)
    pts = torch.tensor(np.stack([gx.ravel(), gy.ravel()], -1), dtype=torch.float32)
    st = scene.tensors(torch.float32)
    from rotorloc.sim.propagation import world_points

    _, centres, _ = world_points(st, pose[None])
    outer = float(np.linalg.norm(scene.sources.positions_m, axis=1).max())
    near = (torch.cdist(pts, centres[0]) < outer).any(-1)
    keep = scene.room.contains(pts, margin_m=1e-6) & ~near
    field = np.full((len(times_s), pts.shape[0]), np.nan)
    amp, bins = field_spectrum(st, pose, pts[keep])
    t = torch.as_tensor(times_s, dtype=torch.float32)
    basis = torch.exp(2j * math.pi * bins.float()[:, None] * t[None, :] / scene.period_s)
    field[:, keep.numpy()] = (amp @ basis).real.T.numpy()
    return field.reshape(len(times_s), len(ys), len(xs)), (xs, ys)


def field_command(args: argparse.Namespace) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from rotorloc.sim.config import load_scene
    from rotorloc.sim.room import Room

    scene = load_scene(args.config)
    v = np.array(scene.room.vertices_m)
    cx, cy = v.mean(0)
    pose = (cx if args.x is None else args.x, cy if args.y is None else args.y, math.radians(args.azimuth_deg))
    times_ms = [float(s) for s in args.times_ms.split(",") if s.strip()]
    room_free = Room.rectangle(
        float(np.ptp(v[:, 0])) + 4, float(np.ptp(v[:, 1])) + 4, 0.0, 0, (v[:, 0].min() - 2, v[:, 1].min() - 2)
    )
    free = dataclasses.replace(scene, room=room_free)
    half = 2.5
    ext = ((pose[0] - half, pose[1] - half), (pose[0] + half, pose[1] + half))
    f_free, (fx, fy) = pressure_field(free, pose, [times_ms[0] / 1e3], args.resolution_m, ext)
    f_room, (rx, ry) = pressure_field(scene, pose, [t / 1e3 for t in times_ms], args.resolution_m)
    panels = [("free space", f_free[0], fx, fy, times_ms[0])] + [
        ("room", f_room[i], rx, ry, t) for i, t in enumerate(times_ms)
    ]
    fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 4.4), constrained_layout=True)
    lim = np.nanpercentile(np.abs(f_room), 99)
    for ax, (title, f, xs, ys, t) in zip(np.atleast_1d(axes), panels, strict=True):
        im = ax.imshow(f, origin="lower", extent=(xs[0], xs[-1], ys[0], ys[-1]), cmap="RdBu_r", vmin=-lim, vmax=lim)
        ax.set_title(f"{title}, t = {t:g} ms")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        poly = np.vstack([v, v[:1]])
        ax.plot(poly[:, 0], poly[:, 1], "k-", lw=1)
        ax.set_aspect("equal")
    fig.colorbar(im, ax=axes, shrink=0.8, label="pressure (model units)")
    fig.text(
        0.5,
        0.01,
        "white discs: inside a rotor's source ring, where the point-source model has no data (masked, as in the paper)",
        ha="center",
        fontsize=8,
    )
    fig.suptitle(
        f"rotor pressure field, pose ({pose[0]:.2f} m, {pose[1]:.2f} m, {args.azimuth_deg:g}°), "
        f"γ = {scene.room.reflection[0]:g}, order {scene.room.max_order}"
    )
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    print(f"wrote {out}")
    return 0
