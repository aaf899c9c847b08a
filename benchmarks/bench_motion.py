"""What ignoring the drone's motion within a window costs, and what the quasi-static model recovers.

    .venv/bin/python benchmarks/bench_motion.py [--setup room3d-5x5x3] [--sources-per-ring 4]

For each speed (m/s, along the room's diagonal) and yaw rate (°/s, the demos' sweeps: 4.5
in companion/demo.py, 30 in sim/demo/world.py), the exact moving reference
(`sim.motion.synthesize_reference_moving`, one full window of 1025 samples) against the
static model at the window centre (nodes = 1: motion ignored) and the quasi-static model with
2 and 3 nodes (`sim.motion.synthesize_moving`), as the relative error ‖model − truth‖/‖truth‖
and as the SNR in dB at which that error equals the noise (−20 log₁₀ of it). The source
model is the default one thinned to `--sources-per-ring` per ring (the exact reference is a
sum over every source and sample); the fast models use the same thinned model.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import time

import numpy as np
import torch
from rotorloc.sim.config import load_scene
from rotorloc.sim.constants import WINDOW_SAMPLES
from rotorloc.sim.motion import synthesize_moving, synthesize_reference_moving
from rotorloc.sim.sources import SourceModel

CASES = [(0.05, 0.0), (0.3, 0.0), (0.0, 4.5), (0.0, 30.0), (0.3, 30.0)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--setup", default="room3d-5x5x3")
    ap.add_argument("--sources-per-ring", type=int, default=2)
    ap.add_argument("--samples", type=int, default=WINDOW_SAMPLES)
    args = ap.parse_args()
    scene = load_scene(args.setup)
    src = scene.sources
    step = 128 // args.sources_per_ring
    keep = np.concatenate([np.arange(0, 128, step), 128 + np.arange(0, 128, step)])
    scene = dataclasses.replace(
        scene, sources=SourceModel(src.harmonics, src.positions_m[keep], src.amplitude[keep], src.phase_rad[keep])
    )
    pose = torch.tensor([[2.3, 2.6, 1.5, 0.4, 0.02, -0.015]], dtype=torch.float64)
    st = scene.tensors(torch.float64)
    print(
        f"{args.setup}, pose {pose[0].tolist()}, {len(keep)} sources per rotor, {args.samples} samples, "
        f"{time.strftime('%F %H:%M UTC', time.gmtime())}"
    )
    print("| speed m/s | yaw rate °/s | static (motion ignored) | quasi-static, 2 nodes | quasi-static, 3 nodes |")
    print("|---|---|---|---|---|")
    for speed, yaw_deg in CASES:
        v = speed / math.sqrt(2)
        rate = torch.tensor([[v, v, 0.0, math.radians(yaw_deg)]], dtype=torch.float64)
        truth = synthesize_reference_moving(scene, pose, rate, n_samples=args.samples)
        cells = []
        for nodes in (1, 2, 3):
            model = synthesize_moving(st, pose, rate, n_samples=args.samples, nodes=nodes)
            rel = float((model - truth).norm() / truth.norm())
            cells.append(f"{rel:.2e} ({-20 * math.log10(rel):.0f} dB)")
        print(f"| {speed:g} | {yaw_deg:g} | " + " | ".join(cells) + " |", flush=True)


if __name__ == "__main__":
    main()
