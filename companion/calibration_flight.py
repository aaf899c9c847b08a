"""The calibration flight: what to fly, an airframe as built to fly it in, and the fit from its recording.

The world (`field_airframe`): every tolerance of `models.physics.field_truth.TOLERANCES` (or the
airframe's, `AIRFRAME`) drawn with a seed — microphone gains ±1 dB and phases ±5°, positions
±3 mm, encoder offsets ±5°, a source model ±3 dB / ±30°, γ 0.3–0.7 per wall, the room ±2 % —
while the companion keeps the nominal model; uncalibrated, that refuses or biases every window by
10–200 cm (benchmarks/bench_reality.py).

The calibration flight (`calibration_script`, 48 s): hover at each of `CALIBRATION_SPOTS` at three
azimuths, turning between them faster than the fit keeps (those windows are left out): the direct
path rides on the body and gives the airframe's nuisances from any spot, the spots and azimuths
separate the room's from them (models.physics.calibration; benchmarks/bench_reality.py flies
3 spots × 4 azimuths). In a 2-D room every spot is flown at `CALIBRATION_Z_M`; in a 3-D room the
spots alternate between the two heights of `CALIBRATION_HEIGHTS_3D_M`, neither at the room's
mid-height (where the floor's and the ceiling's absorption trade: benchmarks/RESULTS.md, cal3d).
`fit_recording` fits a calibration from what the companion recorded (`rotorloc calibrate`) from the
windows inside each hold (`holds`: still, and not next to a transition); in a 3-D room it gives
`calibrate` the flight controller's height of each window (`Window.height_m`, the barometer's as
the localizer's height prior has it: companion.height_prior) as its height prior, and refuses a
recording whose windows have none. The companion then loads the calibration
(`localizer.calibration`) and tracks its drift (`localizer.drift_tracking`). `rotorloc demo
--airframe` / `--field` fly it in the world of `field_airframe` before they localize
(companion.demo_field).
"""

from __future__ import annotations

import asyncio
import functools
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

CALIBRATION_LEAD_S = 6.0  # a hover first: the link, TIMESYNC and the plan settle before the first fitted hover
CALIBRATION_SPOTS = ((1.8, 3.0), (3.2, 2.0))  # (x, y) m, in the 5 m rooms with their 1.5 m margin
CALIBRATION_Z_M = 1.2  # the hover height in a 2-D room (its model has no height)
# 3-D rooms: spot k at CALIBRATION_HEIGHTS_3D_M[k % 2]. Never the room's mid-height, where the floor's
# and the ceiling's images are equally long and their absorption trades; two heights determine them
# 10–25 % better than one (benchmarks/RESULTS.md, "2026-12-17 (cal3d)", the Fisher bounds of
# `rotorloc eval nuisance --heights` by spot: "hover away from mid-height, at two heights where it can
# (1.2 and 1.8 m in a 3 m room)")
CALIBRATION_HEIGHTS_3D_M = (1.2, 1.8)
CALIBRATION_HOVER_S = 3.0  # at each azimuth: ≈ 8 windows of one period (0.34 s)
CALIBRATION_TURN_S = 3.0  # 120° in 3 s: faster than calibrate keeps (localize_cli, 5°/s)
CALIBRATION_MAX_WINDOWS = 6  # fitted (spread over the flight): ≈ 1–2 min of CPU at 2 spots × 3 azimuths
MAX_YAW_RATE_DEG_S = 5.0  # the calibration's model is the still drone's: a window turning faster is left out
STILL_SPEED_M_S = 0.02  # … or moving faster (< 7 mm over a window; the hover condition allows 5 cm/s)
# The airframe's build tolerances (field_truth.TOLERANCES): what the default demo draws and its
# calibration fits (the groups of nuisance_bound.GROUPS) — the microphones' complex gains and the
# encoders, the worst of the table uncalibrated (±1 dB: every window refused). The source
# model, the walls, the microphones' positions and the room's size need a longer flight than the
# demo's (benchmarks/RESULTS.md: 6–7 windows at 20 dB leave a later window 13–35 cm off).
AIRFRAME = ("mic gain ±1 dB", "mic phase ±5°", "encoder ±5°")
AIRFRAME_GROUPS = ("mic_gain", "mic_phase", "rotor_phase")
HOLD_GAP_PERIODS = 1.5  # windows further apart than this (a refusal, a plan stop between) are not one hold


def calibration_heights(room: Any = None) -> tuple[float, ...]:
    """The heights the spots are flown at, by spot (cycled): `CALIBRATION_HEIGHTS_3D_M` in a 3-D
    `room` (sim.room.Room), else `CALIBRATION_Z_M`; ValueError when one is not inside the room."""
    if room is None or not room.is_3d:
        return (CALIBRATION_Z_M,)
    outside = [z for z in CALIBRATION_HEIGHTS_3D_M if not room.floor_m < z < room.ceiling_m]
    if outside:
        raise ValueError(
            f"calibration heights {outside} m are not between the room's floor ({room.floor_m:g} m) "
            f"and ceiling ({room.ceiling_m:g} m)"
        )
    return CALIBRATION_HEIGHTS_3D_M


def calibration_script(room: Any = None) -> str:
    """The flight script of the calibration segment (sim.mock_fc.flight) in `room` (sim.room.Room;
    None: a 2-D room): spot k at `calibration_heights(room)[k]`, the same duration in 2-D and 3-D."""
    heights = calibration_heights(room)
    parts = [f"hover:{CALIBRATION_LEAD_S:g}"]
    for spot, (x, y) in enumerate(CALIBRATION_SPOTS):
        parts.append(f"move:{x},{y},{heights[spot % len(heights)]:g}:3")
        for k in range(3):
            parts.append(f"hover:{CALIBRATION_HOVER_S:g}")
            if k < 2:
                parts.append(f"yaw:{120 * (k + 1)}:{CALIBRATION_TURN_S:g}")
        parts.append(f"yaw:0:{CALIBRATION_TURN_S:g}")
    return ";".join(parts)


def script_duration_s(script: str) -> float:
    from rotorloc.sim.mock_fc.flight import parse_script

    return sum(s.duration_s for s in parse_script(script))


def field_airframe(room: str, seed: int, kinds: tuple[str, ...] | None = None) -> tuple[Any, Any, dict[str, Any]]:
    """(the truth `Calibration`, the world's scene, the `WorldConfig` fields of its microphones and
    encoders), `kinds` of `field_truth.TOLERANCES` drawn (default all of them)."""
    from rotorloc.models.physics.field_truth import TOLERANCES, drawn_tolerances
    from rotorloc.sim.config import load_scene

    base = load_scene(room)
    truth = drawn_tolerances(base, np.random.default_rng(seed), TOLERANCES if kinds is None else kinds)
    world = {
        "mic_gains": tuple(complex(g) for g in truth.mic_gains()),
        "encoder_offset_rad": tuple(truth.rotor_phase_rad),
    }
    return truth, truth.scene_for(base), world


def is_still(w: Any) -> bool:
    """The window was flown as the calibration's model has it: neither turning nor moving."""
    return abs(w.yaw_rate_rad_s) <= math.radians(MAX_YAW_RATE_DEG_S) and w.speed_m_s <= STILL_SPEED_M_S


def holds(windows: list, period_s: float) -> list[list]:
    """The still windows in runs one plan period apart, each run without its first and last window:
    a window at the edge of a hold is next to a turn, a move, a plan start or stop or a refused
    window, and what was heard there need not be what the telemetry says (measured, the demo's
    recording: χ²/dof 20–25 of the truth's own model on the last window before a move, ≈ 1 inside)."""
    runs: list[list] = []
    for w in sorted(windows, key=lambda w: w.fc_start_s):
        if not is_still(w):
            runs.append([])
        elif runs and runs[-1] and w.fc_start_s - runs[-1][-1].fc_start_s <= HOLD_GAP_PERIODS * period_s:
            runs[-1].append(w)
        else:
            runs.append([w])
    return [r[1:-1] for r in runs if len(r) > 2]


def calibration_windows(windows: list, period_s: float, max_windows: int) -> list:
    """At most `max_windows` windows for the fit, spread over the holds (each spot and azimuth
    flown), from the middle of each: the fit's identifiability is in the spots and azimuths, not
    in more windows of one hover."""
    found = holds(windows, period_s)
    if not found:
        return []
    per = max(1, max_windows // len(found))
    chosen = []
    for h in found:
        k = min(per, len(h))
        chosen.append([h[(i + 1) * len(h) // (k + 1)] for i in range(k)])
    if len(chosen) > max_windows:  # fewer windows than holds: holds spread over the flight
        chosen = [chosen[i] for i in np.linspace(0, len(chosen) - 1, max_windows).round().astype(int)]
    return [w for ws in chosen for w in ws]


def window_heights(windows: list, room: Any, source: str) -> np.ndarray | None:
    """The flight controller's heights of the fitted `windows` (B,) m, `calibrate`'s `heights_m`, in
    a 3-D `room`; None in a 2-D one. ValueError naming the windows without one."""
    if not room.is_3d:
        return None
    heights = np.array([w.height_m for w in windows], dtype=np.float64)
    missing = [w.fc_start_s for w, h in zip(windows, heights, strict=True) if not math.isfinite(h)]
    if missing:
        at = ", ".join(f"{t:.2f}" for t in missing[:3]) + (" …" if len(missing) > 3 else "")
        raise ValueError(
            f"{source}: a 3-D calibration needs the flight controller's height of each window (its height "
            f"prior), and {len(missing)} of the {len(windows)} windows to fit have none (FC {at} s: no "
            "LOCAL_POSITION_NED or ALTITUDE height then)"
        )
    return heights


def fit_recording(
    path: str | Path, max_windows: int, out: str | Path, groups: tuple[str, ...] | None = None
) -> tuple[Any, dict[str, Any]]:
    """The calibration of a recorded calibration flight (its held windows, `max_windows` of them
    spread over the holds, in a 3-D room with their flight controller's heights: `window_heights`),
    fitting `groups` (default `calibrate`'s), written to `out`; raises `RecordingError` or
    `ValueError` saying what is wrong."""
    import torch
    from rotorloc.companion import offline
    from rotorloc.companion.recording import load
    from rotorloc.models.estimators import build_estimator
    from rotorloc.models.physics.calibration import CalibrationConfig, calibrate
    from rotorloc.sim.config import load_scene

    rec = load(path)
    windows: list = []
    asyncio.run(offline.replay(rec, None, windows=windows))
    cfg = offline.config_of(rec)
    scene = load_scene(cfg.localizer.scene)
    chosen = calibration_windows(windows, scene.period_s, max_windows)
    held = sum(len(h) for h in holds(windows, scene.period_s))
    if len(chosen) < 2:
        raise ValueError(
            f"{rec.path} has {held} windows inside a hold of {len(windows)} (the plan must run while the drone "
            f"hovers still, turning slower than {MAX_YAW_RATE_DEG_S:g}°/s, for at least 3 windows at a time)"
        )
    heights = window_heights(chosen, scene.room, str(rec.path))
    sig = torch.as_tensor(np.stack([w.signals for w in chosen]))
    ph = torch.as_tensor(np.stack([w.phases for w in chosen]))
    az = torch.as_tensor([w.azimuth_rad for w in chosen])
    t0 = time.perf_counter()
    ccfg = CalibrationConfig() if groups is None else CalibrationConfig(body_groups=groups, joint_groups=groups)
    build = functools.partial(build_estimator, "ml")  # scene → the ML localizer of stage 2
    cal, _ = calibrate(scene, sig, ph, az, build, cfg.localizer.scene, ccfg, heights_m=heights)
    cal.save(out)
    joint = cal.fit["joint"]
    return cal, {
        "windows_recorded": len(windows),
        "windows_held": held,
        "windows_fitted": len(chosen),
        "heights_m": None if heights is None else [round(float(h), 3) for h in heights],
        "converged": bool(joint["converged"]),
        "chi2_per_dof": float(joint["chi2_per_dof"]),
        "fit_s": round(time.perf_counter() - t0, 1),
        "file": str(out),
    }


def calibration_error(truth: Any, cal: Any) -> dict[str, float]:
    """How far the fit is from the drawn airframe (the gauges — microphone 0, rotor 0 — are the references)."""
    dg = (cal.mic_gain_db - cal.mic_gain_db[0]) - (truth.mic_gain_db - truth.mic_gain_db[0])
    dr = np.angle(np.exp(1j * ((cal.rotor_phase_rad - cal.rotor_phase_rad[0]) - truth.rotor_phase_rad)))
    return {"mic_gain_db_max": float(np.abs(dg).max()), "encoder_deg_max": float(np.degrees(np.abs(dr)).max())}
