"""The demo's airframe world in simulated time: calibration flight, `rotorloc calibrate`, the
demo's flight, `rotorloc localize` — the companion's own code paths, on any machine's speed.

`rotorloc demo --airframe` flies the same segments in real time, where a loaded machine makes
windows late and the world's audio gap; here both flights are simulated recordings
(`companion.simulated_recording`: the mock flight controller's telemetry and plan contract, the
microphones from the forward model, stepped, no real-time loop), so what is measured is the
calibration and the localizer alone. Per seed: the airframe drawn as the demo draws it
(`calibration_flight.field_airframe`: microphone gains ±1 dB and phases ±5°, encoders ±5°), the
calibration flight (`calibration_flight.calibration_script`) recorded and fitted
(`calibration_flight.fit_recording`), then the demo's flight (`companion.demo.DEMO_SCRIPT`, after
the calibration segment) replayed three ways: the nominal model, the fitted calibration, and the
drawn airframe's own calibration (the truth: the best any calibration can do). The truth and the
estimator share the project's forward model (an inverse crime, save for the airframe's
tolerances, which the fitted calibration has only as measured).

    python benchmarks/airframe_replay.py [--room room3d-5x5x3] [--seeds 0,1] [--out DIR]

Per seed and replay: published windows, single-window RMS (xy and z), aggregated RMS (the
published fixes; a move's lag included), the calibration's errors and fit time.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import time
from pathlib import Path

import numpy as np
import torch
from rotorloc.companion import calibration_flight as cf
from rotorloc.companion import offline
from rotorloc.companion.alignment import ALIGNMENT_DTYPE
from rotorloc.companion.demo import DEMO_SCRIPT
from rotorloc.companion.estimator import load_estimator
from rotorloc.companion.estimator_worker import ThreadEstimator
from rotorloc.companion.recording import load
from rotorloc.companion.simulated_recording import SimulatedFlight, simulate_recording
from rotorloc.sim.config import load_scene

LIVE_S = 40.0  # of the demo's flight after the calibration segment (its hovers, turns and a move)


def _rms(rows: list[dict], key: str, axes: slice) -> float | None:
    err = [np.subtract(r[key][axes], r["truth_m"][axes]) for r in rows if r.get(key) and r.get("truth_m")]
    return None if not err else float(np.sqrt(np.mean(np.sum(np.square(err), axis=1))))


def replay(path: Path, scene_name: str, calibration: Path | None) -> dict:
    """`rotorloc localize`'s replay with the daemon's estimator (`load_estimator`: with a
    calibration file the calibrated one, its drift tracked where the demo tracks it: 2-D)."""
    scene = load_scene(scene_name)
    inner = load_estimator("physics", scene, None, None if calibration is None else str(calibration), True)
    est = ThreadEstimator(inner, scene.tensors(ALIGNMENT_DTYPE))  # as the daemon's worker
    rows, summary = asyncio.run(offline.replay(load(path), est))
    published = [r for r in rows if r["status"] == "published"]
    return {
        "windows": summary["windows"],
        "published": summary["published"],
        "refused": summary["refused_by_reason"],
        "single_xy_cm": _cm(_rms(rows, "window_m", slice(0, 2))),
        "single_z_cm": _cm(_rms(rows, "window_m", slice(2, 3))) if scene.room.is_3d else None,
        "published_fix_xy_cm": _cm(_rms(published, "fix_m", slice(0, 2))),
    }


def _cm(v: float | None) -> float | None:
    return None if v is None else round(100 * v, 2)


def run_seed(room: str, seed: int, out: Path) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    truth, _, airframe = cf.field_airframe(room, seed, cf.AIRFRAME)
    script = cf.calibration_script(load_scene(room).room)
    cal_s = cf.script_duration_s(script)
    t0 = time.perf_counter()
    flight = SimulatedFlight(flight_script=script, duration_s=cal_s + 1, scene=room, seed=seed, **airframe)
    simulate_recording(out / "calibration.h5", flight)
    t_fit = time.perf_counter()
    cal, fit = cf.fit_recording(
        out / "calibration.h5", cf.CALIBRATION_MAX_WINDOWS, out / "calibration.json", cf.AIRFRAME_GROUPS
    )
    fit = fit | cf.calibration_error(truth, cal) | {"fit_wall_s": round(time.perf_counter() - t_fit, 1)}
    live = SimulatedFlight(
        flight_script=f"{script};{DEMO_SCRIPT}",
        duration_s=cal_s + LIVE_S,
        scene=room,
        seed=seed,
        plan_start_s=cal_s + 2,
        **airframe,
    )
    simulate_recording(out / "flight.h5", live)
    truth.save(out / "truth_calibration.json")
    files = {"nominal": None, "calibrated": out / "calibration.json", "truth": out / "truth_calibration.json"}
    rows = {name: replay(out / "flight.h5", room, f) for name, f in files.items()}
    return {
        "room": room,
        "seed": seed,
        "calibration": fit,
        "replays": rows,
        "wall_s": round(time.perf_counter() - t0, 1),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--room", default="room3d-5x5x3")
    p.add_argument("--seeds", default="0,1")
    p.add_argument("--out", default="out/airframe_replay")
    args = p.parse_args()
    torch.set_num_threads(1)
    for seed in [int(s) for s in args.seeds.split(",")]:
        result = run_seed(args.room, seed, Path(args.out) / f"{args.room}-seed{seed}")
        print(json.dumps(result), flush=True)


if __name__ == "__main__":
    main()
