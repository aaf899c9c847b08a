"""The commanded rotor phase φ_cmd(t) of the flight controller, per rotor, in world time.

Modes, all continuous in φ (so the shaft-angle loop never sees a phase step):

- hold:   φ_cmd = φ_h                                      (nominal rate: φ̇ = 0)
- ramp:   from φ_h at t_a to φ_h + Δ at the plan start t_s, raised cosine
          φ_h + Δ(1 − cos(π u))/2, u = (t − t_a)/(t_s − t_a); peak φ̈ = Δπ²/(2(t_s−t_a)²)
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

from sim.modulation import phase, phase_rate


def min_ramp_time_s(delta_rad: np.ndarray, accel_limit_rad_s2: float) -> float:
    """Shortest raised-cosine ramp over Δ within |φ̈| ≤ α: T = π √(|Δ| / (2α))."""
    return math.pi * math.sqrt(
        float(np.max(np.abs(delta_rad), initial=0.0)) / (2 * accel_limit_rad_s2)
    )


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
        d = self.delta_rad[:, None]
        span = max(self.t_start - self.t_activate, 1e-9)
        u = np.clip((t - self.t_activate) / span, 0.0, 1.0)[None, :]
        ramp_phi = phi + d * (1 - np.cos(np.pi * u)) / 2
        ramp_rate = d * np.pi / (2 * span) * np.sin(np.pi * u)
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
        phi_now, _ = self.at(np.array([t_now]))
        self.hold_rad = phi_now[:, 0]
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
