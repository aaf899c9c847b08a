"""The firmware core's cost per plan check, activation and control-loop step.

Compiles firmware/bench/bench_check.c with the system C compiler (-O2) against the core's
sources (from pyproject.toml's ext-module) and runs it; then times, in the same process
for comparison, the mock's Python grid check that the core replaced
(`sim.limits.plan_kinematics` on the 2048-sample grid, as check_plan did before) and the
Python bound check (`sim.limits.check_plan` now). Worst case of the wire: R = 4, K = 16.

    .venv/bin/python benchmarks/bench_firmware_core.py
"""

from __future__ import annotations

import shutil
import subprocess
import tempfile
import time
import tomllib
from pathlib import Path

import numpy as np
from rotorloc.sim.limits import PhysicalLimits, _kinematic_violations, check_plan, plan_kinematics
from rotorloc.sim.phase_plan import PhasePlan

ROOT = Path(__file__).resolve().parents[1]


def _c_numbers() -> dict[str, float]:
    ext = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["ext-modules"][0]
    cc = shutil.which("cc") or shutil.which("gcc")
    with tempfile.TemporaryDirectory() as tmp:
        exe = Path(tmp) / "bench"
        cmd = [cc, "-std=c99", "-O2", *(f"-I{ROOT / d}" for d in ext["include-dirs"])]
        cmd += [str(ROOT / s) for s in ext["sources"]] + [str(ROOT / "firmware/bench/bench_check.c"), "-lm"]
        subprocess.run([*cmd, "-o", str(exe)], check=True)
        out = subprocess.run([str(exe)], capture_output=True, text=True, check=True).stdout
    return {name: float(ns) for name, ns in (line.split() for line in out.splitlines())}


def _python_ms(fn, repeats: int) -> float:
    start = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - start) / repeats * 1e3


def main() -> None:
    c = _c_numbers()
    limits = PhysicalLimits()
    beta = np.random.default_rng(0).normal(0.0, 0.05, (4, 16))
    plan = PhasePlan(beta, period_s=0.34)
    grid_ms = _python_ms(lambda: _kinematic_violations(plan_kinematics(plan, limits), limits), 20)
    bound_ms = _python_ms(lambda: check_plan(plan, limits), 200)
    print("firmware core, C -O2 (R = 4, K = 16):")
    for name in ("check_plan", "checksum", "activate", "step"):
        print(f"  {name:10s} {c[name] / 1e3:8.2f} µs")
    print(f"python grid check (the old FC check)  {grid_ms:8.2f} ms")
    print(f"python bound check (sim.limits now)   {bound_ms:8.2f} ms")


if __name__ == "__main__":
    main()
