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
NEES is the mean of eᵀΣ⁻¹e over published windows with the published covariance (its dimension
D, 2 or 3, when honest; the issue's bar: 0.7–1.5× that), "> 99.9 %" the fraction of them outside
their 99.9 % ellipse (0.1 % when honest, the bar ≤ 1 %). The calibrated covariance is the fit's
plus the calibration's own uncertainty (`models.physics.calibration_covariance`); "fit alone" is
the NEES without it. RMS is over every window (published or not), in the plane (xy) and, in a
3-D room, in height (z). "Aggregated RMS": each test spot's published windows fused by
`models.aggregation.huber_fuse` (information-weighted, robust to outliers; the issue's bar ≤ 1 cm),
RMS over the spots in the plane.

`--room` names the setup (`sim/data/setups`): the paper's 2-D `reference` (default) or the
3-D `room3d-5x5x3` (floor, ceiling, order-2 images; the drone at `HOVER_Z_M`, every surface's
absorption at 125 and 250 Hz drawn and fitted, microphone offsets in x, y, z; measured so far:
the calibration does not yet find a 3-D room, benchmarks/RESULTS.md says why). `--kinds` may
also name "c at 30 °C" (`field_truth.AIR`): the day's air, which the calibration fits too.

    python benchmarks/bench_reality.py [--room reference] [--spots 3] [--azimuths 4] [--snr 30] [--seed 0]
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
import torch
from rotorloc.models.aggregation import huber_fuse
from rotorloc.models.estimators import build_estimator
from rotorloc.models.physics.calibration import CalibratedEstimator, Calibration, CalibrationConfig, calibrate
from rotorloc.models.physics.field_truth import AIR, TOLERANCES, drawn_tolerances, recorded_windows
from rotorloc.sim.config import load_scene
from rotorloc.sim.constants import MODEL_RATE_HZ
from rotorloc.sim.interference import FanNoise, InterferenceConfig, RoomInterference, Tone
from rotorloc.sim.mock_fc.baro import BaroConfig, BaroHeight
from rotorloc.sim.presets import preset
from scipy.stats import chi2

CAL_SPOTS = [(1.6, 1.6), (3.4, 3.0), (2.2, 3.6), (3.3, 1.6)]
TEST_SPOTS = [(2.5, 2.5), (1.8, 3.2), (3.1, 2.0), (2.0, 1.9), (3.5, 3.5)]
# 3-D rooms: each spot's height (m), by spot: the calibration's and the tests' differ
CAL_Z_M = (1.3, 1.7, 1.5, 1.2)
TEST_Z_M = (1.5, 1.4, 1.6, 1.3, 1.8)


ROOM_SOURCES = ("tone at −20 dB", "broadband fan noise")  # `sim.interference`: added to the recordings
KINDS = ["nothing", *TOLERANCES, *ROOM_SOURCES, "all of them"]
EVERY_TOLERANCE = "every tolerance"  # (not by default) all of `TOLERANCES` at once, without the room's sources
FAN = FanNoise(-30.0, corner_hz=300.0)  # as much power as the sensor noise, most of it below 300 Hz


def parse_kinds(text: str) -> list[str]:
    """The comma-separated kinds of `--kinds` (a kind may hold a comma: "source ±3 dB, ±30°")."""
    out, rest = [], text.strip()
    known = (*KINDS, AIR, EVERY_TOLERANCE)
    while rest:
        kind = next((k for k in sorted(known, key=len, reverse=True) if rest.startswith(k)), None)
        if kind is None:
            known = "; ".join(known)
            raise SystemExit(f"bench_reality: unknown kind {rest.split(',')[0]!r} (known: {known})")
        out.append(kind)
        rest = rest[len(kind) :].lstrip().removeprefix(",").lstrip()
    return out


def draw(base, kind: str, rng: np.random.Generator) -> Calibration:
    every = kind in ("all of them", EVERY_TOLERANCE)
    kinds = TOLERANCES if every else tuple(k for k in (*TOLERANCES, AIR) if k == kind)
    return drawn_tolerances(base, rng, kinds)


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


def windows(base, truth: Calibration, spots, heights, n_az: int, snr_db: float, gen: torch.Generator, phases=None):
    """The windows at `spots` (x, y), each `n_az` azimuths of a yaw turn (at `heights` in a 3-D room),
    commanded `phases` (R, N) (default slow_sine): (signals, reported phases, azimuths, positions)."""
    ph = preset("slow_sine").phase_samples(base.period_samples) if phases is None else phases
    ph = ph.double()
    az = torch.tensor(np.tile(np.linspace(0, 2 * math.pi, n_az, endpoint=False), len(spots)))
    az = az + 0.3 * torch.rand(len(az), generator=gen, dtype=torch.float64)
    xy = np.asarray(spots, dtype=float)
    if base.room.is_3d:
        xy = np.concatenate([xy, np.asarray(heights[: len(spots)], dtype=float)[:, None]], 1)
    pos = torch.tensor(np.repeat(xy, n_az, 0))
    sig, reported = recorded_windows(truth, base, torch.cat([pos, az[:, None]], -1), ph, snr_db, gen)
    return sig, reported, az, pos


def baro_heights(pos: torch.Tensor, seed: int) -> torch.Tensor:
    """The flight controller's height of each calibration window (3-D rooms): the truth plus its
    barometer's error (`sim.mock_fc.baro`: ≈ 0.2 m of bias, a few cm of noise), a window a second."""
    baro = BaroHeight(BaroConfig(seed=seed))
    return pos[:, 2] + torch.tensor([baro.error_m(float(k)) for k in range(len(pos))], dtype=torch.float64)


def score(base, cal: Calibration, data) -> dict:
    """Published share, RMS (xy, z), and over the published windows NEES, its share outside the
    99.9 % ellipse, and NEES of the fit's covariance alone (without the calibration's variance)."""
    sig, ph, az, pos = data
    est = CalibratedEstimator(lambda sc: build_estimator("ml", sc), base, cal)
    est = est.estimate(sig.float(), ph.float(), az.float())
    ok = np.asarray(est.ok, dtype=bool)
    e = (torch.as_tensor(est.position_m, dtype=torch.float64) - pos).numpy()
    out = {
        "published": float(ok.mean()),
        "rms_cm": 100 * float(np.sqrt(np.mean(np.sum(e[:, :2] ** 2, 1)))),
        "rms_z_cm": 100 * float(np.sqrt(np.mean(e[:, 2] ** 2))) if e.shape[1] > 2 else math.nan,
    }
    cov = np.asarray(est.covariance_m2, dtype=float) if est.covariance_m2 is not None else None
    if ok.any() and cov is not None:
        d = e.shape[1]
        fit_alone = cov - cal.position_variance_m2 * np.eye(d)
        q = np.array([ei @ np.linalg.solve(ci, ei) for ei, ci, k in zip(e, cov, ok, strict=True) if k])
        q0 = [ei @ np.linalg.solve(ci, ei) for ei, ci, k in zip(e, fit_alone, ok, strict=True) if k]
        outside = float(np.mean(q > chi2.ppf(0.999, d)))
        out |= {"nees": float(q.mean()), "outside": outside, "nees_fit": float(np.mean(q0))}
        out["aggregated_cm"] = aggregated_rms_cm(est.position_m, cov, pos, ok)
    return out


def aggregated_rms_cm(position_m, cov: np.ndarray, pos: torch.Tensor, ok: np.ndarray) -> float:
    """RMS over the test spots of each spot's published windows fused by `huber_fuse` (information-
    weighted, robust: the companion's aggregation), in the plane; NaN where a spot has none."""
    p, c = torch.as_tensor(position_m, dtype=torch.float64), torch.as_tensor(cov, dtype=torch.float64)
    err = []
    for spot in torch.unique(pos, dim=0):
        mine = (pos == spot).all(-1) & torch.as_tensor(ok)
        if not mine.any():
            return math.nan
        y, _, _ = huber_fuse(p[mine], c[mine])
        err.append(float((y - spot)[:2].pow(2).sum()))
    return 100 * math.sqrt(float(np.mean(err)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spots", type=int, default=3, help="calibration hover spots")
    ap.add_argument("--azimuths", type=int, default=4, help="windows per spot (a yaw turn)")
    ap.add_argument("--snr", type=float, default=30.0)
    ap.add_argument("--seed", type=int, default=0)
    kinds = "; ".join((*KINDS, AIR, EVERY_TOLERANCE)).replace("%", "%%")  # argparse formats help with %
    ap.add_argument("--kinds", default=",".join(KINDS), help=f"comma-separated, of: {kinds}")
    ap.add_argument("--room", default="reference", help="setup name: reference (2-D) or room3d-5x5x3 (3-D)")
    ap.add_argument("--test-azimuths", type=int, default=4, help="test windows per test spot")
    ap.add_argument("--joint-iterations", type=int, default=CalibrationConfig.joint_iterations)
    ap.add_argument(
        "--height-stage",
        action="store_true",
        help="3-D rooms: stage 1 with the floor's and ceiling's images at each window's height (calibration3d)",
    )
    args = ap.parse_args()
    torch.set_num_threads(2)
    base = load_scene(args.room)
    rng = np.random.default_rng(args.seed)
    gen = torch.Generator().manual_seed(args.seed)
    cfg = CalibrationConfig(joint_iterations=args.joint_iterations, height_stage=args.height_stage)
    print(
        f"bench_reality ({args.room}): {args.spots} spots × {args.azimuths} azimuths calibration, "
        f"{len(TEST_SPOTS)} × {args.test_azimuths} test windows, {args.snr:g} dB, seed {args.seed}"
    )
    rms = "RMS xy, z" if base.room.is_3d else "RMS"
    print(
        f"| truth differs by | nominal: published, {rms} | calibrated: published, {rms} | calibrated: NEES "
        f"(fit alone), > 99.9 %, σ_cal | calibrated: aggregated RMS | matched: {rms}, NEES, > 99.9 % "
        "| calibration: converged, χ²/dof, s |"
    )
    print("|---|---|---|---|---|---|---|")

    def cm(r: dict) -> str:
        return f"{r['rms_cm']:.2f}" + (f", {r['rms_z_cm']:.2f}" if base.room.is_3d else "") + " cm"

    for kind in parse_kinds(args.kinds):
        truth, sources = draw(base, kind, rng), room_sources(kind, rng)
        cal_data = windows(base, truth, CAL_SPOTS[: args.spots], CAL_Z_M, args.azimuths, args.snr, gen)
        flight = with_room_sources(cal_data, sources, 1)
        test_data = windows(base, truth, TEST_SPOTS, TEST_Z_M, args.test_azimuths, args.snr, gen)
        test = with_room_sources(test_data, sources, 1000)
        t0 = time.perf_counter()
        heights = baro_heights(cal_data[3], args.seed) if base.room.is_3d else None
        cal, _ = calibrate(base, *flight[:3], lambda sc: build_estimator("ml", sc), cfg=cfg, heights_m=heights)
        t_cal = time.perf_counter() - t0
        nom, got, best = (score(base, c, test) for c in (Calibration.nominal(base), cal, truth))
        joint = cal.fit["joint"]
        print(
            f"| {kind} | {100 * nom['published']:.0f} %, {cm(nom)} | {100 * got['published']:.0f} %, {cm(got)} "
            f"| {got.get('nees', math.nan):.2f} ({got.get('nees_fit', math.nan):.2f}), "
            f"{100 * got.get('outside', math.nan):.0f} %, {100 * math.sqrt(cal.position_variance_m2):.2f} cm "
            f"| {got.get('aggregated_cm', math.nan):.2f} cm "
            f"| {cm(best)}, {best.get('nees', math.nan):.2f}, {100 * best.get('outside', math.nan):.0f} % "
            f"| {'yes' if joint['converged'] else 'stalled' if joint.get('stalled') else 'no'}, "
            f"{joint['chi2_per_dof']:.2f}, {t_cal:.0f} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
