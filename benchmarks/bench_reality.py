"""The localizer on an airframe and room that differ from the model, before and after calibration.

Truth: the project's forward model with field tolerances drawn per run (each alone, then all
at once): microphone gains ±1 dB and phases ±5°, microphone positions ±3 mm, encoder offsets
±5°, the source model ±3 dB / ±30° per ring and harmonic, γ 0.3–0.7 per wall, the room's
dimensions ±2 % (`models.physics.field_truth.TOLERANCES`); the room's other sources
(`sim.interference`): a tone at −20 dB in the model's band, broadband fan noise. A calibration
flight (`--spots` hover spots × `--azimuths` of a yaw turn) is fitted
(`models.physics.calibration`), then fresh windows at other spots are localized three ways:
with the nominal model, with the calibration, and with the matched model (the truth's own
scene and corrections: the best any estimator can do).
NEES is the mean of eᵀΣ⁻¹e over published windows with the estimator's covariance (2 when honest).

Not drawn here (the calibration does not model them yet): second-order and 3-D paths.

    python benchmarks/bench_reality.py [--spots 3] [--azimuths 4] [--snr 30] [--seed 0]
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
import torch
from rotorloc.models.estimators import build_estimator
from rotorloc.models.physics.calibration import (
    Calibration,
    calibrate,
)
from rotorloc.models.physics.field_truth import TOLERANCES, drawn_tolerances, recorded_windows
from rotorloc.sim.config import load_scene
from rotorloc.sim.constants import MODEL_RATE_HZ
from rotorloc.sim.interference import FanNoise, InterferenceConfig, RoomInterference, Tone
from rotorloc.sim.presets import preset

BASE = load_scene("reference")
N = BASE.period_samples
CAL_SPOTS = [(1.6, 1.6), (3.4, 3.0), (2.2, 3.6), (3.3, 1.6)]
TEST_SPOTS = [(2.5, 2.5), (1.8, 3.2), (3.1, 2.0), (2.0, 1.9), (3.5, 3.5)]


ROOM_SOURCES = ("tone at −20 dB", "broadband fan noise")  # `sim.interference`: added to the recordings
KINDS = ["nothing", *TOLERANCES, *ROOM_SOURCES, "all of them"]
FAN = FanNoise(-30.0, corner_hz=300.0)  # as much power as the sensor noise, most of it below 300 Hz


def draw(kind: str, rng: np.random.Generator) -> Calibration:
    kinds = TOLERANCES if kind == "all of them" else tuple(k for k in TOLERANCES if k == kind)
    return drawn_tolerances(BASE, rng, kinds)


def room_sources(kind: str, rng: np.random.Generator) -> tuple[tuple[Tone, ...], FanNoise | None]:
    """The room's other sources of `kind`: a tone at −20 dB anywhere in the model's band (at or
    between the rotor harmonics, 20–165 Hz, drawn per run), broadband fan noise (`FAN`)."""
    every = kind == "all of them"
    tones = (Tone(float(rng.uniform(20.0, 165.0)), -20.0),) if every or kind == "tone at −20 dB" else ()
    return tones, FAN if every or kind == "broadband fan noise" else None


def with_room_sources(data, sources, seed: int):
    """The windows (signals, …) with the room's other sources added, at levels re. each window's power."""
    tones, fan = sources
    if not tones and fan is None:
        return data
    sig = data[0].clone()
    for b in range(sig.shape[0]):
        cfg = InterferenceConfig(tones, fan, float(sig[b].pow(2).mean()))
        src = RoomInterference(cfg, sig.shape[1], MODEL_RATE_HZ, seed + b)
        sig[b] += torch.as_tensor(src.render(7.3 * b, sig.shape[-1]))
    return (sig, *data[1:])


def parse_kinds(text: str) -> list[str]:
    """Comma-separated kinds of `KINDS` (a kind's own comma, "source ±3 dB, ±30°", is kept)."""
    kinds, part = [], ""
    for piece in text.split(","):
        part = f"{part},{piece}" if part else piece.strip()
        if part in KINDS:
            kinds, part = [*kinds, part], ""
    if part:
        raise SystemExit(f"--kinds: unknown kind {part!r}; known: {'; '.join(KINDS)}")
    return kinds


def windows(truth: Calibration, spots, n_az: int, snr_db: float, gen: torch.Generator, phases=None):
    """Windows at `spots` × `n_az` azimuths of a yaw turn, recorded in `truth` with the commanded
    `phases` (R, N) (default: slow_sine): (signals, reported phases, azimuths, positions)."""
    ph = preset("slow_sine").phase_samples(N).double() if phases is None else phases.double()
    az = torch.tensor(np.tile(np.linspace(0, 2 * math.pi, n_az, endpoint=False), len(spots)))
    az = az + 0.3 * torch.rand(len(az), generator=gen, dtype=torch.float64)
    pos = torch.tensor(np.repeat(np.asarray(spots, dtype=float), n_az, 0))
    sig, reported = recorded_windows(truth, BASE, torch.cat([pos, az[:, None]], -1), ph, snr_db, gen)
    return sig, reported, az, pos


def score(cal: Calibration, scene, data) -> dict:
    sig, ph, az, pos = data
    s, p = cal.correct(sig, ph, N)
    est = build_estimator("ml", scene).estimate(s.float(), p.float(), az.float())
    ok = np.asarray(est.ok, dtype=bool)
    e = (torch.as_tensor(est.position_m, dtype=torch.float64) - pos).numpy()
    out = {"published": float(ok.mean()), "rms_cm": 100 * float(np.sqrt(np.mean(np.sum(e**2, 1))))}
    cov = np.asarray(est.covariance_m2, dtype=float) if est.covariance_m2 is not None else None
    if ok.any() and cov is not None:
        nees = [float(ei @ np.linalg.solve(ci, ei)) for ei, ci, k in zip(e, cov, ok, strict=True) if k]
        out["nees"] = float(np.mean(nees))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spots", type=int, default=3, help="calibration hover spots")
    ap.add_argument("--azimuths", type=int, default=4, help="windows per spot (a yaw turn)")
    ap.add_argument("--snr", type=float, default=30.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--kinds", default=",".join(KINDS))
    args = ap.parse_args()
    torch.set_num_threads(2)
    rng = np.random.default_rng(args.seed)
    gen = torch.Generator().manual_seed(args.seed)
    print(
        f"bench_reality: {args.spots} spots × {args.azimuths} azimuths calibration, "
        f"{len(TEST_SPOTS)} × 4 test windows, {args.snr:g} dB, seed {args.seed}"
    )
    print(
        "| truth differs by | nominal: published, RMS | calibrated: published, RMS, NEES | matched: RMS, NEES "
        "| calibration: χ²/dof, s |"
    )
    print("|---|---|---|---|---|")
    for kind in parse_kinds(args.kinds):
        truth, sources = draw(kind, rng), room_sources(kind, rng)
        flight = with_room_sources(windows(truth, CAL_SPOTS[: args.spots], args.azimuths, args.snr, gen), sources, 1)
        test = with_room_sources(windows(truth, TEST_SPOTS, 4, args.snr, gen), sources, 1000)
        t0 = time.perf_counter()
        cal, _ = calibrate(BASE, *flight[:3], lambda sc: build_estimator("ml", sc))
        t_cal = time.perf_counter() - t0
        nom = score(Calibration.nominal(BASE), BASE, test)
        got = score(cal, cal.scene_for(BASE), test)
        best = score(truth, truth.scene_for(BASE), test)
        print(
            f"| {kind} | {100 * nom['published']:.0f} %, {nom['rms_cm']:.1f} cm | {100 * got['published']:.0f} %, "
            f"{got['rms_cm']:.2f} cm, {got.get('nees', math.nan):.2f} | {best['rms_cm']:.2f} cm, "
            f"{best.get('nees', math.nan):.2f} | {cal.fit['joint']['chi2_per_dof']:.2f}, {t_cal:.0f} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
