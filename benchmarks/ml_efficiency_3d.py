"""The 3-D ML localizer against the 3-D Cramér–Rao bound, one window a call.

    .venv/bin/python benchmarks/ml_efficiency_3d.py [--windows 40] [--snrs 20,30,40,50,60]
        [--room room3d-5x5x3] [--modulation slow_sine] [--seed 0] [--threads 1] [--no-noiseless] [--json out.json]
        [--height-prior-bias 0.2]

Windows hover at seeded positions uniform over the allowed plan (0.93 m from the walls), heights
uniform in 1.0–2.0 m, uniform azimuth, synthesized in the 3-D room (floor, ceiling, order-2
images); each SNR draws its own noise. Every window is fitted alone (`fit` on a batch of one:
the companion's one-window-a-call use) with the full search (the coarse grid over x, y, z and
Levenberg–Marquardt). Per SNR, over the accepted windows (`models.physics.efficiency.
window_statistics` with P = 3): efficiency √(Σ|e|² / Σ tr F⁻¹) with its bootstrap 95 % interval,
√(mean eᵀFe/3), the outliers (eᵀFe past χ²₃'s 99.9 % point) and, for each, the cost of the fit
started at the truth (a search failure when that basin is better by more than one unit of χ²),
the horizontal and vertical RMS against the bound's, refusals, and CPU and wall time per call.
The noiseless row gives the largest error. Prints a Markdown table (benchmarks/RESULTS.md).
`--height-prior-bias B` gives every fit the companion's height prior (`fit(height_prior_m=)`):
the truth's z + B + 3 cm of white noise, as the mock flight controller's barometer reports it
(`sim/mock_fc/baro.py`); the bound stays the audio's alone. `--height-prior-std S` is the σ the
basin choice gives that prior (`MLConfig.prior_height_std_m`).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from datetime import UTC, datetime

import numpy as np
import torch
from rotorloc.models.harness import simulate_windows
from rotorloc.models.physics.crb import CRBConfig, fisher_information
from rotorloc.models.physics.efficiency import window_statistics
from rotorloc.models.physics.lm_solver import FitStatus
from rotorloc.models.physics.ml_estimator import MaximumLikelihoodLocalizer, MLConfig
from rotorloc.models.physics.spectral_model import SpectralModel
from rotorloc.sim.config import load_scene
from rotorloc.sim.noise import add_sensor_noise
from rotorloc.sim.presets import preset

HOVER_Z_M = (1.0, 2.0)  # heights the windows are drawn from
BOOTSTRAP = 2000
FISHER_BATCH = 8


def hover_windows(ml: MaximumLikelihoodLocalizer, n: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Seeded truths (n, 3) over the allowed plan at hover heights, and azimuths (n,)."""
    gen = torch.Generator().manual_seed(seed)
    lo, hi = ml._box()
    xy = lo[:2] + (hi[:2] - lo[:2]) * torch.rand(n, 2, generator=gen)
    z = HOVER_Z_M[0] + (HOVER_Z_M[1] - HOVER_Z_M[0]) * torch.rand(n, 1, generator=gen)
    return torch.cat([xy, z], -1), 2 * math.pi * torch.rand(n, generator=gen)


def fit_one_at_a_time(ml, sig, real, az, starts=None, prior=None):
    """(positions (B, 3), status (B,), χ² cost (B,), CPU s per call, wall s per call); prior (B,) or None."""
    pos, status, chi2, cpu, wall = [], [], [], [], []
    for i in range(len(az)):
        c0, w0 = time.process_time(), time.perf_counter()
        start = None if starts is None else starts[i : i + 1]
        with torch.no_grad():
            f = ml.fit(
                sig[i : i + 1],
                real[i : i + 1],
                az[i : i + 1],
                start,
                height_prior_m=None if prior is None else prior[i : i + 1],
            )
        cpu.append(time.process_time() - c0)
        wall.append(time.perf_counter() - w0)
        pos.append(f.position_m[0].double())
        status.append(int(f.status[0]))
        chi2.append(float(f.cost[0] / f.noise_var[0]))
    return torch.stack(pos), np.array(status), np.array(chi2), np.array(cpu), np.array(wall)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--windows", type=int, default=40)
    ap.add_argument("--snrs", default="20,30,40,50,60")
    ap.add_argument("--room", default="room3d-5x5x3")
    ap.add_argument("--modulation", default="slow_sine")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1, help="torch threads (the companion's estimator: one)")
    ap.add_argument("--noiseless", action=argparse.BooleanOptionalAction, default=True, help="the noiseless row")
    ap.add_argument("--json", default=None)
    ap.add_argument(
        "--height-prior-std",
        type=float,
        default=MLConfig.prior_height_std_m,
        help="m: the σ the basin choice gives the prior (MLConfig.prior_height_std_m)",
    )
    ap.add_argument("--height-prior-bias", type=float, default=None, help="m: the FC's height prior, biased so")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    scene = load_scene(args.room)
    if not scene.room.is_3d:
        raise SystemExit(f"--room {args.room}: not a 3-D room (give one with floor_m and ceiling_m)")
    ml = MaximumLikelihoodLocalizer(scene, MLConfig(prior_height_std_m=args.height_prior_std))
    truth, az = hover_windows(ml, args.windows, args.seed)
    ph = torch.as_tensor(preset(args.modulation).phase_samples(scene.period_samples), dtype=torch.float32)
    t_start = time.perf_counter()
    print(
        f"{datetime.now(UTC):%Y-%m-%d %H:%M} UTC, {os.cpu_count()} cores, {torch.get_num_threads()} threads, "
        f"load average {os.getloadavg()[0]:.1f}; room {args.room}, {args.modulation}, {args.windows} windows "
        f"at z {HOVER_Z_M[0]}–{HOVER_Z_M[1]} m, seed {args.seed}, full search, one window a call, "
        f"height prior {'none' if args.height_prior_bias is None else f'truth + {args.height_prior_bias:g} m'}\n",
        flush=True,
    )
    prior = None
    if args.height_prior_bias is not None:
        baro = torch.Generator().manual_seed(args.seed + 7)
        prior = (
            truth[:, 2].double() + args.height_prior_bias + 0.03 * torch.randn(args.windows, generator=baro).double()
        )
    clean, real = simulate_windows(scene.tensors(torch.float32), truth, az, ph, math.inf, math.inf)
    crb_model = SpectralModel(scene, CRBConfig().spectral)
    poses = torch.cat([truth, az[:, None]], -1).double()
    with torch.no_grad():  # F(SNR) = F(0 dB) · 10^(SNR/10)
        f0 = torch.cat(
            [
                fisher_information(crb_model, poses[i : i + FISHER_BATCH], ph.double(), 0.0)[0]
                for i in range(0, len(poses), FISHER_BATCH)
            ]
        ).numpy()
    print(
        "| SNR dB | windows | refused | efficiency [95 % CI] | √(mean eᵀFe/3) [CI] | outliers (search failures) "
        "| RMS xy cm | bound xy cm | RMS z cm | bound z cm | max error mm | CPU ms/call (median) | wall ms/call |"
    )
    print("|" + "---|" * 13, flush=True)
    rows = []
    snrs = [float(s) for s in args.snrs.split(",") if s.strip()]
    for k, snr in enumerate(([math.inf] if args.noiseless else []) + snrs):
        if math.isinf(snr):
            sig = clean
            fisher = f0  # (no bound columns for a noiseless window)
        else:
            noise = torch.Generator().manual_seed(args.seed + 1000 + round(10 * snr))  # its own draw per SNR
            sig = add_sensor_noise(clean, snr, noise)
            fisher = f0 * 10.0 ** (snr / 10.0)
        pos, status, chi2, cpu, wall = fit_one_at_a_time(ml, sig, real, az, prior=prior)
        err = (pos - truth.double()).numpy()
        ok = status == int(FitStatus.CONVERGED)
        row = {"snr_db": snr, "windows": args.windows, "refused": int((~ok).sum()), "errors_m": err.tolist()}
        row["cpu_ms_median"], row["wall_ms_median"] = 1e3 * float(np.median(cpu)), 1e3 * float(np.median(wall))
        row["max_error_mm"] = 1e3 * float(np.linalg.norm(err, axis=-1).max())
        var = np.linalg.inv(fisher).diagonal(axis1=-2, axis2=-1)[ok]  # (A, 3)
        e_ok = err[ok]
        row["rms_xy_cm"], row["rms_z_cm"] = (
            100 * math.sqrt((e_ok[:, :2] ** 2).sum(-1).mean()),
            100 * math.sqrt((e_ok[:, 2] ** 2).mean()),
        )
        row["bound_xy_cm"], row["bound_z_cm"] = (
            100 * math.sqrt(var[:, :2].sum(-1).mean()),
            100 * math.sqrt(var[:, 2].mean()),
        )
        if math.isinf(snr):
            print(
                f"| ∞ | {args.windows} | {row['refused']} | — | — | — | {row['rms_xy_cm']:.4f} | — "
                f"| {row['rms_z_cm']:.4f} | — | {row['max_error_mm']:.3f} | {row['cpu_ms_median']:.0f} "
                f"| {row['wall_ms_median']:.0f} |",
                flush=True,
            )
            rows.append(row)
            continue
        stats = window_statistics(err, fisher, ok, BOOTSTRAP, args.seed + k)
        row.update({key: v for key, v in stats.items()})
        failures = 0
        if stats["outliers_all"]:  # each outlier refitted from the truth: was a better basin missed?
            idx = torch.tensor(stats["outliers_all"])
            _, _, chi2_oracle, _, _ = fit_one_at_a_time(ml, sig[idx], real[idx], az[idx], truth[idx][:, None])
            failures = int((chi2[idx.numpy()] - chi2_oracle > 1.0).sum())
        row["search_failures"] = failures
        lo, hi = stats["efficiency_ci"]
        nlo, nhi = stats["normalised_ci"]
        print(
            f"| {snr:g} | {args.windows} | {row['refused']} | {stats['efficiency']:.2f} [{lo:.2f}, {hi:.2f}] "
            f"| {stats['normalised']:.2f} [{nlo:.2f}, {nhi:.2f}] | {len(stats['outliers_all'])} ({failures}) "
            f"| {row['rms_xy_cm']:.3f} | {row['bound_xy_cm']:.3f} | {row['rms_z_cm']:.3f} | {row['bound_z_cm']:.3f} "
            f"| {row['max_error_mm']:.2f} | {row['cpu_ms_median']:.0f} | {row['wall_ms_median']:.0f} |",
            flush=True,
        )
        rows.append(row)
    print(f"\n{time.perf_counter() - t_start:.0f} s wall, load average {os.getloadavg()[0]:.1f} at the end")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"args": vars(args), "rows": rows}, fh, indent=1, default=float)


if __name__ == "__main__":
    main()
