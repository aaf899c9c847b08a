"""Companion latency, CPU and memory: the per-window pipeline alone, and the daemon in the loop.

    .venv/bin/python benchmarks/bench_companion.py [--flight-s 60] [--audio auto|jack|inprocess]
                                                 [--sample-s 60] [--skip-loop] [--out FILE]

1. Pipeline (no estimator): ring read + anti-aliased resampling to the rotor-angle domain +
   order-tracking fit, per window of one modulation period (0.341 s of audio).
2. Loop: `rotorloc demo` for --flight-s seconds. On the JACK path (default where jackd is
   installed) the daemon is its own process, so its CPU and memory are its own: every
   --sample-s seconds the resident memory and CPU time of each process of the run (demo =
   world + mock FC, companion daemon, estimator worker, jackd) is sampled with the load
   average; at the end the flight controller's vision sink gives, per interval, the
   estimates, their latency (stamp → FC) and RMS error: memory growth and timing drift
   over a long flight (--flight-s 600).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import platform
import resource
import sys
import time
from pathlib import Path

import numpy as np


def rss_mb() -> float:
    with open(f"/proc/{os.getpid()}/status") as f:
        for line in f:
            if line.startswith("VmRSS"):
                return int(line.split()[1]) / 1024
    return math.nan


def bench_pipeline(repeats: int = 30) -> dict[str, float]:
    import torch
    from rotorloc.companion.resample import kernel_half_width_s, resample_at
    from rotorloc.companion.ring import AudioRing
    from rotorloc.companion.telemetry import RotorSample
    from rotorloc.companion.windows import window_phases
    from rotorloc.sim.constants import PERIOD_SAMPLES, WINDOW_SAMPLES
    from rotorloc.sim.phase_loop import realize_phase
    from rotorloc.sim.presets import preset
    from rotorloc.sim.scene import Scene

    sc = Scene()
    fs, period, omega = sc.model_rate_hz, sc.period_s, sc.drone.shaft_rate_rad_s
    ring = AudioRing(8, 48000.0, 48000 * 8)
    rng = np.random.default_rng(0)
    for k in range(80):
        ring.write(rng.standard_normal((4096, 8)).astype(np.float32), k * 4096 / 48000)
    plan = preset("slow_sine")
    realized = realize_phase(plan.phase_samples(PERIOD_SAMPLES).double(), math.inf, period).numpy()
    grid = np.arange(PERIOD_SAMPLES) * period / PERIOD_SAMPLES

    def angle(t: float) -> np.ndarray:  # the rotors following the plan from t = 2 s
        return omega * t + 0.1 + np.array([np.interp(t - 2.0, grid, p, period=period) for p in realized])

    samples = [
        RotorSample(t, angle(t), np.full(4, omega), np.zeros(4), np.zeros(4), 1, 2, t, "dialect")
        for t in np.arange(2.0, 2.0 + period, 0.02)
    ]
    half = kernel_half_width_s(fs)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        ph, rms, d = window_phases(samples, 2.0, realized, period, omega)
        t_out = 2.0 + np.arange(WINDOW_SAMPLES) / (fs * (1 + d / omega))
        f0 = int(ring.frame_of_time(t_out[0] - half - 0.005))
        n = int((t_out[-1] - t_out[0] + 2 * half + 0.01) * 48000)
        block, _ = ring.read(f0, n)
        resample_at(block, 48000.0, ring.time_of_frame(f0), t_out, fs)
        times.append(time.perf_counter() - t0)
    del torch
    med = float(np.median(times))
    return {"pipeline_ms_per_window": 1e3 * med, "window_s": period, "pipeline_cpu_fraction": med / period}


def _proc_table() -> dict[int, tuple[int, str]]:
    """pid → (parent pid, command line) of every process."""
    out = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
                cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            except (OSError, IndexError, ValueError):
                continue
            out[int(d.name)] = (ppid, cmd)
    return out


def _role(pid: int, cmd: str, table: dict[int, tuple[int, str]]) -> str:
    if pid == os.getpid():
        return "demo"
    if "jackd" in cmd.split(" ")[0]:
        return "jackd"
    if "companion.cli companion" in cmd:
        return "companion"
    if "multiprocessing.spawn" in cmd:
        parent = table.get(table[pid][0], (0, ""))[1]
        return "companion_worker" if "companion.cli companion" in parent else "worker"
    return "other"


def sample_processes() -> dict[str, dict[str, float]]:
    """RSS (MB) and CPU (s) of this process and its descendants, by role."""
    table = _proc_table()
    tree, frontier = {os.getpid()}, [os.getpid()]
    while frontier:
        p = frontier.pop()
        kids = [q for q, (pp, _) in table.items() if pp == p]
        tree.update(kids)
        frontier.extend(kids)
    tick = os.sysconf("SC_CLK_TCK")
    out: dict[str, dict[str, float]] = {}
    for pid in sorted(tree):
        try:
            stat = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
            rss = next(
                int(line.split()[1])
                for line in Path(f"/proc/{pid}/status").read_text().splitlines()
                if line.startswith("VmRSS")
            )
        except (OSError, StopIteration):
            continue
        role = _role(pid, table.get(pid, (0, ""))[1], table)
        if role == "other":
            continue
        cpu = (int(stat[11]) + int(stat[12])) / tick
        r = out.setdefault(role, {"rss_mb": 0.0, "cpu_s": 0.0})
        r["rss_mb"] = round(r["rss_mb"] + rss / 1024, 1)
        r["cpu_s"] = round(r["cpu_s"] + cpu, 2)
    return out


def drift_table(samples: list, interval_s: float) -> list[dict[str, float]]:
    """Per interval of arrival time: estimates, latency mean/p95 (s), RMS xy error (m)."""
    if not samples:
        return []
    t0 = samples[0].t_arrival
    rows: dict[int, list] = {}
    for s in samples:
        rows.setdefault(int((s.t_arrival - t0) // interval_s), []).append(s)
    out = []
    for k in sorted(rows):
        g = rows[k]
        lat = np.array([s.latency_s for s in g if s.stamp_valid])
        out.append(
            {
                "interval": k,
                "estimates": len(g),
                "latency_mean_s": round(float(lat.mean()), 3) if lat.size else math.nan,
                "latency_p95_s": round(float(np.percentile(lat, 95)), 3) if lat.size else math.nan,
                "rms_xy_cm": round(100 * float(np.sqrt(np.mean([s.error_xy_m**2 for s in g]))), 2),
            }
        )
    return out


def bench_loop(flight_s: float, audio: str = "auto", sample_s: float = 60.0) -> dict[str, object]:
    import rotorloc.sim.demo.world as world_mod
    from rotorloc.companion.demo import DemoOptions, run_demo

    worlds: list = []
    orig_init = world_mod.SimWorld.__init__

    def keep(self, *a, **k):  # the world of the run, for its vision sink
        orig_init(self, *a, **k)
        worlds.append(self)

    world_mod.SimWorld.__init__ = keep
    rss0 = rss_mb()
    cpu0 = time.process_time()
    t0 = time.monotonic()
    timeline: list[dict[str, object]] = []

    async def monitor() -> None:
        while True:
            row = {"t_s": round(time.monotonic() - t0, 1), "load1": os.getloadavg()[0], **sample_processes()}
            timeline.append(row)
            print(json.dumps(row), file=sys.stderr, flush=True)
            await asyncio.sleep(sample_s)

    async def run() -> dict:
        mon = asyncio.create_task(monitor())
        try:
            return await run_demo(DemoOptions(duration_s=flight_s, view="none", audio=audio))
        finally:
            timeline.append({"t_s": round(time.monotonic() - t0, 1), "load1": os.getloadavg()[0], **sample_processes()})
            mon.cancel()

    summary = asyncio.run(run())
    world_mod.SimWorld.__init__ = orig_init
    wall = time.monotonic() - t0
    cpu = time.process_time() - cpu0
    child = resource.getrusage(resource.RUSAGE_CHILDREN)
    out: dict[str, object] = {k: v for k, v in summary.items() if isinstance(v, int | float | str)}
    out.update(
        {
            "wall_s": wall,
            "cpu_demo_process_s": cpu,
            "cpu_demo_fraction_of_one_core": cpu / wall,
            "cpu_children_s": child.ru_utime + child.ru_stime,
            "rss_before_start_mb": rss0,
            "rss_end_mb": rss_mb(),
            "timeline": timeline,
            "drift": drift_table(worlds[-1].fc.sink.samples, sample_s) if worlds else [],
        }
    )
    last = timeline[-1]
    for role in ("companion", "companion_worker"):
        if role in last:
            out[f"cpu_{role}_fraction_of_one_core"] = last[role]["cpu_s"] / wall
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--flight-s", type=float, default=60.0)
    ap.add_argument("--audio", choices=["auto", "jack", "inprocess"], default="auto")
    ap.add_argument("--sample-s", type=float, default=60.0, help="process sampling / drift interval")
    ap.add_argument("--skip-loop", action="store_true")
    ap.add_argument("--out", default=None, help="also write the JSON here")
    args = ap.parse_args()
    res: dict[str, object] = {
        "machine": f"{platform.node()} {os.cpu_count()} cores",
        "date": time.strftime("%F %T %Z"),
        "load_at_start": os.getloadavg(),
        **bench_pipeline(),
    }
    if not args.skip_loop:
        res.update(bench_loop(args.flight_s, args.audio, args.sample_s))
    res["load_at_end"] = os.getloadavg()
    text = json.dumps(res, indent=2, default=str)
    print(text)
    if args.out:
        Path(args.out).write_text(text)


if __name__ == "__main__":
    main()
