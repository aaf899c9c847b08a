"""The companion's estimator worker, one window a call: what `run_window` costs per window.

    .venv/bin/python benchmarks/bench_run_window.py [--room room3d-5x5x3] [--windows 12] [--snr 20]
        [--track-offset 0.03] [--prior-bias 0.2] [--seed 0] [--json out.json] [--no-baseline]
        [--compare earlier.json] [--per-call] [--repeats 1]

Seeded hover windows (x, y uniform over the allowed plan, z uniform in `HOVER_Z_M`, uniform
azimuth, slow_sine, `--snr` dB), the estimator loaded and warmed up as the worker does
(`companion.estimator_worker.warm_up`, one torch thread). Per window, each call timed alone:

* tracked: `run_window` from the truth + `--track-offset` m in every axis (the last accepted
  position: `fit(initial_m=)`), and its two parts, the fit and the alignment measurement
  (`companion.alignment.measure_offset`) at the fit;
* full search: `run_window` without a start, with the flight controller's height prior (the
  truth's z + `--prior-bias`) in a 3-D room — the first window and every window after a lost track.

Beside each call, interleaved on the same window (so both see the same load), the same call
with the fit's two 3-D savings off (`BASELINE`: every image evaluated at every pose, the exact
convergence test only): the rows "(baseline)" and the largest position difference.
The forward-model poses of each fit (`FitResult.evaluations`; the full search's from one more,
untimed call) are the load-free measure of its work. CPU time is `time.process_time()` of the
one thread (less sensitive to other processes' load than the wall time beside it). Prints a
Markdown table (benchmarks/RESULTS.md); `--json` writes every window's estimates and times (to
compare two versions' estimates window by window); `--compare` reads such a file of another
version's run (the same arguments) and prints the largest position difference from it and the
ratio of the full searches' CPU medians. `--per-call`: the CPU time of one forward call of the
fit (`SpectralProblem.evaluate`, the 18 moving images) at 1, 4 and 12 poses on the first window:
its fixed cost and its cost per pose (what `grid_model.CALL_COST_IMAGE_POSES` weighs). `--repeats N`:
each full search timed N times, its least CPU (and wall) time kept — on a machine others load, two
versions compared in alternating runs (ABBA) by these minima (benchmarks/RESULTS.md).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from dataclasses import replace
from datetime import UTC, datetime

import numpy as np
import torch
from rotorloc.companion.alignment import ALIGNMENT_DTYPE, measure_offset
from rotorloc.companion.estimator_worker import run_window, warm_up
from rotorloc.models.harness import simulate_windows
from rotorloc.models.physics.ml_estimator import MaximumLikelihoodLocalizer
from rotorloc.sim.config import load_scene
from rotorloc.sim.presets import preset

HOVER_Z_M = (1.0, 1.5)  # below the room's mid-height, where the height prior picks the basin
BASELINE = {"translation_images_once": False, "secant_max_step_m": 0.0}  # `MLConfig`: the fit before them


def timed(f, *args, **kwargs):
    """(f(*args, **kwargs), CPU s, wall s)."""
    c0, w0 = time.process_time(), time.perf_counter()
    out = f(*args, **kwargs)
    return out, time.process_time() - c0, time.perf_counter() - w0


def _row(name: str, cpu: list[float], wall: list[float], poses: list[float] | None) -> str:
    c, w = 1e3 * np.asarray(cpu), 1e3 * np.asarray(wall)
    n = "–" if poses is None else f"{np.mean(poses):.1f}"
    return f"| {name} | {np.median(c):.1f} | {np.percentile(c, 90):.1f} | {c.max():.1f} | {np.median(w):.1f} | {n} |"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--room", default="room3d-5x5x3")
    ap.add_argument("--windows", type=int, default=12)
    ap.add_argument("--snr", type=float, default=20.0, help="sensor SNR, dB")
    ap.add_argument("--track-offset", type=float, default=0.03, help="m: the tracked fit's start off the truth")
    ap.add_argument("--prior-bias", type=float, default=0.2, help="m: the height prior's bias (3-D rooms)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None)
    ap.add_argument("--baseline", action=argparse.BooleanOptionalAction, default=True, help="time BASELINE too")
    ap.add_argument("--compare", default=None, help="a --json file of another version's run: the position differences")
    ap.add_argument("--per-call", action="store_true", help="time one forward call of the fit at 1, 4, 12 poses")
    ap.add_argument(
        "--repeats", type=int, default=1, help="run each full search this many times, keep its least CPU time"
    )
    args = ap.parse_args()
    torch.set_num_threads(1)
    start_utc, load0 = datetime.now(UTC), os.getloadavg()
    sc = load_scene(args.room)
    est = MaximumLikelihoodLocalizer(sc)
    st = sc.tensors(ALIGNMENT_DTYPE)
    warm_up(est, sc)
    versions = {"": est}
    if args.baseline:
        versions[" (baseline)"] = MaximumLikelihoodLocalizer(sc, replace(est.cfg, **BASELINE))
    gen = torch.Generator().manual_seed(args.seed)
    lo, hi = est._box()
    n = args.windows
    xy = lo[:2] + (hi[:2] - lo[:2]) * torch.rand(n, 2, generator=gen)
    truth = xy
    if sc.room.is_3d:
        truth = torch.cat([xy, HOVER_Z_M[0] + (HOVER_Z_M[1] - HOVER_Z_M[0]) * torch.rand(n, 1, generator=gen)], -1)
    az = 2 * math.pi * torch.rand(n, generator=gen)
    ph = torch.as_tensor(preset("slow_sine").phase_samples(sc.period_samples), dtype=torch.float32)
    sig, real = simulate_windows(st, truth, az, ph, args.snr, math.inf, gen)
    keys = [f"{part}{tag}" for tag in versions for part in ("fit", "align", "track", "full")]
    times: dict[str, tuple[list[float], list[float]]] = {k: ([], []) for k in keys}
    poses: dict[str, list[float]] = {k: [] for k in keys}
    rows = []
    for k in range(n):
        s, r, a = sig[k].numpy(), real[k].numpy(), float(az[k])
        start = (truth[k] + args.track_offset).double().numpy()
        prior = float(truth[k, 2]) + args.prior_bias if sc.room.is_3d else None
        row = {"truth": truth[k].tolist()}
        for tag, loc in versions.items():
            tracked, c, w = timed(run_window, loc, st, s, r, a, start)
            times[f"track{tag}"][0].append(c), times[f"track{tag}"][1].append(w)
            init = torch.as_tensor(start).reshape(1, 1, -1)
            with torch.no_grad():
                fit, c, w = timed(loc.fit, sig[k : k + 1], real[k : k + 1], az[k : k + 1], init)
            times[f"fit{tag}"][0].append(c), times[f"fit{tag}"][1].append(w)
            poses[f"fit{tag}"].append(fit.evaluations)
            p = fit.position_m[0].double().tolist()
            z = p[2] if len(p) == 3 else None
            _, c, w = timed(measure_offset, st, s, r, p[0], p[1], a, sc.model_rate_hz, z_m=z)
            times[f"align{tag}"][0].append(c), times[f"align{tag}"][1].append(w)
            full, c, w = timed(run_window, loc, st, s, r, a, None, prior)
            for _ in range(args.repeats - 1):  # (the least of a few: robust to other processes' load)
                _, c_again, w_again = timed(run_window, loc, st, s, r, a, None, prior)
                c, w = min(c, c_again), min(w, w_again)
            times[f"full{tag}"][0].append(c), times[f"full{tag}"][1].append(w)
            pr = None if prior is None else torch.tensor([prior], dtype=torch.float64)
            with torch.no_grad():
                poses[f"full{tag}"].append(
                    loc.fit(sig[k : k + 1], real[k : k + 1], az[k : k + 1], height_prior_m=pr).evaluations
                )
            row |= {
                f"tracked{tag}": tracked[0].tolist(),
                f"tracked_ok{tag}": tracked[1],
                f"delta_s{tag}": tracked[2],
                f"full{tag}": full[0].tolist(),
                f"full_ok{tag}": full[1],
            }
        row["cpu_s"] = {key: v[0][k] for key, v in times.items()}
        rows.append(row)
    print(
        f"{start_utc:%Y-%m-%d %H:%M}–{datetime.now(UTC):%H:%M} UTC, {os.cpu_count()} cores, load average "
        f"{load0[0]:.1f} → {os.getloadavg()[0]:.1f}, one torch thread; {args.room}, {n} windows, {args.snr:g} dB, "
        f"tracked from {args.track_offset:g} m off"
        + (f", prior bias {args.prior_bias:g} m" if sc.room.is_3d else "")
        + "\n"
    )
    print("| per window | CPU ms median | CPU ms p90 | CPU ms max | wall ms median | forward poses, mean |")
    print("|---|---|---|---|---|---|")
    names = {"fit": "tracked fit", "align": "alignment", "track": "tracked `run_window`", "full": "full search"}
    for key, name in names.items():
        for tag in versions:
            print(_row(name + tag, *times[key + tag], poses[key + tag] if key in ("fit", "full") else None))
    print()
    for mode in ("tracked", "full"):
        for tag in versions:
            e = np.array([np.subtract(row[mode + tag], row["truth"]) for row in rows])
            ok = sum(row[f"{mode}_ok{tag}"] for row in rows)
            rms_z = f", RMS z {100 * np.sqrt(np.mean(e[:, 2] ** 2)):.2f} cm" if e.shape[1] == 3 else ""
            print(f"{mode}{tag}: {ok}/{n} ok, RMS xy {100 * np.sqrt(np.mean((e[:, :2] ** 2).sum(1))):.2f} cm{rms_z}")
        if args.baseline:
            d = max(np.linalg.norm(np.subtract(row[mode], row[f"{mode} (baseline)"])) for row in rows)
            print(f"{mode}: largest difference from the baseline's position {1e6 * d:.0f} µm")
    if args.compare:
        _compare(rows, args.compare)
    if args.per_call:
        _per_call(est, sig[:1], real[:1], az[:1], truth[:1])
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"args": vars(args), "windows": rows}, f, indent=1)


def _per_call(est: MaximumLikelihoodLocalizer, sig, real, az, truth, repeats: int = 100) -> None:
    """CPU ms of one `SpectralProblem.evaluate` (the fit's forward call) at 1, 4 and 12 poses."""
    from rotorloc.models.physics.spectral_problem import SpectralProblem

    with torch.no_grad():
        w = SpectralProblem.with_fixed(est, est.prepare(sig, real, az))
        problem, ib = SpectralProblem(est, w, None), torch.arange(1)
        for g in (1, 4, 12):
            xy = truth[:, None].expand(1, g, -1).clone()
            problem.evaluate(xy, ib)
            c0 = time.process_time()
            for _ in range(repeats):
                problem.evaluate(xy, ib)
            print(f"forward call, {g} poses: {1e3 * (time.process_time() - c0) / repeats:.2f} ms CPU")


def _compare(rows: list[dict], path: str) -> None:
    """The largest position difference of each mode from another version's run (`--json`) of the same
    windows, and the full searches' CPU medians."""
    with open(path) as f:
        other = json.load(f)["windows"]
    if len(other) != len(rows) or any(a["truth"] != b["truth"] for a, b in zip(rows, other, strict=False)):
        raise SystemExit(f"--compare {path}: not the same windows (run it with the same arguments)")
    for mode in ("tracked", "full"):
        d = [np.linalg.norm(np.subtract(a[mode], b[mode])) for a, b in zip(rows, other, strict=True)]
        same = sum(a[f"{mode}_ok"] == b[f"{mode}_ok"] for a, b in zip(rows, other, strict=True))
        print(f"{mode}: largest difference from {path}'s position {1e6 * max(d):.0f} µm, same ok on {same}/{len(rows)}")
    med = [float(np.median([r["cpu_s"]["full"] for r in run])) for run in (rows, other)]
    print(f"full search CPU median {1e3 * med[0]:.1f} ms against {1e3 * med[1]:.1f} ms there ({med[0] / med[1]:.2f}×)")


if __name__ == "__main__":
    main()
