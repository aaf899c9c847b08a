"""`rotorloc eval design`: design the information-optimal modulation and compare its bound."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from rotorloc.models.physics.crb import bound_map
from rotorloc.models.physics.info_design import DesignConfig, design_phases, design_poses
from rotorloc.sim.dataset import modulation_phases
from rotorloc.sim.scene import Scene


def design_report(
    snr_db: float, objective: str, steps: int, n_side: int, n_azimuths: int, compare: list[str], out: str
) -> list[Path]:
    scene = Scene()
    cfg = DesignConfig(snr_db=snr_db, objective=objective, steps=steps)
    plan, history = design_phases(scene, design_poses(scene, n_side, n_azimuths), cfg)
    out_dir = Path(out)
    out_dir.mkdir(parents=True, exist_ok=True)
    plan_path = plan.save(out_dir / f"info_{objective}_{snr_db:g}dB.json")
    # held-out poses: a different grid and azimuths from the design set
    held = design_poses(scene, n_side + 1, n_azimuths + 1).numpy()
    positions, az = np.unique(held[:, :2], axis=0), np.unique(held[:, 2])
    rows = []
    for name, ph in [(p, modulation_phases(p, scene)) for p in compare] + [
        ("info_design", plan.phase_samples(scene.period_samples))
    ]:
        ph = None if ph is None else torch.as_tensor(ph, dtype=torch.float64)
        s = bound_map(scene, ph, snr_db, positions, az).summary()
        rows.append(
            f"| {name} | {100 * s['median_single_m']:.3f} | {100 * s['rms_single_m']:.3f} | "
            f"{100 * s['worst_single_m']:.3f} | {100 * s['rms_aggregated_m']:.4f} |"
        )
    lines = [
        f"Command: `rotorloc eval design --snr {snr_db:g} --objective {objective} --steps {steps} "
        f"--grid {n_side} --azimuths {n_azimuths}`; bound on held-out poses "
        f"({len(positions)} positions × {len(az)} azimuths), {snr_db:g} dB.",
        "",
        f"Design objective (RMS bound on the design poses, cm) by step: "
        f"{', '.join(f'{100 * h:.3f}' for h in history)}.",
        "",
        "| modulation | median single cm | RMS single cm | worst single cm | RMS aggregated cm |",
        "|---|---|---|---|---|",
        *rows,
    ]
    md = out_dir / f"info_{objective}_{snr_db:g}dB.md"
    md.write_text("\n".join(lines) + "\n")
    return [plan_path, md]
