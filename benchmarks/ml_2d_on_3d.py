"""What the paper's 2-D model costs on windows from a 3-D room, against the 3-D model and its bound.

    .venv/bin/python benchmarks/ml_2d_on_3d.py [--windows 6] [--snrs 10,20,30,40,50,60]
        [--room room3d-5x5x3] [--modulation slow_sine] [--seed 0] [--search-3d]

Windows are synthesized in the 3-D room (floor, ceiling, order-2 images, microphones below the
rotors) at seeded positions in the allowed plan and hover heights 1.0–2.0 m. Per SNR:

* the 2-D ML localizer (`Scene()`: the same plan and walls, no floor or ceiling, first order),
  full search: its horizontal bias ‖mean(x̂ − x)‖, RMS horizontal error, refusals (not ok);
* the 3-D ML localizer over (x, y, z): refined from 5 cm off the truth in each axis (the
  companion's tracking start: the local efficiency; `--search-3d` runs the full coarse-grid
  search instead, ≈ 155 poses a window summed over the sources: slow), RMS horizontal and
  vertical errors, refusals;
* the 3-D Cramér–Rao bound over (x, y, z) at the same windows, horizontal and vertical RMS.

Prints a Markdown table (recorded in benchmarks/RESULTS.md).
"""

from __future__ import annotations

import argparse
import math
import os
import time
from datetime import UTC, datetime

import torch
from rotorloc.models.harness import simulate_windows
from rotorloc.models.physics.crb import CRBConfig, fisher_information
from rotorloc.models.physics.lm_solver import FitStatus
from rotorloc.models.physics.ml_estimator import MaximumLikelihoodLocalizer
from rotorloc.models.physics.spectral_model import SpectralModel
from rotorloc.sim.config import load_scene
from rotorloc.sim.noise import add_sensor_noise
from rotorloc.sim.presets import preset
from rotorloc.sim.scene import Scene

HOVER_Z_M = (1.0, 2.0)  # heights the windows are drawn from
TRACK_OFFSET_M = 0.05  # the 3-D fit's start: this far off the truth in every axis


def _truths(ml3: MaximumLikelihoodLocalizer, n: int, gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    lo, hi = ml3._box()
    xy = lo[:2] + (hi[:2] - lo[:2]) * torch.rand(n, 2, generator=gen)
    z = HOVER_Z_M[0] + (HOVER_Z_M[1] - HOVER_Z_M[0]) * torch.rand(n, 1, generator=gen)
    return torch.cat([xy, z], -1), 2 * math.pi * torch.rand(n, generator=gen)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--windows", type=int, default=6)
    ap.add_argument("--snrs", default="10,20,30,40,50,60")
    ap.add_argument("--room", default="room3d-5x5x3")
    ap.add_argument("--modulation", default="slow_sine")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--search-3d", action="store_true", help="full coarse-grid search for the 3-D fit (slow)")
    args = ap.parse_args()
    scene3 = load_scene(args.room)
    if not scene3.room.is_3d:
        raise SystemExit(f"--room {args.room}: not a 3-D room (give one with floor_m and ceiling_m)")
    ml2, ml3 = MaximumLikelihoodLocalizer(Scene()), MaximumLikelihoodLocalizer(scene3)
    gen = torch.Generator().manual_seed(args.seed)
    truth, az = _truths(ml3, args.windows, gen)
    ph = torch.as_tensor(preset(args.modulation).phase_samples(scene3.period_samples), dtype=torch.float32)
    t0 = time.perf_counter()
    clean, real = simulate_windows(scene3.tensors(torch.float32), truth, az, ph, math.inf, math.inf, gen)
    crb_model = SpectralModel(scene3, CRBConfig().spectral)
    poses = torch.cat([truth, az[:, None]], -1).double()
    print(
        f"{datetime.now(UTC):%Y-%m-%d %H:%M} UTC, {os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f}; "
        f"room {args.room}, {args.modulation}, {args.windows} windows at z {HOVER_Z_M[0]}–{HOVER_Z_M[1]} m, "
        f"seed {args.seed}, 3-D fit {'searched' if args.search_3d else 'from 5 cm off the truth'}\n"
    )
    print(
        "| SNR dB | 2-D model: bias cm | RMS xy cm | refused | 3-D model: RMS xy cm | RMS z cm | refused "
        "| 3-D bound: xy cm | z cm |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for snr in (float(s) for s in args.snrs.split(",")):
        sig = add_sensor_noise(clean, snr, gen)
        with torch.no_grad():
            f2 = ml2.fit(sig, real, az)
            start = None if args.search_3d else (truth + TRACK_OFFSET_M)[:, None]
            f3 = ml3.fit(sig, real, az, start)
        e2 = (f2.position_m - truth[:, :2]).double()
        e3 = (f3.position_m - truth).double()
        fis, _ = fisher_information(crb_model, poses, ph.double(), snr)
        var = torch.linalg.inv(fis).diagonal(dim1=-2, dim2=-1)  # (B, 3)

        def rms(v: torch.Tensor) -> float:
            return 100 * float(v.mean().sqrt())

        refused2 = int((f2.status != int(FitStatus.CONVERGED)).sum())
        refused3 = int((f3.status != int(FitStatus.CONVERGED)).sum())
        print(
            f"| {snr:g} | {100 * float(e2.mean(0).norm()):.1f} | {rms(e2.pow(2).sum(-1)):.1f} | {refused2}/{len(az)} "
            f"| {rms(e3[:, :2].pow(2).sum(-1)):.2f} | {rms(e3[:, 2].pow(2)):.2f} | {refused3}/{len(az)} "
            f"| {rms(var[:, :2].sum(-1)):.2f} | {rms(var[:, 2]):.2f} |",
            flush=True,
        )
    print(f"\n{time.perf_counter() - t0:.0f} s wall")


if __name__ == "__main__":
    main()
