"""What the learned localizers, trained in the paper's 2-D room, cost on windows from a 3-D room;
and what the demod-net trained in the 3-D room achieves there.

    .venv/bin/python benchmarks/nets_2d_on_3d.py [--windows 32] [--snrs 20,40] [--room room3d-5x5x3]
        [--seed 0] [--demod-3d DIR] [--baro-bias 0.2] [--neural-3d DIR]

Both nets (the shipped neural localizer, `models/neural`, and the shipped demod-net,
`models/physics/demod_net`) map one window to (x, y): trained on the 2-D forward model
(`Scene()`: walls only, first order), they have no z output. Per net and SNR, at the same seeded
positions (the 3-D ML box's plan, 0.93 m from the walls; heights 1.0–2.0 m) and azimuths, each with
its own training modulation: windows from the 2-D room (the control: what the net was trained
for) and from the 3-D room (floor, ceiling, order-2 images, microphones below the rotors); the
horizontal bias ‖mean(x̂ − x)‖ and RMS error of each. Then the demod-net trained in the 3-D room
(`rotorloc eval demod-train --scene room3d-5x5x3`; default the shipped one,
`models/physics/demod_net3d`) on the same 3-D windows: horizontal and height RMS with the
flight controller's height `--baro-bias` m off the truth, and without it. With `--neural-3d DIR`,
last, the neural localizer trained in the 3-D room (`rotorloc train --config
configs/train/small-3d.toml`) against the shipped 2-D neural net on the same 3-D windows (each
with its own plan, the same positions, heights, azimuths and noise draws), and the plan's centre
as the answer that knows nothing. Prints Markdown tables (recorded in benchmarks/RESULTS.md).
"""

from __future__ import annotations

import argparse
import math
import os
import time
from datetime import UTC, datetime

import torch
from rotorloc.models.estimators import build_estimator
from rotorloc.models.harness import simulate_windows
from rotorloc.sim.config import load_scene
from rotorloc.sim.dataset import modulation_phases
from rotorloc.sim.noise import add_sensor_noise
from rotorloc.sim.scene import Scene

HOVER_Z_M = (1.0, 2.0)  # heights the 3-D windows are drawn from (as benchmarks/ml_2d_on_3d.py)
WALL_MARGIN_M = 0.93  # the paper's grid margin (REFERENCE.md)


def _phases(name: str, est: object, scene: Scene) -> torch.Tensor:
    if name == "neural":
        return est.commanded_phases(scene.period_samples)  # type: ignore[attr-defined]
    return torch.as_tensor(modulation_phases(est.modulation, scene), dtype=torch.float32)  # type: ignore[attr-defined]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--windows", type=int, default=32)
    ap.add_argument("--snrs", default="20,40")
    ap.add_argument("--room", default="room3d-5x5x3")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--demod-3d", default=None, help="a demod-net trained in the 3-D room (default: the shipped one)")
    ap.add_argument("--baro-bias", type=float, default=0.2, help="the flight controller's height − the truth, m")
    ap.add_argument("--neural-3d", default=None, help="a neural run directory trained in the 3-D room (compared last)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    scene2, scene3 = Scene(), load_scene(args.room)
    if not scene3.room.is_3d:
        raise SystemExit(f"--room {args.room}: not a 3-D room (give one with floor_m and ceiling_m)")
    gen = torch.Generator().manual_seed(args.seed)
    lo = torch.tensor(scene3.room.vertices_m, dtype=torch.float32).min(0).values + WALL_MARGIN_M
    hi = torch.tensor(scene3.room.vertices_m, dtype=torch.float32).max(0).values - WALL_MARGIN_M
    xy = lo + (hi - lo) * torch.rand(args.windows, 2, generator=gen)
    z = HOVER_Z_M[0] + (HOVER_Z_M[1] - HOVER_Z_M[0]) * torch.rand(args.windows, 1, generator=gen)
    az = 2 * math.pi * torch.rand(args.windows, generator=gen)
    st2, st3 = scene2.tensors(torch.float32), scene3.tensors(torch.float32)
    print(
        f"{datetime.now(UTC):%Y-%m-%d %H:%M} UTC, {os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f}; "
        f"room {args.room}, {args.windows} windows at z {HOVER_Z_M[0]}–{HOVER_Z_M[1]} m, seed {args.seed}\n"
    )
    print("| net | modulation | SNR dB | 2-D room: bias cm | RMS xy cm | 3-D room: bias cm | RMS xy cm |")
    print("|---|---|---|---|---|---|---|")
    t0 = time.perf_counter()
    for name in ("neural", "demod-net"):
        est = build_estimator(name, scene2)
        ph = _phases(name, est, scene2)
        with torch.no_grad():
            clean2, real2 = simulate_windows(st2, xy, az, ph, math.inf, math.inf, gen)
            clean3, real3 = simulate_windows(st3, torch.cat([xy, z], -1), az, ph, math.inf, math.inf, gen)
        for snr in (float(s) for s in args.snrs.split(",")):
            row = []
            for clean, real in ((clean2, real2), (clean3, real3)):
                sig = clean if math.isinf(snr) else add_sensor_noise(clean, snr, gen)
                with torch.no_grad():
                    e = (est.estimate(sig, real, az).position_m[:, :2] - xy).double()
                row += [100 * float(e.mean(0).norm()), 100 * float(e.pow(2).sum(-1).mean().sqrt())]
            mod = getattr(est, "modulation", None) or getattr(getattr(est, "plan", None), "name", "?")
            print(f"| {name} | {mod} | {snr:g} | " + " | ".join(f"{v:.1f}" for v in row) + " |", flush=True)
    _demod_3d(args, scene3, xy, z, az, gen)
    if args.neural_3d:
        _neural_3d(args, scene2, scene3, torch.cat([xy, z], -1), az, (lo + hi) / 2)
    print(f"\n{time.perf_counter() - t0:.0f} s wall")


def _demod_3d(args: argparse.Namespace, scene3: Scene, xy, z, az, gen: torch.Generator) -> None:
    from rotorloc.models.physics.demod_net import DemodNetEstimator

    est = DemodNetEstimator.load(args.demod_3d, scene3)
    ph = torch.as_tensor(modulation_phases(est.modulation, scene3), dtype=torch.float32)
    pos = torch.cat([xy, z], -1)
    with torch.no_grad():
        clean, real = simulate_windows(scene3.tensors(torch.float32), pos, az, ph, math.inf, math.inf, gen)
    print(f"\nThe demod-net trained in {args.room} ({args.demod_3d or 'shipped'}), the same 3-D windows:\n")
    print("| SNR dB | barometer | RMS xy cm | RMS z cm | bias z cm | max z error cm |")
    print("|---|---|---|---|---|---|")
    for snr in (float(s) for s in args.snrs.split(",")):
        sig = clean if math.isinf(snr) else add_sensor_noise(clean, snr, gen)
        for label, prior in ((f"{args.baro_bias:+g} m", z[:, 0] + args.baro_bias), ("none", None)):
            with torch.no_grad():
                e = (est.estimate(sig, real, az, height_prior_m=prior).position_m - pos).double()
            rms_xy, rms_z = e[:, :2].pow(2).sum(-1).mean().sqrt(), e[:, 2].pow(2).mean().sqrt()
            cells = [100 * float(v) for v in (rms_xy, rms_z, e[:, 2].mean(), e[:, 2].abs().max())]
            print(f"| {snr:g} | {label} | " + " | ".join(f"{v:.1f}" for v in cells) + " |", flush=True)


def _neural_3d(args: argparse.Namespace, scene2: Scene, scene3: Scene, pos, az, centre: torch.Tensor) -> None:
    from rotorloc.models.neural.estimator import NeuralEstimator

    nets = {
        "neural 2-D (shipped)": NeuralEstimator.load(scene=scene2),
        f"neural 3-D ({args.neural_3d})": NeuralEstimator.load(args.neural_3d, scene=scene3),
    }
    st3 = scene3.tensors(torch.float32)
    clean = {}
    for label, est in nets.items():
        ph = est.commanded_phases(scene3.period_samples)
        with torch.no_grad():  # no phase noise: its realization is deterministic
            clean[label] = simulate_windows(st3, pos, az, ph, math.inf, math.inf, torch.Generator())
    print(f"\nThe neural localizer trained in {args.room} against the 2-D one, the same 3-D windows:\n")
    print("| SNR dB | net | barometer | RMS xy cm | bias xy cm | RMS z cm | bias z cm |")
    print("|---|---|---|---|---|---|---|")
    e0 = (centre - pos[:, :2]).double()
    centre_row = _cells(e0, None)
    for snr in (float(s) for s in args.snrs.split(",")):
        print(f"| {snr:g} | the plan's centre (no audio) | — | {centre_row} |")
        for label, est in nets.items():
            sig, real = clean[label]
            noise = torch.Generator().manual_seed(args.seed + 1000 + int(snr))  # the same draws for every net
            sig = sig if math.isinf(snr) else add_sensor_noise(sig, snr, noise)
            priors: tuple = (("—", None),)
            if est.localizer.cfg.height_output:
                priors = ((f"{args.baro_bias:+g} m", pos[:, 2] + args.baro_bias), ("none", None))
            for baro, prior in priors:
                with torch.no_grad():
                    p = est.estimate(sig, real, az, height_prior_m=prior).position_m
                e = (p - pos[:, : p.shape[1]]).double()
                print(f"| {snr:g} | {label} | {baro} | {_cells(e[:, :2], e[:, 2] if e.shape[1] == 3 else None)} |")


def _cells(e_xy: torch.Tensor, e_z: torch.Tensor | None) -> str:
    """RMS and bias (cm) of horizontal errors (B, 2) and, where there are any, height errors (B,)."""
    cells = [f"{100 * float(v):.1f}" for v in (e_xy.pow(2).sum(-1).mean().sqrt(), e_xy.mean(0).norm())]
    cells += ["—", "—"] if e_z is None else [f"{100 * float(v):.1f}" for v in (e_z.pow(2).mean().sqrt(), e_z.mean())]
    return " | ".join(cells)

if __name__ == "__main__":
    main()
