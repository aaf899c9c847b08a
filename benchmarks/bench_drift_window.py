"""The companion's calibrated estimator, one window a call: what drift tracking costs per window.

    .venv/bin/python benchmarks/bench_drift_window.py [--room reference] [--windows 20] [--snr 30]
        [--track-offset 0.03] [--seed 0] [--json out.json] [--compare old.json] [--profile 15]

A calibrated airframe (`field_truth.drawn_tolerances`, as `companion.calibration_flight.
field_airframe` draws it) flies `--windows` consecutive windows along `bench_drift.PATH` while
its truth drifts as `bench_drift` has it (microphone gains ramping ±0.5 dB, the shaft phases
walking 0.5°/√s). Each window goes through `companion.estimator_worker.run_window` as the worker
calls it (tracked from the truth + `--track-offset` m, one torch thread, the estimator warmed
up by `warm_up`), once for the calibrated estimator as fitted and once for the drift-tracked one
(`companion.estimator.calibrated`'s two choices; a 3-D room has no drift tracking, its row is
the calibrated one's), each call timed alone: `run_window` whole (the alignment measurement's
tables built before, untimed) and its estimator part (`fit`); then the first fit of the
calibrated estimator rebuilt twice for a wall's γ moved past `DriftLimits.gamma_rebuild` (what
the tracker does then).
CPU time is `time.process_time()` of the one thread (`bench_run_window.timed`). `--profile N`
prints cProfile's top N functions of the drift-tracked calls; `--json` writes every window's
positions and the tracker's state, and `--compare` another run's file against this run's windows
(two versions' estimates, window by window).
"""

from __future__ import annotations

import argparse
import cProfile
import dataclasses
import json
import math
import os
import pstats
from datetime import UTC, datetime

import numpy as np
import torch
from bench_drift import PATH, YAW_RAD, drifting_truths
from bench_run_window import _row, timed
from rotorloc.companion.alignment import ALIGNMENT_DTYPE, measure_offset
from rotorloc.companion.estimator_worker import run_window, warm_up
from rotorloc.models.estimators import build_estimator
from rotorloc.models.physics.calibration import CalibratedEstimator
from rotorloc.models.physics.drift_estimator import DriftTrackingEstimator
from rotorloc.models.physics.field_truth import drawn_tolerances, recorded_windows
from rotorloc.sim.config import load_scene
from rotorloc.sim.presets import preset

HOVER_Z_M = 1.25  # a 3-D room's flight height


def flight(base, truths, snr_db: float, seed: int):
    """(signals (B, M, T), reported phases (B, R, N), poses (B, 3 | 4)) along `PATH`, yawing."""
    n, gen = len(truths), torch.Generator().manual_seed(seed)
    u = torch.linspace(0, 1, n, dtype=torch.float64)[:, None]
    a, b = torch.tensor(PATH[0], dtype=torch.float64), torch.tensor(PATH[1], dtype=torch.float64)
    xy = a + u * (b - a)
    z = [torch.full_like(u, HOVER_Z_M)] if base.room.is_3d else []
    poses = torch.cat([xy, *z, YAW_RAD * u], -1)
    ph = preset("slow_sine").phase_samples(base.period_samples).double()
    sig, rep = zip(
        *(recorded_windows(t, base, poses[j : j + 1], ph, snr_db, gen) for j, t in enumerate(truths)), strict=True
    )
    return torch.cat(sig), torch.cat(rep), poses


def versions(base, cal) -> dict:
    def factory(scene):
        return build_estimator("ml", scene)

    out = {"calibrated": CalibratedEstimator(factory, base, cal)}
    if not base.room.is_3d:  # the tracker's model is the 2-D room's (`DriftTrackingEstimator`)
        out["drift-tracked"] = DriftTrackingEstimator(factory, base, cal)
    return out


def compare(old: list[dict], new: list[dict]) -> None:
    """The largest differences between two runs' windows (`--json` of one, `--compare` in the other):
    positions (and in the reported σ, √tr Σ), published or not, the drift state (in its own σ) and
    the published covariance (relative)."""
    for key in new[0].keys() - {"truth"}:
        pairs = [(a[key], b[key]) for a, b in zip(old, new, strict=True)]
        d = [np.linalg.norm(np.subtract(a["position"], b["position"])) for a, b in pairs]
        sig = [math.sqrt(np.trace(a["cov"])) if a["cov"] else math.nan for a, _ in pairs]
        flips = sum(a["ok"] != b["ok"] for a, b in pairs)
        line = f"{key}: position within {1e3 * max(d):.3f} mm ({max(np.divide(d, sig)):.3f} σ), ok differs in {flips}"
        if "drift" in pairs[0][0]:
            dv = [np.abs(np.subtract(a["drift"]["vector"], b["drift"]["vector"])) / a["drift"]["std"] for a, b in pairs]
            dc = [np.abs(np.subtract(a["cov"], b["cov"])).max() / np.abs(a["cov"]).max() for a, b in pairs]
            line += f", drift state within {max(v.max() for v in dv):.3g} σ, covariance within {max(dc):.1%}"
        print(line)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--room", default="reference")
    ap.add_argument("--windows", type=int, default=20)
    ap.add_argument("--snr", type=float, default=30.0, help="sensor SNR, dB")
    ap.add_argument("--track-offset", type=float, default=0.03, help="m: the tracked fit's start off the truth")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None)
    ap.add_argument("--compare", default=None, help="another run's --json: the largest differences of its estimates")
    ap.add_argument("--profile", type=int, default=0, help="print cProfile's top N of the drift-tracked calls")
    args = ap.parse_args()
    torch.set_num_threads(1)
    start_utc, load0 = datetime.now(UTC), os.getloadavg()
    base = load_scene(args.room)
    cal = drawn_tolerances(base, np.random.default_rng(args.seed))
    truths = drifting_truths(cal, args.windows, 0.5, 0.5, args.seed)
    sig, rep, poses = flight(base, truths, args.snr, args.seed)
    st = base.tensors(ALIGNMENT_DTYPE)
    ests = versions(base, cal)
    for est in ests.values():
        warm_up(est, base)
    z = {"z_m": HOVER_Z_M} if base.room.is_3d else {}  # the alignment's float64 tables, built on first use (not timed)
    measure_offset(st, sig[0].float().numpy(), rep[0].float().numpy(), *PATH[0], 0.0, base.model_rate_hz, **z)
    times = {f"{part} {k}": ([], []) for k in ests for part in ("fit", "run_window")}
    prof = cProfile.Profile() if args.profile else None
    rows = []
    for j in range(args.windows):
        s, r, a = sig[j].float().numpy(), rep[j].float().numpy(), float(poses[j, -1])
        start = (poses[j, :-1] + args.track_offset).numpy()
        row: dict = {"truth": poses[j, :-1].tolist()}
        for key, est in ests.items():
            fit = est.fit

            def fit_timed(*fa, fit=fit, key=key, **fk):
                out, c, w = timed(fit, *fa, **fk)
                times[f"fit {key}"][0].append(c), times[f"fit {key}"][1].append(w)
                return out

            est.fit = fit_timed
            profiled = prof is not None and key == "drift-tracked"
            if profiled:
                prof.enable()
            out, c, w = timed(run_window, est, st, s, r, a, start)
            if profiled:
                prof.disable()
            est.fit = fit
            times[f"run_window {key}"][0].append(c), times[f"run_window {key}"][1].append(w)
            row[key] = {"position": out[0].tolist(), "ok": out[1], "cov": None if out[4] is None else out[4].tolist()}
            if isinstance(est, DriftTrackingEstimator):
                c_now = est.tracker.calibration
                row[key]["drift"] = {
                    "vector": est.tracker.vector().tolist(),
                    "std": np.sqrt(est.tracker.cov.diagonal().numpy()).tolist(),
                    "state": dataclasses.asdict(est.state) | {"extra_variance_m2": None},
                    "rotor_phase_rad": c_now.rotor_phase_rad.tolist(),
                }
        rows.append(row)
    print(
        f"{start_utc:%Y-%m-%d %H:%M}–{datetime.now(UTC):%H:%M} UTC, {os.cpu_count()} cores, load average "
        f"{load0[0]:.1f} → {os.getloadavg()[0]:.1f}, one torch thread; {args.room}, {args.windows} windows, "
        f"{args.snr:g} dB, tracked from {args.track_offset:g} m off\n"
    )
    if "drift-tracked" in ests:  # the tracker's scene rebuilt for a wall's moved γ (`DriftLimits.gamma_rebuild`)
        est = ests["drift-tracked"]
        for k in (1, 2):
            gamma = cal.wall_gamma + 2 * k * est.limits.gamma_rebuild
            rebuilt = CalibratedEstimator(est.factory, base, dataclasses.replace(cal, wall_gamma=gamma))
            init = torch.as_tensor(poses[None, :1, :-1] + args.track_offset, dtype=torch.float32)
            with torch.no_grad():
                _, c, w = timed(rebuilt.fit, sig[:1].float(), rep[:1].float(), poses[:1, -1].float(), init)
            times.setdefault("first fit after a γ rebuild", ([], []))
            times["first fit after a γ rebuild"][0].append(c), times["first fit after a γ rebuild"][1].append(w)
    print("| per window | CPU ms median | CPU ms p90 | CPU ms max | wall ms median | forward poses, mean |")
    print("|---|---|---|---|---|---|")
    for name, (c, w) in times.items():
        print(_row(name, c, w, None))
    print()
    for key, est in ests.items():
        e = np.array([np.subtract(row[key]["position"], row["truth"]) for row in rows])
        ok = sum(row[key]["ok"] for row in rows)
        rms = 100 * np.sqrt(np.mean((e[:, :2] ** 2).sum(1)))
        extra = f", {dataclasses.asdict(est.state) | {'extra_variance_m2': None}}" if hasattr(est, "state") else ""
        print(f"{key}: {ok}/{args.windows} ok, RMS xy {rms:.2f} cm{extra}")
    if prof is not None:
        pstats.Stats(prof).sort_stats("cumulative").print_stats(args.profile)
    if args.compare:
        compare(json.load(open(args.compare))["windows"], rows)
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"args": vars(args), "windows": rows}, f, indent=1, allow_nan=True)


if __name__ == "__main__":
    main()
