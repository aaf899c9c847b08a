"""The ML localizer with other sound sources in the room (`sim.interference`).

Truth: the nominal model exactly (the estimator's own scene), sensor SNR `--snr`, plus one
interference at a time: a tone at a rotor harmonic (the blade pass, 46.9 Hz: model bin 16),
a tone between harmonics (60 Hz mains hum: between bins, so it leaks into its neighbours),
a tone above the model's band (250 Hz: only the noise estimate sees it), and broadband fan
noise (`FanNoise`: low-pass, 300 Hz corner: ≈ 3× / 30× the sensor noise per bin in the
model's band). Levels are dB re. the drone's own mean square per window. Windows at 5 spots
× `--azimuths` azimuths; published share, RMS error over published windows (all windows in
brackets), NEES (mean eᵀΣ⁻¹e over published; 2 when honest), and the matched RMS: the windows
it published, fitted without the interference (the "nothing" row's estimates of the same
windows). `--robust off`: the likelihood without `robust_bins` (the σ̂² is the median either way).

    python benchmarks/bench_interference.py [--azimuths 4] [--snr 30] [--seed 0]
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
import torch
from rotorloc.models.physics.calibration import Calibration
from rotorloc.models.physics.field_truth import recorded_windows
from rotorloc.models.physics.ml_estimator import MaximumLikelihoodLocalizer, MLConfig
from rotorloc.models.physics.robust_bins import RobustConfig
from rotorloc.sim.config import load_scene
from rotorloc.sim.constants import MODEL_RATE_HZ
from rotorloc.sim.interference import FanNoise, InterferenceConfig, RoomInterference, Tone
from rotorloc.sim.presets import preset

BASE = load_scene("reference")
N = BASE.period_samples
SPOTS = [(2.5, 2.5), (1.8, 3.2), (3.1, 2.0), (2.0, 1.9), (3.5, 3.5)]
BIN_HZ = MODEL_RATE_HZ / N  # one rfft bin of the period
BLADE_PASS_HZ = 16 * BIN_HZ  # model bin 16 (h = 1)
NEAR_PASS_HZ = 16.4 * BIN_HZ  # between bins at the blade pass: its leakage on the harmonic's bins
FAN = FanNoise(-30.0, corner_hz=300.0)  # the reality benchmark's (`bench_reality.FAN`)
CASES: dict[str, tuple[tuple[Tone, ...], FanNoise | None]] = {
    "nothing": ((), None),
    "tone −30 dB at the blade pass": ((Tone(BLADE_PASS_HZ, -30),), None),
    "tone −30 dB at 60 Hz": ((Tone(60.0, -30),), None),
    "tone −20 dB at the blade pass": ((Tone(BLADE_PASS_HZ, -20),), None),
    "tone −20 dB at 60 Hz": ((Tone(60.0, -20),), None),
    "tone −20 dB at 250 Hz": ((Tone(250.0, -20),), None),
    "tone −30 dB between bins at the blade pass": ((Tone(NEAR_PASS_HZ, -30),), None),
    "tone −20 dB between bins at the blade pass": ((Tone(NEAR_PASS_HZ, -20),), None),
    "fan noise −30 dB": ((), FAN),
    "fan noise −20 dB": ((), FanNoise(-20.0, corner_hz=300.0)),
    "tone −20 dB at 60 Hz + fan noise −30 dB": ((Tone(60.0, -20),), FAN),
    "tone −20 dB between bins at the blade pass + fan noise −30 dB": ((Tone(NEAR_PASS_HZ, -20),), FAN),
}


def interfered(sig: torch.Tensor, tones, fan, seed: int) -> torch.Tensor:
    """sig (B, M, T) + each window's interference at levels re. its own mean square."""
    out = sig.clone()
    for b in range(sig.shape[0]):
        cfg = InterferenceConfig(tones, fan, float(sig[b].pow(2).mean()))
        src = RoomInterference(cfg, sig.shape[1], MODEL_RATE_HZ, seed=seed + b)
        out[b] += torch.as_tensor(src.render(float(np.random.default_rng(seed + b).uniform(0, 100)), sig.shape[-1]))
    return out


def rms_cm(e: np.ndarray, keep: np.ndarray) -> float:
    return 100 * float(np.sqrt(np.mean(np.sum(e[keep] ** 2, 1)))) if keep.any() else math.nan


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--azimuths", type=int, default=4)
    ap.add_argument("--snr", type=float, default=30.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cases", default=",".join(CASES))
    ap.add_argument("--robust", choices=("on", "off"), default="on", help="`robust_bins`' rejection")
    ap.add_argument("--why", action="store_true", help="print the refusals' reasons")
    args = ap.parse_args()
    torch.set_num_threads(2)
    gen = torch.Generator().manual_seed(args.seed)
    ph = preset("slow_sine").phase_samples(N).double()
    az = torch.tensor(np.tile(np.linspace(0, 2 * math.pi, args.azimuths, endpoint=False), len(SPOTS)))
    pos = torch.tensor(np.repeat(np.asarray(SPOTS, dtype=float), args.azimuths, 0))
    poses = torch.cat([pos, az[:, None]], -1)
    sig, reported = recorded_windows(Calibration.nominal(BASE), BASE, poses, ph, args.snr, gen)
    est = MaximumLikelihoodLocalizer(BASE, MLConfig(robust=RobustConfig(enabled=args.robust == "on")))
    print(f"bench_interference: {len(az)} windows, {args.snr:g} dB, seed {args.seed}")
    print("| room | published | RMS (all) | matched RMS | NEES | s/window |")
    print("|---|---|---|---|---|---|")
    clean = est.estimate(sig.float(), reported.float(), az.float())
    e_clean = (torch.as_tensor(clean.position_m, dtype=torch.float64) - pos).numpy()
    for name in args.cases.split(","):
        tones, fan = CASES[name]
        x = interfered(sig, tones, fan, args.seed)
        t0 = time.perf_counter()
        r = est.estimate(x.float(), reported.float(), az.float())
        dt = (time.perf_counter() - t0) / len(az)
        ok = np.asarray(r.ok, dtype=bool)
        e = (torch.as_tensor(r.position_m, dtype=torch.float64) - pos).numpy()
        cov = np.asarray(r.covariance_m2, dtype=float)
        nees = [float(ei @ np.linalg.solve(ci, ei)) for ei, ci in zip(e[ok], cov[ok], strict=True)]
        print(
            f"| {name} | {100 * ok.mean():.0f} % | {rms_cm(e, ok):.2f} cm ({rms_cm(e, ok | ~ok):.2f} cm) | "
            f"{rms_cm(e_clean, ok):.2f} cm | "
            f"{np.mean(nees) if nees else math.nan:.2f} | {dt:.2f} |",
            flush=True,
        )
        if args.why:
            print("   refused:", sorted(set(w for w in (r.why or ()) if w)))


if __name__ == "__main__":
    main()
