"""What the mock flight controller's rotor bank costs: CPU per second of world time.

The mock steps its 1 kHz shaft-angle loop (sim.mock_fc.rotors.RotorBank) on its event loop, in
the same process as its MAVLink streams; a bank that costs a large share of a core delays every
stream on a loaded machine. Steps `--seconds` of world time under the slow_sine plan on a stepped
clock, in calls of each `--chunks-ms` (the stream loop calls every 2–50 ms; 1000: the bank's
largest call), and prints the CPU (`time.process_time`) per world second.

    .venv/bin/python benchmarks/bench_mock_rotors.py [--seconds 5] [--chunks-ms 20,1000]
"""

from __future__ import annotations

import argparse
import os
import time
from datetime import UTC, datetime

import numpy as np
from rotorloc.sim.mock_fc.clock import WorldClock
from rotorloc.sim.mock_fc.server import MockFcConfig, MockFlightController
from rotorloc.sim.presets import slow_sine


def cpu_per_world_s(seconds: float, chunk_s: float) -> float:
    clock = WorldClock(real_time=False)
    fc = MockFlightController(MockFcConfig(), clock)
    p = slow_sine()
    fc.contract.command.activate(0.0, None, np.asarray(p.beta), np.zeros(len(p.beta)), p.period_s)
    c0 = time.process_time()
    for _ in range(round(seconds / chunk_s)):
        clock.advance(chunk_s)
        fc.rotors.advance_to(clock.now())
    return (time.process_time() - c0) / seconds


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--chunks-ms", default="20,1000")
    args = ap.parse_args()
    print(f"{datetime.now(UTC):%Y-%m-%d %H:%M} UTC, {os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f}")
    print("| call every | CPU ms per world second |\n|---|---|")
    for ms in (float(x) for x in args.chunks_ms.split(",")):
        print(f"| {ms:g} ms | {1e3 * cpu_per_world_s(args.seconds, ms / 1e3):.1f} |")


if __name__ == "__main__":
    main()
