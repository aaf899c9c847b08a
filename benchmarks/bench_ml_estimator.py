"""Speed of the maximum-likelihood localizer (target: ≤ 100 ms per window).

    .venv/bin/python benchmarks/bench_ml_estimator.py [--windows 16] [--batch 16] [--modulations a,b]
        [--snr 25] [--estimator ml|mmse] [--option ml.KEY=VALUE] [--baseline GIT_REF] [--room SETUP]

Reference setup, float32, 25 dB sensor SNR, seeded random poses inside the grid; `--windows`
windows per modulation through `fit`, `--batch` at a time (1: the companion's case, one window
per call; default all at once). `--estimator mmse`: the posterior mean on the ML fit. Reports
wall time and process CPU time per window (the machine is shared: CPU time is the steadier
number), forward-model poses evaluated per window, the rate of the forward model alone,
and the accuracy against the bound on the same windows. Prints a Markdown table.

`--room SETUP` (a `sim/data/setups` name, e.g. room3d-5x5x3): that scene instead of the
reference; in a 3-D room the windows hover at heights uniform in 1.0–2.0 m and the fit is over
(x, y, z) (RMS and bound: horizontal and vertical together).

`--baseline REF` (ML only) also times `models/physics/ml_estimator.py` as it was at git
REF (loaded beside today's other modules), interleaved with today's fit on the same windows
so both see the same machine load, and gives the largest difference between their estimates.
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import os
import platform
import subprocess
import sys
import time
from dataclasses import replace
from datetime import UTC, datetime
from pathlib import Path

import torch
from rotorloc.models.harness import simulate_windows
from rotorloc.models.physics.crb import CRBConfig, fisher_information, rms_bound_m
from rotorloc.models.physics.eval_table import parse_options
from rotorloc.models.physics.ml_estimator import MaximumLikelihoodLocalizer, MLConfig
from rotorloc.models.physics.posterior_mean import PosteriorConfig, PosteriorMeanLocalizer
from rotorloc.models.physics.spectral_model import SpectralModel
from rotorloc.sim.config import load_scene
from rotorloc.sim.presets import preset
from rotorloc.sim.scene import Scene

HOVER_Z_M = (1.0, 2.0)  # 3-D rooms: the windows' heights


def _windows(scene: Scene, n: int, modulation: str, snr_db: float, seed: int):
    gen = torch.Generator().manual_seed(seed)
    pos = 0.95 + 3.1 * torch.rand(n, 2, generator=gen)
    if scene.room.is_3d:
        pos = torch.cat([pos, HOVER_Z_M[0] + (HOVER_Z_M[1] - HOVER_Z_M[0]) * torch.rand(n, 1, generator=gen)], -1)
    az = 2 * math.pi * torch.rand(n, generator=gen)
    ph = preset(modulation).phase_samples(scene.period_samples)
    sig, real = simulate_windows(scene.tensors(torch.float32), pos, az, ph.float(), snr_db, math.inf, gen)
    return pos, az, sig, real, ph


def _baseline_module(ref: str):
    """`models/physics/ml_estimator.py` at git `ref`, as a module of its own."""
    root = Path(__file__).resolve().parent.parent
    src = subprocess.run(
        ["git", "show", f"{ref}:models/physics/ml_estimator.py"], cwd=root, capture_output=True, text=True
    )
    if src.returncode != 0:
        raise SystemExit(f"--baseline {ref}: {src.stderr.strip()}")
    name = f"ml_estimator_at_{ref}"
    module = importlib.util.module_from_spec(importlib.util.spec_from_loader(name, loader=None))
    sys.modules[name] = module  # (its dataclasses look their module up there)
    exec(compile(src.stdout, f"{ref}:models/physics/ml_estimator.py", "exec"), module.__dict__)
    return module


def _timed(est, sig, real, az, batch: int):
    """(fits, wall s, CPU s) of `est.fit` over the windows, `batch` at a time."""
    w0, c0 = time.perf_counter(), time.process_time()
    fits = [est.fit(sig[i : i + batch], real[i : i + batch], az[i : i + batch]) for i in range(0, len(az), batch)]
    return fits, time.perf_counter() - w0, time.process_time() - c0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--windows", type=int, default=16)
    ap.add_argument("--batch", type=int, default=0, help="windows per fit call (0: all)")
    ap.add_argument("--estimator", choices=["ml", "mmse"], default="ml")
    ap.add_argument("--modulations", default="constant,slow_sine,gradual_frequency,fast_sine")
    ap.add_argument("--snr", type=float, default=25.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--option", action="append", default=[], help="ML option ml.KEY=VALUE, repeatable")
    ap.add_argument("--baseline", default=None, help="also time ml_estimator.py at this git ref (ML only)")
    ap.add_argument("--room", default=None, help="a sim/data/setups scene instead of the reference (e.g. room3d-5x5x3)")
    args = ap.parse_args()
    if args.baseline and args.estimator != "ml":
        raise SystemExit("--baseline times the ML estimator only; drop --estimator mmse")
    scene = load_scene(args.room) if args.room else Scene()
    options = parse_options(args.option).get("ml", {})
    est = MaximumLikelihoodLocalizer(scene, replace(MLConfig(), **options))
    if args.estimator == "mmse":
        est = PosteriorMeanLocalizer(scene, PosteriorConfig(ml=est.cfg))
    base = None
    if args.baseline:
        old = _baseline_module(args.baseline)
        base = old.MaximumLikelihoodLocalizer(scene, replace(old.MLConfig(), **options))
    batch = args.batch or args.windows
    crb_model = SpectralModel(scene, CRBConfig().spectral)
    load = os.getloadavg()[0]
    print(
        f"{datetime.now(UTC):%Y-%m-%d %H:%M} UTC, {platform.machine()}, {os.cpu_count()} cores, "
        f"torch {torch.__version__}, {torch.get_num_threads()} threads, load average {load:.1f}, "
        f"estimator {args.estimator}, batch {batch}, {args.snr:g} dB, options {options or 'default'}\n"
    )
    extra = f" | {args.baseline} CPU ms/window | max Δ estimate µm" if base else ""
    print(
        "| modulation | windows | wall ms/window | CPU ms/window | poses/window | forward poses/s "
        f"| RMS cm | bound cm | converged{extra} |"
    )
    print("|---|---|---|---|---|---|---|---|---|" + ("---|---|" if base else ""))
    for mod in args.modulations.split(","):
        pos, az, sig, real, ph = _windows(scene, args.windows, mod, args.snr, args.seed)
        est.fit(sig[:2], real[:2], az[:2])  # warm-up: caches the direct path for this band
        fits, wall, cpu = _timed(est, sig, real, az, batch)
        extra = ""
        position = torch.cat([f.position_m for f in fits])
        if base is not None:
            base.fit(sig[:2], real[:2], az[:2])
            base_fits, _, base_cpu = _timed(base, sig, real, az, batch)
            fits, wall2, cpu2 = _timed(est, sig, real, az, batch)  # again after the baseline: the mean of two
            wall, cpu = (wall + wall2) / 2, (cpu + cpu2) / 2
            delta = float((torch.cat([f.position_m for f in base_fits]) - position).norm(dim=-1).max())
            extra = f" | {1000 * base_cpu / args.windows:.0f} | {1e6 * delta:.2f}"
        status = torch.cat([f.status for f in fits])
        per_window = sum(f.evaluations * len(f.status) for f in fits) / len(az)
        mdl = (est.ml if args.estimator == "mmse" else est).model
        m = mdl.modulation(real)
        fold = mdl.support(m.n)
        poses = torch.cat([pos, az[:, None]], -1)[:, None]
        w1 = time.perf_counter()
        mdl.rfft_model(poses, m, fold)
        rate = args.windows / (time.perf_counter() - w1)
        fis, _ = fisher_information(crb_model, torch.cat([pos, az[:, None]], -1).double(), ph, args.snr)
        bound = float(rms_bound_m(fis).pow(2).mean().sqrt())
        rms = float((position - pos).norm(dim=-1).pow(2).mean().sqrt())
        n_ok = int((status == 0).sum())
        print(
            f"| {mod} | {args.windows} | {1000 * wall / args.windows:.0f} | {1000 * cpu / args.windows:.0f} "
            f"| {per_window:.0f} | {rate:.0f} | {100 * rms:.2f} | {100 * bound:.2f} | {n_ok}/{args.windows}{extra} |"
        )


if __name__ == "__main__":
    main()
