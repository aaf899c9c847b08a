"""Can `rotorloc demo` keep real time in a room? Its two per-window costs, side by side with the age cap.

    .venv/bin/python benchmarks/demo_room_budget.py [--rooms room3d-5x5x3,reference] [--windows 3]

Per room (sim/data/setups names; the demo's `--room`), one torch thread, float32 as the demo:

* the world's microphones: one 4096-frame block at 48 kHz (85 ms, `companion.demo.INPROCESS_BLOCK`)
  renders the forward model at the block's two end poses (`sim.demo.world.WorldMicrophones.render`),
  nominal and under slow_sine, median of 5 after a warm-up (which builds the radiation table);
* the physics estimator on one window at 20 dB: the companion's tracked fit (from 3 cm off the
  truth in every axis: `companion.estimator_worker.run_window`) and the full search (the first
  window, and every window after a refused one), each per window.

An estimate is stamped at its window's centre, so at best it is half a window plus the tracked
fit old when it is ready: above `publish.max_estimate_age_s` (EKF2_DELAY_MAX) it is never sent.
Prints a Markdown table (benchmarks/RESULTS.md).
"""

from __future__ import annotations

import argparse
import math
import os
import time
from datetime import UTC, datetime

import numpy as np
import torch
from rotorloc.companion.config import PublishConfig
from rotorloc.companion.demo import INPROCESS_BLOCK
from rotorloc.models.harness import simulate_windows
from rotorloc.models.physics.ml_estimator import MaximumLikelihoodLocalizer
from rotorloc.sim.config import load_scene
from rotorloc.sim.constants import WINDOW_SAMPLES
from rotorloc.sim.presets import preset
from rotorloc.sim.synthesis import spectrum

AUDIO_RATE_HZ = 48000.0  # the demo's (sim.demo.world.WorldConfig)
TRACK_OFFSET_M = 0.03
SNR_DB = 20.0


def _median_s(f, n: int = 5) -> float:
    ts = []
    for i in range(n):
        t = time.perf_counter()
        f(i)
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rooms", default="room3d-5x5x3,reference")
    ap.add_argument("--windows", type=int, default=3, help="windows timed per estimator mode")
    args = ap.parse_args()
    torch.set_num_threads(1)
    cap = PublishConfig().max_estimate_age_s
    print(
        f"{datetime.now(UTC):%Y-%m-%d %H:%M} UTC, {os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f}, "
        f"one torch thread; block {INPROCESS_BLOCK} frames = {1e3 * INPROCESS_BLOCK / AUDIO_RATE_HZ:.0f} ms\n"
    )
    print(
        "| room | world block, nominal ms | world block, slow_sine ms | tracked fit s/window | full search s/window "
        f"| best age when ready s (cap {cap:g}) |"
    )
    print("|---|---|---|---|---|---|")
    for room in args.rooms.split(","):
        sc = load_scene(room)
        st = sc.tensors(torch.float32)
        ph = torch.as_tensor(preset("slow_sine").phase_samples(sc.period_samples), dtype=torch.float32)
        xyz = [2.3, 2.6, 1.2] if st.dim == 3 else [2.3, 2.6]
        pose = torch.tensor([[*xyz, 0.4], [*xyz, 0.41]])
        block = []
        for q in (torch.zeros_like(ph), ph):
            with torch.no_grad():
                spectrum(st, pose, q)  # warm-up: tables, caches
                block.append(_median_s(lambda i, st=st, pose=pose, q=q: spectrum(st, pose + 1e-3 * i, q)))
        ml = MaximumLikelihoodLocalizer(sc)
        gen = torch.Generator().manual_seed(0)
        truth = torch.tensor([xyz] * args.windows) + 0.1 * torch.rand(args.windows, len(xyz), generator=gen)
        az = 2 * math.pi * torch.rand(args.windows, generator=gen)
        sig, real = simulate_windows(st, truth, az, ph, SNR_DB, math.inf, gen)
        track, full = [], []
        for k in range(args.windows):
            s, r, a = sig[k : k + 1], real[k : k + 1], az[k : k + 1]
            with torch.no_grad():
                t = time.perf_counter()
                ml.fit(s, r, a, initial_m=(truth[k : k + 1] + TRACK_OFFSET_M)[:, None])
                track.append(time.perf_counter() - t)
                t = time.perf_counter()
                ml.estimate(s, r, a)
                full.append(time.perf_counter() - t)
        half_window_s = 0.5 * (WINDOW_SAMPLES - 1) / sc.model_rate_hz
        best_age = half_window_s + float(np.median(track))
        print(
            f"| {room} | {1e3 * block[0]:.1f} | {1e3 * block[1]:.1f} | {np.median(track):.2f} | {np.median(full):.2f} "
            f"| {best_age:.2f} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
