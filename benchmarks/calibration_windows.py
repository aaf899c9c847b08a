"""Each window of a demo's calibration recording against the world's own model at the true pose.

`rotorloc demo` (a calibrated world) records its calibration segment to `out/demo_calibration.h5`
with the truth; this replays it through the companion's window builder (`offline.replay`) and
prints, per window, the χ²/dof of the drawn truth's model (`field_airframe(room, seed, kinds)`:
the world's airframe, the true pose from the recording) against what the companion cut — ≈ 1
where the window is what its telemetry says, ≫ 1 where the audio and the telemetry disagree
(a transition inside the window, a misaligned clock) — and whether `calibration_flight.holds`
keeps it for the fit.

    python benchmarks/calibration_windows.py out/demo_calibration.h5 [--room reference] [--seed 0]
        [--world airframe|field]
"""

from __future__ import annotations

import argparse
import asyncio
import math

import numpy as np
import torch
from rotorloc.companion import calibration_flight as cf
from rotorloc.companion import offline
from rotorloc.companion.demo_field import WORLDS
from rotorloc.companion.recording import load
from rotorloc.models.physics import calibration as C
from rotorloc.sim.config import load_scene


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("recording")
    ap.add_argument("--room", default="reference")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--world", choices=["airframe", "field"], default="airframe")
    args = ap.parse_args()
    rec = load(args.recording)
    wins: list = []
    asyncio.run(offline.replay(rec, None, windows=wins))
    base = load_scene(offline.config_of(rec).localizer.scene)
    truth, _, _ = cf.field_airframe(args.room, args.seed, WORLDS[args.world])
    held = {id(w) for h in cf.holds(wins, base.period_s) for w in h}
    ccfg = C.CalibrationConfig()
    sig = torch.as_tensor(np.stack([w.signals for w in wins])).double()
    ph = torch.as_tensor(np.stack([w.phases for w in wins])).double()
    x, nv = C._measure(base, sig, ph, ccfg)
    d, span = base.room.dim, sig.shape[-1] / base.model_rate_hz
    chi2 = []
    print("window  fc_s     x, y (truth)   azimuth°  yaw rate°/s  speed m/s  held  χ²/dof")
    for i, w in enumerate(wins):
        tp = [float(np.interp(w.fc_start_s + span / 2, rec.truth_fc_s, rec.truth_pose[:, k])) for k in range(3)]
        pose = torch.tensor([tp[:d] + [w.azimuth_rad]], dtype=torch.float64)
        c = C._cost_only(base, truth, ph[i : i + 1], pose, False, ccfg, x[i : i + 1], nv[i : i + 1])
        chi2.append(c / (2 * x[i : i + 1].numel()))
        print(
            f"{i:6d}  {w.fc_start_s:7.3f}  {tp[0]:.2f}, {tp[1]:.2f}  {math.degrees(w.azimuth_rad):8.1f}  "
            f"{math.degrees(w.yaw_rate_rad_s):11.1f}  {w.speed_m_s:9.3f}  {'yes' if id(w) in held else 'no':4}  "
            f"{chi2[-1]:.2f}"
        )
    kept = [c for w, c in zip(wins, chi2, strict=True) if id(w) in held]
    print(
        f"{len(wins)} windows, χ²/dof median {np.median(chi2):.2f}, max {max(chi2):.2f}; held {len(kept)}: "
        f"median {np.median(kept) if kept else math.nan:.2f}, max {max(kept) if kept else math.nan:.2f}"
    )


if __name__ == "__main__":
    main()
