"""The commanded rotor phase φ_cmd(t) of the flight controller, per rotor, in world time.

Modes, all continuous in φ (so the shaft-angle loop never sees a phase step):

- hold:   φ_cmd = φ_h                                      (nominal rate: φ̇ = 0)
- ramp:   from (φ_h, φ̇ = 0) at t_a to the plan's start state (φ_h + Δ, φ̇_plan(0) = Σ_k β_rk)
          at t_s: the cubic Hermite segment matching both, so φ and φ̇ are continuous; its
          |φ̈| is largest at an end, and the ramp is made long enough to keep it ≤ α
- plan:   φ_h + Δ + Σ_k β_rk (T_p/2πk) sin(2πk(t − t_s)/T_p)      (paper eq. 6 with T_p/2πk)
- brake:  after a stop at t_b with rate v: φ̇ decays to 0 at the acceleration limit α,
          φ = φ_b + v u − ½ sgn(v) α u² for u = t − t_b ≤ |v|/α, then hold.

Δ_r is the plan's constant offset c_r taken the short way round from φ_h (mod 2π).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from rotorloc.sim.modulation import phase, phase_rate


def _hermite_coeffs(
    delta: np.ndarray, v0: np.ndarray, v1: np.ndarray, span: float
) -> tuple[np.ndarray, np.ndarray]:
    """a2, a3 of φ = φ_h + v0 s + a2 s² + a3 s³ from (0, v0) to (Δ, v1) over `span` seconds."""
    a2 = (3 * delta / span - 2 * v0 - v1) / span
    a3 = (v0 + v1 - 2 * delta / span) / span**2
    return a2, a3


def ramp_peak_accel(delta: np.ndarray, v0: np.ndarray, v1: np.ndarray, span: float) -> float:
    """max |φ̈| of the Hermite ramp (φ̈ is linear in time, so an end holds the maximum)."""
    a2, a3 = _hermite_coeffs(delta, v0, v1, span)
    return float(np.max(np.maximum(np.abs(2 * a2), np.abs(2 * a2 + 6 * a3 * span)), initial=0.0))


def min_ramp_time_s(
    delta_rad: np.ndarray,
    v_start_rad_s: np.ndarray,
    v_end_rad_s: np.ndarray,
    accel_limit_rad_s2: float,
) -> float:
    """Shortest Hermite ramp (0 → Δ, rate v_start → v_end) with |φ̈| ≤ α (5 % steps from 1 ms)."""
    span = 1e-3
    while ramp_peak_accel(delta_rad, v_start_rad_s, v_end_rad_s, span) > accel_limit_rad_s2:
        span *= 1.05
    return span


@dataclass
class PhaseCommand:
    n_rotors: int
    accel_limit_rad_s2: float
    mode: str = "hold"
    hold_rad: np.ndarray | None = None
    delta_rad: np.ndarray | None = None
    beta: np.ndarray | None = None  # (R, K)
    period_s: float = 1.0
    t_activate: float = 0.0
    t_start: float = 0.0
    t_brake: float = 0.0
    brake_rate: np.ndarray | None = None
    start_rate: np.ndarray | None = None  # φ̇ at activation (non-zero when re-planning)

    def __post_init__(self) -> None:
        if self.hold_rad is None:
            self.hold_rad = np.zeros(self.n_rotors)

    def at(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(φ_cmd, φ̇_cmd), each (R, T), at world times t (T,)."""
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        R = self.n_rotors
        phi = np.repeat(self.hold_rad[:, None], t.size, axis=1)
        rate = np.zeros((R, t.size))
        if self.mode == "hold":
            return phi, rate
        if self.mode == "brake":
            v = self.brake_rate[:, None]
            u = np.clip(t - self.t_brake, 0.0, None)[None, :]
            u_stop = np.abs(v) / self.accel_limit_rad_s2
            uu = np.minimum(u, u_stop)
            a = np.sign(v) * self.accel_limit_rad_s2
            return phi + v * uu - 0.5 * a * uu**2, v - a * uu
        # ramp then plan
        span = max(self.t_start - self.t_activate, 1e-9)
        v0 = self.start_rate[:, None]
        a2, a3 = _hermite_coeffs(self.delta_rad, self.start_rate, self.beta.sum(axis=1), span)
        sr = np.clip(t - self.t_activate, 0.0, span)[None, :]
        ramp_phi = phi + v0 * sr + a2[:, None] * sr**2 + a3[:, None] * sr**3
        ramp_rate = v0 + 2 * a2[:, None] * sr + 3 * a3[:, None] * sr**2
        d = self.delta_rad[:, None]
        in_plan = t >= self.t_start
        if np.any(in_plan):
            tau = torch.from_numpy(t[in_plan] - self.t_start)
            b = torch.from_numpy(self.beta)
            ramp_phi[:, in_plan] = phi[:, in_plan] + d + phase(b, tau, self.period_s).numpy()
            ramp_rate[:, in_plan] = phase_rate(b, tau, self.period_s).numpy()
        return ramp_phi, ramp_rate

    def activate(
        self,
        t_now: float,
        t_start: float,
        beta: np.ndarray,
        offset_rad: np.ndarray,
        period_s: float,
    ) -> None:
        phi_now, rate_now = self.at(np.array([t_now]))
        self.hold_rad, self.start_rate = phi_now[:, 0], rate_now[:, 0]
        self.delta_rad = np.remainder(offset_rad - self.hold_rad + math.pi, 2 * math.pi) - math.pi
        self.beta = np.asarray(beta, dtype=np.float64)
        self.period_s = period_s
        self.t_activate, self.t_start = t_now, t_start
        self.mode = "plan"

    def brake(self, t_now: float) -> None:
        phi_now, rate_now = self.at(np.array([t_now]))
        self.hold_rad, self.brake_rate = phi_now[:, 0], rate_now[:, 0]
        self.t_brake = t_now
        self.mode = "brake"

    def state(self, t: float) -> str:
        if self.mode == "plan":
            return "ACTIVE" if t >= self.t_start else "ARMED"
        return "NOMINAL"
