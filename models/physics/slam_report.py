"""`rotorloc eval slam`: what the joint room + position fit recovers, as a Markdown table."""

from __future__ import annotations

import math
from pathlib import Path

import torch
from rotorloc.models.harness import simulate_windows
from rotorloc.models.physics.room_slam import ROOM_PARAMS, RoomParams, RoomSlam, scene_from_params
from rotorloc.sim.dataset import modulation_phases
from rotorloc.sim.scene import Scene


def slam_report(truth: RoomParams, windows: int, snr_db: float, modulation: str, seed: int, out: str | Path) -> Path:
    """Simulate `windows` windows in the `truth` room; fit with the nominal room and jointly."""
    scene = Scene()
    true_scene = scene_from_params(scene, truth)
    gen = torch.Generator().manual_seed(seed)
    v = torch.tensor(true_scene.room.vertices_m, dtype=torch.float32)
    lo, hi = v.min(0).values + 1.0, v.max(0).values - 1.0
    pos = lo + (hi - lo) * torch.rand(windows, 2, generator=gen)
    inside = true_scene.room.contains(pos, margin_m=1.0) & Scene().room.contains(pos, margin_m=1.0)
    pos = pos[inside]
    az = 2 * math.pi * torch.rand(len(pos), generator=gen)
    ph = modulation_phases(modulation, scene)
    ph = None if ph is None else ph.float()
    sig, real = simulate_windows(true_scene.tensors(torch.float32), pos, az, ph, snr_db, math.inf, gen)
    fit = RoomSlam(scene).fit(sig, real, az)
    nominal = RoomParams()

    def rms_cm(p: torch.Tensor) -> float:
        return 100 * float((p - pos).norm(dim=-1).pow(2).mean().sqrt())

    lines = [
        f"Command: `rotorloc eval slam --truth {_fmt(truth)} --windows {windows} --snr {snr_db:g} "
        f"--modulation {modulation} --seed {seed}` ({len(pos)} windows inside both rooms).",
        "",
        "| quantity | nominal model | truth | joint estimate | ± (inverse Fisher) |",
        "|---|---|---|---|---|",
    ]
    for k in ROOM_PARAMS:
        lines.append(
            f"| {k} | {getattr(nominal, k):.4f} | {getattr(truth, k):.4f} | "
            f"{getattr(fit.room, k):.4f} | {fit.room_std.get(k, math.nan):.4f} |"
        )
    lines.append(
        f"| position RMS (cm) | {rms_cm(fit.initial_positions_m):.2f} | — | {rms_cm(fit.positions_m):.2f} | — |"
    )
    lines.append(
        f"\nLevenberg–Marquardt: {fit.iterations} iterations, {fit.accepted_steps} steps accepted, "
        f"{'converged' if fit.converged else 'NOT converged'}, χ²/dof {fit.chi2_per_dof:.2f} "
        "(the ± are scaled by √(χ²/dof) where it exceeds 1)."
    )
    path = Path(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")
    return path


def _fmt(p: RoomParams) -> str:
    return ",".join(f"{k}={getattr(p, k):g}" for k in ROOM_PARAMS)


def parse_truth(text: str) -> RoomParams:
    """ "area_factor=1.15,gamma=0.7" → RoomParams (others nominal)."""
    kv = {}
    for item in filter(None, (t.strip() for t in text.split(","))):
        key, sep, value = item.partition("=")
        if not sep or key not in ROOM_PARAMS:
            raise ValueError(f"room parameter {item!r}: expected KEY=VALUE with KEY in {', '.join(ROOM_PARAMS)}")
        kv[key] = float(value)
    return RoomParams(**kv)
