"""Maps of the Cramér–Rao bound over the room, one panel per modulation (beside paper Fig. 4)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
from rotorloc.models.harness import grid_positions
from rotorloc.models.physics.crb import BoundMap, bound_map
from rotorloc.sim.config import load_scene
from rotorloc.sim.dataset import modulation_phases


def plot_bound_maps(maps: dict[str, BoundMap], path: Path, title: str) -> Path:
    """One panel per modulation: the per-window RMS bound (cm, RMS over azimuths) per position."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(maps)
    fig, axes = plt.subplots(1, n, figsize=(3.2 * n, 3.2), squeeze=False)
    vmax = max(100 * np.sqrt((m.rms_single_m**2).mean(1)).max() for m in maps.values())
    for ax, (name, m) in zip(axes[0], maps.items(), strict=True):
        rms = 100 * np.sqrt((m.rms_single_m**2).mean(1))
        sc = ax.scatter(
            m.positions_m[:, 0],
            m.positions_m[:, 1],
            c=rms,
            s=40,
            marker="s",
            vmin=0,
            vmax=vmax,
            cmap="viridis",
        )
        ax.set_title(f"{name}\nmedian {np.median(rms):.2f} cm", fontsize=9)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
    axes[0][0].set_ylabel("y (m)")
    fig.colorbar(sc, ax=axes[0].tolist(), label="RMS bound, one window (cm)")
    fig.suptitle(title, fontsize=10)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


def bound_maps_command(
    modulations: list[str], snr_db: float, scene_name: str, n_side: int, n_azimuths: int, out: str
) -> list[Path]:
    scene = load_scene(scene_name)
    positions = grid_positions(scene, n_side)
    az = 2 * np.pi * np.arange(n_azimuths) / n_azimuths
    maps = {}
    for mod in modulations:
        phases = modulation_phases(mod, scene)
        maps[Path(mod).stem] = bound_map(
            scene, None if phases is None else phases.to(torch.float64), snr_db, positions, az
        )
    out_dir = Path(out)
    png = plot_bound_maps(
        maps,
        out_dir / f"crb_maps_{scene_name}_{snr_db:g}dB.png",
        f"Cramér–Rao bound, {scene_name}, {snr_db:g} dB, {n_side}² positions × {n_azimuths} azimuths",
    )
    js = out_dir / f"crb_maps_{scene_name}_{snr_db:g}dB.json"
    js.write_text(json.dumps({k: m.summary() for k, m in maps.items()}, indent=2))
    return [png, js]
