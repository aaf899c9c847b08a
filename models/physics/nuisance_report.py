"""`rotorloc eval nuisance`: what each airframe/room uncertainty costs, and what calibration recovers.

The bound (`nuisance_bound`) on three questions, in one Markdown report:
1. one window, the nuisance unknown: the position bound with each group free against all known;
2. a calibration flight (hover at a few spots, a slow yaw turn at each) at unknown positions:
   the bound on each nuisance it determines, the rank of its information (identifiability)
   for flights with fewer spots or azimuths, and
3. the position bound of a later window that knows the nuisances only to that precision;
4. in flight, with the drifting nuisances tracked (`drift.steady_state_bound`): what tracking costs
   (2-D scenes: the tracker's model is the plane's).

In a 3-D scene (`--scene room3d-5x5x3`) the windows hover at `HOVER_Z_M` (or `--heights`, by
spot: at the room's mid-height the floor's and the ceiling's absorption trade), the position is
(x, y, z), and the nuisances include every surface's absorption at 125 and 250 Hz (floor and
ceiling too: which of them a flight determines is the identifiability table's question), the
microphones' heights and the room's height; the speed of sound is a nuisance in both.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch
from rotorloc.models.physics.drift import DRIFTING, DriftConfig, steady_state_bound
from rotorloc.models.physics.nuisance_bound import (
    ALL_GROUPS,
    calibration_information,
    hybrid_position_bound_m,
    identifiability,
    nuisance_jacobian,
    position_bound_m,
    std_of,
)
from rotorloc.sim.config import load_scene
from rotorloc.sim.dataset import modulation_phases

NP_TO_DB = 20 / math.log(10)
HOVER_Z_M = 1.5  # 3-D scenes: the calibration flight's height


def _unit(name: str, value: float) -> str:
    if name.startswith(("mic_gain", "source_amp")):
        return f"{value * NP_TO_DB:.4f} dB"
    if name.startswith(("mic_phase", "rotor_phase", "source_phase")):
        return f"{math.degrees(value):.4f}°"
    if name.startswith("mic_position"):
        return f"{1e3 * value:.4f} mm"
    if name.startswith(("room_scale", "sound_speed")):
        return f"{100 * value:.4f} %"
    if name.startswith("surface_absorption"):
        return f"{value:.5f} (energy absorption)"
    return f"{value:.5f}"


def nuisance_report(
    scene_name: str = "reference",
    modulation: str = "slow_sine",
    snr_db: float = 30.0,
    spots_m: tuple[tuple[float, float], ...] = ((1.6, 1.6), (3.4, 2.5), (2.2, 3.6)),
    azimuths: int = 8,
    out: str | Path = "reports/eval/nuisance.md",
    command: str = "rotorloc eval nuisance",
    heights_m: tuple[float, ...] = (HOVER_Z_M,),
) -> Path:
    """`heights_m` (3-D scenes): spot k hovers at heights_m[k mod len] — one height, or several
    (what the floor's and ceiling's bounds say the flight must contain)."""
    scene = load_scene(scene_name)
    phases = modulation_phases(modulation, scene)
    if phases is None:
        phases = torch.zeros(scene.drone.n_rotors, scene.period_samples, dtype=torch.float64)
    az = np.linspace(0, 2 * math.pi, azimuths, endpoint=False)
    if any(not (scene.room.floor_m < h < scene.room.ceiling_m) for h in heights_m if scene.room.is_3d):
        raise ValueError(f"heights {heights_m} m: every one must lie between the floor and the ceiling")
    z = [(heights_m[k % len(heights_m)],) if scene.room.is_3d else () for k in range(len(spots_m))]
    poses = torch.tensor([[x, y, *z[k], a] for k, (x, y) in enumerate(spots_m) for a in az], dtype=torch.float64)
    groups_all = tuple(g for g in ALL_GROUPS if g != ("wall_gamma" if scene.room.is_3d else "surface_absorption"))
    jac = nuisance_jacobian(scene, poses, phases.double(), groups_all)
    fisher = jac.fisher(snr_db)
    d = jac.n_pos
    position = list(range(d))
    known = position_bound_m(fisher, position, d)
    lines = [
        f"Command: `{command}` — scene `{scene_name}`, modulation `{modulation}`, sensor SNR {snr_db:g} dB, "
        f"{len(spots_m)} hover spots × {azimuths} azimuths (a yaw turn)"
        + (f" at heights {', '.join(f'{h:g}' for h in heights_m)} m (by spot)" if scene.room.is_3d else "")
        + ". Bounds from the Fisher information "
        "(models/physics/nuisance_bound.py); gauges fixed: microphone 0 is the gain/phase reference, rotor 0 "
        "the shaft-phase reference.",
        "",
        "## One window, nuisance unknown",
        "",
        "| free in the fit | median single-window RMS bound (cm) | × all known |",
        "|---|---|---|",
    ]
    base = float(known.median())
    for groups in [(), *((g,) for g in groups_all), groups_all]:
        b = float(position_bound_m(fisher, jac.columns(groups), d).median())
        label = "nothing (all known)" if not groups else ("all of them" if groups == groups_all else groups[0])
        lines.append(f"| {label} | {100 * b:.2f} | {b / base:.2f} |")
    keep = jac.columns(groups_all)
    names = [jac.names[i] for i in keep[d:]]
    lines += [
        "",
        "## What the calibration flight must contain",
        "",
        "| flight | windows | parameters | rank | condition number | least-determined direction |",
        "|---|---|---|---|---|---|",
    ]
    n_az = azimuths
    flights = {
        "1 spot, 1 azimuth": [0],
        f"1 spot, {n_az} azimuths": list(range(n_az)),
        f"{len(spots_m)} spots, 1 azimuth each": [k * n_az for k in range(len(spots_m))],
        f"{len(spots_m)} spots, {n_az} azimuths each": list(range(len(poses))),
    }
    for label, idx in flights.items():
        ident = identifiability(calibration_information(fisher[idx], keep, d), names)
        weakest = ", ".join(f"{k} {v:+.2f}" for k, v in ident["weakest_direction"].items())
        lines.append(
            f"| {label} | {len(idx)} | {ident['parameters']} | {ident['rank']} | {ident['condition']:.3g} | {weakest} |"
        )
    info = calibration_information(fisher, keep, d)
    std = std_of(info, names)
    after = hybrid_position_bound_m(fisher, keep, info, d)
    lines += [
        "",
        f"## After the full flight ({len(poses)} windows): the bound on each nuisance",
        "",
        "| parameter | standard deviation bound |",
        "|---|---|",
        *(f"| {n} | {_unit(n, v)} |" for n, v in std.items()),
        "",
        f"A later window that knows the nuisances to this precision: median position bound "
        f"{100 * float(after.median()):.2f} cm against {100 * base:.2f} cm with everything known "
        f"(× {float(after.median()) / base:.3f}).",
    ]
    if scene.room.is_3d:
        lines += ["", "The in-flight drift bound (models/physics/drift.py) is the plane's: not computed in 3-D."]
        return _write(out, lines)
    drift_cfg = DriftConfig()
    drift = steady_state_bound(scene, poses, phases.double(), snr_db, drift_cfg)
    rates = dict(zip(DRIFTING, drift_cfg.rates(), strict=True))
    lines += [
        "",
        "## In flight: drift tracked from the windows localized (models/physics/drift.py)",
        "",
        "Random walks at the tracker's assumed rates per √s (not measured): "
        + ", ".join(f"{g} {_unit(g, v)}" for g, v in rates.items())
        + f"; one window per {scene.period_s * 1e3:.0f} ms.",
        "",
        "| drifting nuisances (microphone gains and phases, shaft phases, γ) | median position bound (cm) |",
        "|---|---|",
        f"| known | {100 * drift['known_m']:.2f} |",
        f"| tracked (the stationary Kalman covariance) | {100 * drift['tracked_m']:.2f} |",
        f"| free in every window (no tracking) | {100 * drift['free_m']:.2f} |",
        "",
        "The tracker's stationary standard deviation (largest of each group): "
        + ", ".join(f"{g} {_unit(g, v)}" for g, v in drift["steady_std"].items())
        + ".",
    ]
    return _write(out, lines)


def _write(out: str | Path, lines: list[str]) -> Path:
    path = Path(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")
    return path
