"""The 3-D full search with and without the flight controller's height as a prior, one window a call.

    .venv/bin/python benchmarks/height_prior_search.py [--windows 16] [--biases 0,0.3,-0.3]
        [--offsets "-0.3,0,0.3;0"] [--room room3d-5x5x3] [--snr 20]

Seeded windows in the 3-D room (x, y ≥ 1 m from the walls, z 1.0–1.8 m: hover heights, or `--heights`), slow_sine,
20 dB, one torch thread, float32 as the companion. Per row: the physics estimator's full search
(`MaximumLikelihoodLocalizer.estimate`), without a prior (floor-to-ceiling grid heights) or with the
prior = true height + bias (a barometer's offset) and the grid's heights at prior + offsets
(`MLConfig.prior_height_offsets_m`). Counts a window "wrong" when its fix is > 10 cm off in z.
Prints a Markdown table (benchmarks/RESULTS.md).
"""

from __future__ import annotations

import argparse
import math
import os
import time
from dataclasses import replace
from datetime import UTC, datetime

import numpy as np
import torch
from rotorloc.models.harness import simulate_windows
from rotorloc.models.physics.ml_estimator import MaximumLikelihoodLocalizer, MLConfig
from rotorloc.sim.config import load_scene
from rotorloc.sim.presets import preset

WRONG_Z_M = 0.10  # a fix this far off in height is in another basin


def _floats(text: str) -> tuple[float, ...]:
    return tuple(float(v) for v in text.split(",") if v.strip())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--room", default="room3d-5x5x3")
    ap.add_argument("--windows", type=int, default=16)
    ap.add_argument("--snr", type=float, default=20.0)
    ap.add_argument("--biases", default="0,0.3,-0.3", help="prior − truth (m), one row each")
    ap.add_argument("--offsets", default="-0.3,0,0.3", help="grid heights around the prior; ';' between sets")
    ap.add_argument("--heights", default="1.0,1.8", help="true heights drawn from [lo, hi] (m); lo = hi: fixed")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    torch.set_num_threads(1)
    sc = load_scene(args.room)
    st = sc.tensors(torch.float32)
    ph = torch.as_tensor(preset("slow_sine").phase_samples(sc.period_samples), dtype=torch.float32)
    gen = torch.Generator().manual_seed(args.seed)
    n = args.windows
    xy = 1.0 + 3.0 * torch.rand(n, 2, generator=gen)
    lo, hi = _floats(args.heights)
    z = lo + (hi - lo) * torch.rand(n, 1, generator=gen)
    truth = torch.cat([xy, z], -1)
    az = 2 * math.pi * torch.rand(n, generator=gen)
    sig, real = simulate_windows(st, truth, az, ph, args.snr, math.inf, gen)
    print(
        f"{datetime.now(UTC):%Y-%m-%d %H:%M} UTC, {os.cpu_count()} cores, load average "
        f"{os.getloadavg()[0]:.1f}, one torch thread; {args.room}, slow_sine, {args.snr:g} dB, {n} windows, "
        f"z in [{lo:g}, {hi:g}] m\n"
    )
    print("| prior | grid heights | RMS xy cm | RMS z cm | wrong z (>10 cm) | refused | s/window median (max) |")
    print("|---|---|---|---|---|---|---|")
    rows: list[tuple[str, MLConfig, float | None]] = [("none", MLConfig(), None)]
    for offsets in args.offsets.split(";"):
        cfg = replace(MLConfig(), prior_height_offsets_m=_floats(offsets))
        rows += [(f"truth {b:+.2f} m", cfg, b) for b in _floats(args.biases)]
    warm = MaximumLikelihoodLocalizer(sc)
    with torch.no_grad():
        warm.estimate(sig[:1], real[:1], az[:1])  # tables, caches
    for label, cfg, bias in rows:
        ml = MaximumLikelihoodLocalizer(sc, cfg)
        pos, ok, times = [], [], []
        for k in range(n):
            prior = None if bias is None else truth[k : k + 1, 2] + bias
            t = time.perf_counter()
            est = ml.estimate(sig[k : k + 1], real[k : k + 1], az[k : k + 1], height_prior_m=prior)
            times.append(time.perf_counter() - t)
            pos.append(est.position_m[0].double())
            ok.append(bool(est.ok[0]))
        err = torch.stack(pos) - truth.double()
        rms_xy = 100 * float(err[:, :2].pow(2).sum(-1).mean().sqrt())
        rms_z = 100 * float(err[:, 2].pow(2).mean().sqrt())
        wrong = int((err[:, 2].abs() > WRONG_Z_M).sum())
        offsets = ",".join(f"{o:+g}" for o in cfg.prior_height_offsets_m)
        heights = "floor–ceiling levels" if bias is None else f"prior {offsets}"
        print(
            f"| {label} | {heights} | {rms_xy:.2f} | {rms_z:.2f} | {wrong}/{n} | {n - sum(ok)}/{n} "
            f"| {np.median(times):.2f} ({max(times):.2f}) |",
            flush=True,
        )


if __name__ == "__main__":
    main()
