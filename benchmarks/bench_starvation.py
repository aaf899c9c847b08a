"""CPU starvation (issue 17.5): `rotorloc demo --audio inprocess` beside 0, 1 and 2 busy-loop
neighbours (a normal load on a 2-core companion computer); the estimate rate each time, and
its share of the idle one (target with 2 neighbours: ≥ 50 %).

    python benchmarks/bench_starvation.py --duration 30 [--neighbours 0 1 2]

Each neighbour is a separate `python -c "while True: pass"` process at the default
priority. The demo runs as it ships (physics estimator, companion in-process); its summary
(out/demo_summary.json) gives the rate of estimates that reached the FC. Record the machine,
the date and whether other work shared it in benchmarks/RESULTS.md.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

BUSY = "while True: pass"


def run_once(neighbours: int, duration_s: float) -> dict:
    busy = [subprocess.Popen([sys.executable, "-c", BUSY]) for _ in range(neighbours)]
    try:
        t0 = time.perf_counter()
        cmd = [sys.executable, "-m", "rotorloc.companion.cli", "demo", "--audio", "inprocess", "--view", "none"]
        cmd += ["--duration", str(duration_s)]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=duration_s * 6 + 300)
        wall = time.perf_counter() - t0
    finally:
        for p in busy:
            p.kill()
            p.wait()
    summary = json.loads(Path("out/demo_summary.json").read_text()) if Path("out/demo_summary.json").exists() else {}
    return {
        "neighbours": neighbours,
        "exit": proc.returncode,
        "wall_s": round(wall, 1),
        "estimates": summary.get("estimates_published"),
        "rate_hz": summary.get("estimate_rate_hz"),
        "load_before": os.getloadavg()[0],
        "said": [ln for ln in proc.stderr.splitlines() if "keep up" in ln][:1],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--neighbours", type=int, nargs="+", default=[0, 1, 2])
    args = ap.parse_args()
    rows = [run_once(n, args.duration) for n in args.neighbours]
    idle = next((r["estimates"] for r in rows if r["neighbours"] == 0), None)
    for r in rows:
        share = f"{100 * r['estimates'] / idle:.0f} %" if idle and r["estimates"] is not None else "n/a"
        print(json.dumps({**r, "share_of_idle": share}))


if __name__ == "__main__":
    main()
