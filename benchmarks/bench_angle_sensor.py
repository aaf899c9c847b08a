"""What a board without angle sensing costs: the drift of the integrated-eRPM angle.

Flies the mock flight controller on a stepped clock (no sockets, deterministic) with each
angle sensor of sim.mock_fc.angle_sensor — the 14-bit encoder and bidirectional DShot
(MOT_POLE_COUNT 14) — in hover and under the slow_sine plan, and prints, per rotor, the
reported angle's error against the simulator's true angle: its mean, its spread and its
drift rate (a line fitted over the run).

    .venv/bin/python benchmarks/bench_angle_sensor.py [--seconds 10]
"""

from __future__ import annotations

import argparse
import math

import numpy as np
from rotorloc.sim.mock_fc.angle_sensor import AngleSensorConfig
from rotorloc.sim.mock_fc.clock import WorldClock
from rotorloc.sim.mock_fc.server import MockFcConfig, MockFlightController
from rotorloc.sim.presets import slow_sine

MESSAGE_DT_S = 0.02  # ROTORLOC_ROTOR_PHASE at its default 50 Hz


def errors(kind: str, plan: bool, seconds: float) -> tuple[np.ndarray, np.ndarray]:
    """(times (n,), unwrapped reported − true angle (n, R)) over `seconds` of flight."""
    clock = WorldClock(real_time=False)
    fc = MockFlightController(MockFcConfig(angle_sensor=AngleSensorConfig(kind=kind)), clock)
    if plan:
        p = slow_sine()
        fc.contract.command.activate(0.0, None, np.asarray(p.beta), np.zeros(len(p.beta)), p.period_s)
    times, errs = [], []
    for _ in range(int(seconds / MESSAGE_DT_S)):
        clock.advance(MESSAGE_DT_S)
        fc.rotors.advance_to(clock.now())
        msg, state = fc.build_message("ROTORLOC_ROTOR_PHASE"), fc.rotors.state()
        times.append(state.t)
        errs.append(np.remainder(np.array(msg.angle) - state.angle_rad + math.pi, 2 * math.pi) - math.pi)
    return np.array(times), np.unwrap(np.array(errs), axis=0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    args = ap.parse_args()
    print(f"reported − true shaft angle over {args.seconds:g} s, per rotor (mrad; drift mrad/s)")
    for kind in ("encoder", "erpm"):
        for plan in (False, True):
            t, e = errors(kind, plan, args.seconds)
            drift = np.polyfit(t, e, 1)[0]
            resid = e - (np.outer(t, drift) + (e - np.outer(t, drift)).mean(axis=0))
            label = f"{kind:8s} {'slow_sine' if plan else 'hover':9s}"
            print(
                f"{label} mean {np.round(e.mean(axis=0) * 1e3, 1).tolist()}  "
                f"spread {np.round(resid.std(axis=0) * 1e3, 2).tolist()}  "
                f"drift {np.round(drift * 1e3, 1).tolist()}"
            )


if __name__ == "__main__":
    main()
