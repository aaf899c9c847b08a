"""CPU starvation: `rotorloc demo --audio inprocess` beside 0, 1 and 2 busy-loop
neighbours (a normal load on a 2-core companion computer); the rate of estimates that reached
the flight controller each time, its share of the idle one, and the estimator's modes (the
localizer tracks from its last estimate instead of searching while it is behind:
companion.estimator_mode). Target: with 2 neighbours ≥ 50 % of the idle rate.

    python benchmarks/bench_starvation.py            # 60 s flights, 0 1 2 neighbours
    python benchmarks/bench_starvation.py --quick    # 30 s flights, 0 and 2 neighbours

Runtime: each row is its flight plus the demo's start (torch, the estimator's load and
warm-up) and end, measured as 15 s (load 5.5) … 64 s (load 24) beyond the flight on the 2-core
VM (benchmarks/RESULTS.md, "CPU starvation"): the default ≈ 4–6 min, `--quick` ≈ 1.5–3 min. Each
neighbour is a separate `python -c "while True: pass"` process at the default priority. Each
demo runs in a directory of its own (its out/demo_summary.json is the row), so that other
work in this checkout is left alone. Run it on an otherwise idle machine, and record the
machine, the date, the load average printed and the command in benchmarks/RESULTS.md.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

BUSY = "while True: pass"
TARGET_SHARE = 0.5  # with 2 neighbours, half the idle estimate rate


def run_once(neighbours: int, duration_s: float) -> dict:
    load_before = os.getloadavg()[0]
    busy = [subprocess.Popen([sys.executable, "-c", BUSY]) for _ in range(neighbours)]
    try:
        with tempfile.TemporaryDirectory(prefix="bench_starvation_") as cwd:
            t0 = time.perf_counter()
            cmd = [sys.executable, "-m", "rotorloc.companion.cli", "demo", "--audio", "inprocess", "--view", "none"]
            cmd += ["--duration", str(duration_s)]
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=duration_s * 6 + 300, cwd=cwd)
            wall = time.perf_counter() - t0
            path = Path(cwd) / "out" / "demo_summary.json"
            summary = json.loads(path.read_text()) if path.exists() else {}
    finally:
        for p in busy:
            p.kill()
            p.wait()
    said = [ln for ln in proc.stderr.splitlines() if "keep up" in ln or "estimator mode" in ln]
    return {
        "neighbours": neighbours,
        "exit": proc.returncode,
        "wall_s": round(wall, 1),
        "estimates": summary.get("estimates_published"),
        "rate_hz": summary.get("estimate_rate_hz"),
        "modes": summary.get("estimator_modes"),
        "mode_switches": summary.get("estimator_mode_switches"),
        "windows_rejected": summary.get("windows_rejected"),
        "load_before": round(load_before, 1),
        "said": said[:3],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=None, help="seconds of flight a row (default 60; --quick 30)")
    ap.add_argument("--neighbours", type=int, nargs="+", default=None, help="default 0 1 2 (--quick: 0 2)")
    ap.add_argument("--quick", action="store_true", help="30 s flights, 0 and 2 neighbours")
    args = ap.parse_args()
    duration = args.duration or (30.0 if args.quick else 60.0)
    counts = args.neighbours or ([0, 2] if args.quick else [0, 1, 2])
    t0 = time.perf_counter()
    rows = [run_once(n, duration) for n in counts]
    idle = next((r["rate_hz"] for r in rows if r["neighbours"] == 0), None)
    for r in rows:
        share = r["rate_hz"] / idle if idle and r["rate_hz"] is not None else None
        print(json.dumps({**r, "share_of_idle": None if share is None else round(share, 2)}))
    worst = next((r for r in rows if r["neighbours"] == max(counts)), None)
    if idle and worst is not None and worst["neighbours"] > 0 and worst["rate_hz"] is not None:
        share = worst["rate_hz"] / idle
        verdict = "meets" if share >= TARGET_SHARE else "misses"
        print(f"{worst['neighbours']} neighbours: {100 * share:.0f} % of the idle rate ({verdict} the 50 % target)")
    print(f"benchmark wall {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
