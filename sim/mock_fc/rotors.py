"""Four rotors whose shaft angles follow the commanded phase through the shaft-angle loop.

Rotor r turns along its own spin through θ_r(t) = ∫ Ω_b,r dt + φ_r(t), with Ω_b,r the base
rate (Ω nominal, Ω_c of the running plan, sim.limits) and φ_r the *realized* phase: the
response of the shaft-angle control loop (sim.phase_loop.ShaftAngleLoop, with its
tracking error and coloured noise) to the commanded phase of the firmware core
(sim.mock_fc.module.CommandView: ψ_cmd, the integral of the speed deviation it commands).
The bank is stepped at the loop's fixed rate by world time, and keeps a short history so
that anything reading the world (telemetry now, the simulated microphones next) sees one
consistent state.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from rotorloc.sim.constants import HOVER_SHAFT_RATE_RAD_S
from rotorloc.sim.mock_fc.module import CommandView


@dataclass(frozen=True)
class RotorState:
    t: float  # world time (s)
    angle_rad: np.ndarray  # (R,) θ_r, unwrapped
    rate_rad_s: np.ndarray  # (R,) dθ_r/dt
    phase_rad: np.ndarray  # (R,) realized φ_r relative to the nominal angle Ω t
    phase_cmd_rad: np.ndarray  # (R,) commanded φ_r


class RotorBank:
    def __init__(
        self,
        command: CommandView,
        base_rate: Callable[[float], np.ndarray],
        dt_s: float = 1e-3,
        noise_std_rad: float = 0.002,
        seed: int = 0,
        history_s: float = 2.0,
        rate_window_s: float = 0.01,
        nominal_rate_rad_s: float = HOVER_SHAFT_RATE_RAD_S,
    ):
        from rotorloc.sim.phase_loop import ShaftAngleLoop

        self.command = command
        self.base_rate = base_rate
        self.dt_s = dt_s
        self.nominal_rate_rad_s = nominal_rate_rad_s
        n = command.n_rotors
        self.loop = ShaftAngleLoop(n_rotors=n, dt_s=dt_s, noise_std_rad=noise_std_rad, seed=seed)
        self._t = 0.0
        self._base_angle = np.zeros(n)  # ∫ Ω_b dt
        self._phase = np.zeros(n)
        self._prev_phase = np.zeros(n)
        self._cmd = np.zeros(n)
        self.history: deque[RotorState] = deque(maxlen=max(1, int(history_s / dt_s)))
        # Shaft rate as an ESC measures it: angle advanced over a short window, not the
        # per-step difference (which would amplify the loop's phase noise by 1/dt).
        self._rate_lag = max(1, int(round(rate_window_s / dt_s)))
        self._angles: deque[np.ndarray] = deque(maxlen=self._rate_lag + 1)

    @property
    def t(self) -> float:
        return self._t

    def advance_to(self, t: float) -> None:
        """Step the loop at dt_s until world time reaches t (at most 1 s per call, in bulk)."""
        n_steps = int(math.floor((t - self._t) / self.dt_s + 1e-9))
        if n_steps <= 0:
            return
        n_steps = min(n_steps, int(round(1.0 / self.dt_s)))
        times = self._t + self.dt_s * np.arange(1, n_steps + 1)
        cmd, _ = self.command.at(times)  # (R, n)
        # ψ_cmd is an angle, wrapped to (−π, π] (firmware/src/rlc_plan.c), and the hover correction
        # walks it steadily; the shaft follows it the short way round, continued from the last
        # step's: read as a number, each wrap was a 2π step the loop chased at up to 5× the hover
        # rate (measured: 710 rad/s for 10 ms, 43 s into a calibration flight).
        cmd = np.unwrap(np.concatenate([self._cmd[None], cmd.T]), axis=0)[1:]  # (n, R)
        phase = self.loop.step_block(cmd)  # (n, R)
        base_rate = np.stack([self.base_rate(float(x)) for x in times])  # (n, R)
        base = np.cumsum(np.concatenate([self._base_angle[None], base_rate * self.dt_s]), 0)[1:]  # ∫ Ω_b dt
        angle = base + phase
        # the shaft rate over the last `_rate_lag` steps (state()), at every step
        past = np.array(self._angles).reshape(-1, len(self._phase))
        seen = np.concatenate([past, angle])
        k = np.arange(len(past), len(seen))
        first = np.maximum(k - self._rate_lag, 0)
        span = (k - first)[:, None]
        prev_phase = np.concatenate([self._phase[None], phase[:-1]])
        rate = np.where(
            span > 0,
            (seen[k] - seen[first]) / (np.maximum(span, 1) * self.dt_s),
            base_rate + (phase - prev_phase) / self.dt_s,
        )
        nominal = self.nominal_rate_rad_s * times[:, None]
        for i in range(n_steps):
            self.history.append(RotorState(float(times[i]), angle[i], rate[i], angle[i] - nominal[i], cmd[i]))
        self._angles.extend(angle[-self._rate_lag - 1 :])
        self._prev_phase = prev_phase[-1]
        self._phase, self._base_angle, self._cmd, self._t = phase[-1], base[-1], cmd[-1], float(times[-1])

    def state(self) -> RotorState:
        angle = self._base_angle + self._phase
        if len(self._angles) > 1:
            rate = (self._angles[-1] - self._angles[0]) / ((len(self._angles) - 1) * self.dt_s)
        else:
            rate = self.base_rate(self._t) + (self._phase - self._prev_phase) / self.dt_s
        return RotorState(self._t, angle, rate, angle - self.nominal_rate_rad_s * self._t, self._cmd.copy())
