"""The learned localizers on a perturbed airframe and room, before and after calibration.

The same truth as `bench_reality.py` (field tolerances drawn per run; the room's other sources),
the same calibration flight fitted with the ML localizer (slow_sine), then fresh windows at the
test spots recorded with each net's own modulation (the demod-net's offset_quadrature, the
neural localizer's learned plan) and localized three ways: raw (nominal), corrected by the fitted
calibration, and corrected by the truth itself. A net was trained on one nominal scene: the
calibration can only reach it through its inputs (microphone gains and phases divided out,
encoder offsets added to the reported phases); what the calibration fits about the room and the
source model stays out of a net's reach, and the "truth-corrected" column shows that floor.

    python benchmarks/bench_reality_nets.py [--kinds …] [--azimuths 8] [--snr 30] [--seed 0]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from bench_reality import CAL_SPOTS, CAL_Z_M, KINDS, TEST_SPOTS, TEST_Z_M, draw, parse_kinds, room_sources, windows
from bench_reality import with_room_sources as add_sources
from rotorloc.models.estimators import build_estimator
from rotorloc.models.physics.calibration import Calibration, calibrate
from rotorloc.sim.config import load_scene
from rotorloc.sim.dataset import modulation_phases

BASE = load_scene("reference")  # the scene the shipped nets were trained on
N = BASE.period_samples
NETS = ("demod-net", "neural")
DEFAULT_KINDS = ("nothing", "mic gain ±1 dB", "encoder ±5°", "source ±3 dB, ±30°", "all of them")


def net_phases(name: str, est) -> torch.Tensor:
    """The commanded phases (R, N) the net was trained with."""
    if name == "neural":
        return est.commanded_phases(N).double()
    return modulation_phases(est.modulation, BASE).double()


def rms_cm(cal: Calibration, est, data) -> float:
    sig, ph, az, pos = data
    s, p = cal.correct(sig, ph, N)
    got = est.estimate(s.float(), p.float(), az.float())
    e = torch.as_tensor(got.position_m, dtype=torch.float64)[:, :2] - pos
    return 100 * float(e.pow(2).sum(-1).mean().sqrt())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kinds", default=",".join(DEFAULT_KINDS), help=f"comma-separated of: {'; '.join(KINDS)}")
    ap.add_argument("--spots", type=int, default=3, help="calibration hover spots")
    ap.add_argument("--cal-azimuths", type=int, default=4, help="calibration windows per spot (a yaw turn)")
    ap.add_argument("--azimuths", type=int, default=8, help="test windows per test spot")
    ap.add_argument("--snr", type=float, default=30.0)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    torch.set_num_threads(2)
    rng = np.random.default_rng(args.seed)
    gen = torch.Generator().manual_seed(args.seed)
    nets = {name: build_estimator(name, BASE) for name in NETS}
    n_test = len(TEST_SPOTS) * args.azimuths
    print(
        f"bench_reality_nets: {args.spots} spots × {args.cal_azimuths} azimuths calibration (ML, slow_sine), "
        f"{n_test} test windows per net, {args.snr:g} dB, seed {args.seed}; RMS in cm"
    )
    heads = " | ".join(f"{n}: raw / calibrated / truth-corrected" for n in NETS)
    print(f"| truth differs by | {heads} | calibration s |")
    print("|---|" + "---|" * len(NETS) + "---|")
    for kind in parse_kinds(args.kinds):
        truth, sources = draw(BASE, kind, rng), room_sources(kind, rng)
        flight = windows(BASE, truth, CAL_SPOTS[: args.spots], CAL_Z_M, args.cal_azimuths, args.snr, gen)
        t0 = time.perf_counter()
        cal, _ = calibrate(BASE, *add_sources(flight, sources, 1)[:3], lambda sc: build_estimator("ml", sc))
        t_cal = time.perf_counter() - t0
        cells = []
        for name, est in nets.items():
            phases = net_phases(name, est)
            recorded = windows(BASE, truth, TEST_SPOTS, TEST_Z_M, args.azimuths, args.snr, gen, phases)
            test = add_sources(recorded, sources, 1000)
            raw, fitted, best = (rms_cm(c, est, test) for c in (Calibration.nominal(BASE), cal, truth))
            cells.append(f"{raw:.1f} / {fitted:.1f} / {best:.1f}")
        print(f"| {kind} | {' | '.join(cells)} | {t_cal:.0f} |", flush=True)


if __name__ == "__main__":
    main()
