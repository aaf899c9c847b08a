"""Companion latency and CPU: the per-window pipeline alone, and the daemon in the loop.

    .venv/bin/python benchmarks/bench_companion.py [--flight-s 60] [--skip-loop]

1. Pipeline (no estimator): ring read + anti-aliased resampling to the rotor-angle domain +
   order-tracking fit, per window of one modulation period (0.341 s of audio).
2. Loop: `rotorloc demo` in-process for --flight-s seconds: audio-end → estimate-sent latency,
   estimator wall time, CPU of this process (world + mock FC + daemon) and of the estimator
   worker, resident memory at start/end and the TIMESYNC/alignment drift (memory growth and
   timing drift over a long flight: run with --flight-s 600).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import platform
import resource
import time

import numpy as np


def rss_mb() -> float:
    with open(f"/proc/{os.getpid()}/status") as f:
        for line in f:
            if line.startswith("VmRSS"):
                return int(line.split()[1]) / 1024
    return math.nan


def bench_pipeline(repeats: int = 30) -> dict[str, float]:
    import torch

    from companion.resample import kernel_half_width_s, resample_at
    from companion.ring import AudioRing
    from companion.telemetry import RotorSample
    from companion.windows import window_phases
    from sim.phase_loop import realize_phase
    from sim.presets import preset
    from sim.scene import Scene

    sc = Scene()
    fs, period, omega = sc.model_rate_hz, sc.period_s, sc.drone.shaft_rate_rad_s
    ring = AudioRing(8, 48000.0, 48000 * 8)
    rng = np.random.default_rng(0)
    for k in range(80):
        ring.write(rng.standard_normal((4096, 8)).astype(np.float32), k * 4096 / 48000)
    plan = preset("slow_sine")
    realized = realize_phase(plan.phase_samples(1024).double(), math.inf, period).numpy()
    grid = np.arange(1024) * period / 1024

    def angle(t: float) -> np.ndarray:  # the rotors following the plan from t = 2 s
        return omega * t + 0.1 + np.array([np.interp(t - 2.0, grid, p, period=period)
                                           for p in realized])

    samples = [RotorSample(t, angle(t), np.full(4, omega), np.zeros(4), np.zeros(4), 1, 2, t,
                           "dialect") for t in np.arange(2.0, 2.0 + period, 0.02)]
    half = kernel_half_width_s(fs)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        ph, rms, d = window_phases(samples, 2.0, realized, period, omega)
        t_out = 2.0 + np.arange(1025) / (fs * (1 + d / omega))
        f0 = int(ring.frame_of_time(t_out[0] - half - 0.005))
        n = int((t_out[-1] - t_out[0] + 2 * half + 0.01) * 48000)
        block, _ = ring.read(f0, n)
        resample_at(block, 48000.0, ring.time_of_frame(f0), t_out, fs)
        times.append(time.perf_counter() - t0)
    del torch
    med = float(np.median(times))
    return {"pipeline_ms_per_window": 1e3 * med, "window_s": period,
            "pipeline_cpu_fraction": med / period}


def bench_loop(flight_s: float) -> dict[str, float]:
    from companion.demo import DemoOptions, run_demo

    rss0 = rss_mb()
    cpu0 = time.process_time()
    t0 = time.monotonic()
    summary = asyncio.run(run_demo(DemoOptions(duration_s=flight_s, view="none")))
    wall = time.monotonic() - t0
    cpu = time.process_time() - cpu0
    child = resource.getrusage(resource.RUSAGE_CHILDREN)
    out = {k: v for k, v in summary.items() if isinstance(v, int | float)}
    out.update({
        "wall_s": wall,
        "cpu_main_process_s": cpu,
        "cpu_main_fraction_of_one_core": cpu / wall,
        "cpu_estimator_worker_s": child.ru_utime + child.ru_stime,
        "rss_start_mb": rss0,
        "rss_end_mb": rss_mb(),
    })
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--flight-s", type=float, default=60.0)
    ap.add_argument("--skip-loop", action="store_true")
    args = ap.parse_args()
    res = {"machine": f"{platform.node()} {os.cpu_count()} cores", "date": time.strftime("%F %T"),
           **bench_pipeline()}
    if not args.skip_loop:
        res.update(bench_loop(args.flight_s))
    print(json.dumps(res, indent=2, default=str))


if __name__ == "__main__":
    main()
