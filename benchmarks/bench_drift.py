"""Online drift tracking in a flight whose truth drifts after the calibration.

A calibrated airframe (`field_truth.drawn_tolerances`, seed; the calibration is exact when the
flight starts) flies `--windows` consecutive windows (one modulation period each, slow_sine, 30 dB)
over a slow path with a slow yaw, while its truth drifts: microphone 2's gain ramps up by
`--gain-ramp-db` and microphone 5's down by the same over the flight (a MEMS gain with
temperature), and each rotor's shaft phase constant wanders as an angle integrated from rpm does
(a random walk, `--phase-walk-deg` per √s: stock ESC telemetry gives speed, not angle). Each window
is localized three ways: with the calibration as it was fitted (static), with the drift tracked
(`models.physics.drift_estimator`), and with the truth of that window (matched: the best any
estimator can do).

    python benchmarks/bench_drift.py [--windows 40] [--gain-ramp-db 0.5] [--phase-walk-deg 0.5] [--seed 0]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import time

import numpy as np
import torch
from rotorloc.models.estimators import build_estimator
from rotorloc.models.physics.calibration import CalibratedEstimator, Calibration
from rotorloc.models.physics.drift_estimator import DriftTrackingEstimator
from rotorloc.models.physics.field_truth import drawn_tolerances, recorded_windows
from rotorloc.sim.config import load_scene
from rotorloc.sim.presets import preset

BASE = load_scene("reference")
PATH = ((1.8, 2.0), (3.2, 3.1))  # the flight's start and end (m): 1.8 m in the paper's 5 m room
YAW_RAD = 1.5  # turned over the flight
DRIFTING_MICS = (2, 5)  # up and down


def drifting_truths(cal: Calibration, n: int, gain_ramp_db: float, walk_deg_per_sqrt_s: float, seed: int):
    """The truth of each of n consecutive windows: the calibration, then drifting."""
    rng = np.random.default_rng(seed + 1)
    step = math.radians(walk_deg_per_sqrt_s) * math.sqrt(BASE.period_s)
    walk = np.cumsum(rng.normal(0.0, step, (n, len(cal.rotor_phase_rad))), 0)
    out = []
    for j in range(n):
        gain = cal.mic_gain_db.copy()
        ramp = gain_ramp_db * j / max(n - 1, 1)
        gain[DRIFTING_MICS[0]] += ramp
        gain[DRIFTING_MICS[1]] -= ramp
        out.append(dataclasses.replace(cal, mic_gain_db=gain, rotor_phase_rad=cal.rotor_phase_rad + walk[j]))
    return out


def flight(truths: list[Calibration], snr_db: float, seed: int):
    """(signals (B, M, T), reported phases (B, R, N), poses (B, 3)) along `PATH`."""
    n, gen = len(truths), torch.Generator().manual_seed(seed)
    u = torch.linspace(0, 1, n, dtype=torch.float64)[:, None]
    a, b = torch.tensor(PATH[0], dtype=torch.float64), torch.tensor(PATH[1], dtype=torch.float64)
    poses = torch.cat([a + u * (b - a), YAW_RAD * u], -1)
    ph = preset("slow_sine").phase_samples(BASE.period_samples).double()
    sig, rep = zip(
        *(recorded_windows(t, BASE, poses[j : j + 1], ph, snr_db, gen) for j, t in enumerate(truths)), strict=True
    )
    return torch.cat(sig), torch.cat(rep), poses


def localized(est, signals, phases, poses, truths=None) -> dict:
    """Window by window, in order (the tracker learns as it goes): published fraction, RMS (cm) of
    the published, NEES (2 when honest), seconds per window."""
    ok, err, nees = [], [], []
    t0 = time.perf_counter()
    for j in range(len(poses)):
        if truths is not None:  # matched: the window's own truth
            est.cal = truths[j]
        with torch.no_grad():
            r = est.estimate(signals[j : j + 1].float(), phases[j : j + 1].float(), poses[j : j + 1, 2].float())
        e = (r.position_m[0, :2].double() - poses[j, :2]).numpy()
        ok.append(bool(r.ok[0]))
        if ok[-1]:
            err.append(e)
            nees.append(float(e @ np.linalg.solve(r.covariance_m2[0, :2, :2].double().numpy(), e)))
    err = np.asarray(err).reshape(-1, 2)
    return {
        "published": float(np.mean(ok)),
        "rms_cm": 100 * float(np.sqrt(np.mean(np.sum(err**2, 1)))) if len(err) else math.nan,
        "nees": float(np.mean(nees)) if nees else math.nan,
        "s_per_window": (time.perf_counter() - t0) / len(poses),
    }


def run(windows: int, gain_ramp_db: float, walk_deg: float, snr_db: float, seed: int) -> dict:
    cal = drawn_tolerances(BASE, np.random.default_rng(seed))
    truths = drifting_truths(cal, windows, gain_ramp_db, walk_deg, seed)
    sig, rep, poses = flight(truths, snr_db, seed)

    def factory(scene):
        return build_estimator("ml", scene)

    tracked = DriftTrackingEstimator(factory, BASE, cal)
    out = {
        "static": localized(CalibratedEstimator(factory, BASE, cal), sig, rep, poses),
        "tracked": localized(tracked, sig, rep, poses),
        "matched": localized(CalibratedEstimator(factory, BASE, cal), sig, rep, poses, truths),
    }
    got, last = tracked.tracker.calibration, truths[-1]
    out["tracker"] = {
        "updates": tracked.state.updates,
        "resets": tracked.state.resets,
        "rotor_phase_error_deg": float(
            np.degrees(np.abs(np.angle(np.exp(1j * (got.rotor_phase_rad - last.rotor_phase_rad))))).max()
        ),
        "rotor_phase_wander_deg": float(np.degrees(np.abs(last.rotor_phase_rad - cal.rotor_phase_rad)).max()),
        "mic_gain_error_db": float(np.abs(got.mic_gain_db - last.mic_gain_db).max()),
    }
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--windows", type=int, default=40)
    ap.add_argument("--gain-ramp-db", type=float, default=0.5)
    ap.add_argument("--phase-walk-deg", type=float, default=0.5, help="shaft phase random walk, degrees per √s")
    ap.add_argument("--snr", type=float, default=30.0)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    torch.set_num_threads(1)
    out = run(args.windows, args.gain_ramp_db, args.phase_walk_deg, args.snr, args.seed)
    print(
        f"bench_drift: {args.windows} windows ({args.windows * BASE.period_s:.1f} s), "
        f"gain ramp ±{args.gain_ramp_db:g} dB, "
        f"shaft phase walk {args.phase_walk_deg:g}°/√s, {args.snr:g} dB, seed {args.seed}"
    )
    print("| localizer | published | RMS of published | NEES | s/window |")
    print("|---|---|---|---|---|")
    for k in ("static", "tracked", "matched"):
        r = out[k]
        print(
            f"| {k} | {100 * r['published']:.0f} % | {r['rms_cm']:.2f} cm | {r['nees']:.2f} | {r['s_per_window']:.2f} |"
        )
    print("tracker:", out["tracker"])


if __name__ == "__main__":
    main()
