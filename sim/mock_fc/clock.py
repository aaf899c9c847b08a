"""One clock for the simulated world, and the flight controller's view of it.

World time t (s) starts at 0 when the world is created. In real-time mode it follows the
host's monotonic clock (scaled by `rate`); in stepped mode it moves only by `advance()`.
Everything in the world — pose, rotor angles, what the microphones hear — is a function of
t. The flight controller's boot clock is a drifting view of the same time:

    t_fc = (t + boot_offset_s) · (1 + drift_ppm·1e-6)

so a companion's TIMESYNC estimate can be checked against known offset and drift.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field


@dataclass
class WorldClock:
    real_time: bool = True
    rate: float = 1.0  # world seconds per host second (real-time mode)
    fc_boot_offset_s: float = 5.0  # FC booted this long before the world started
    fc_drift_ppm: float = 0.0  # FC crystal error relative to world time
    host_clock: Callable[[], float] = time.monotonic
    wall_clock: Callable[[], float] = time.time  # UTC seconds: MAVLink signing timestamps
    _t0_host: float = field(init=False)
    _t_stepped: float = field(init=False, default=0.0)

    def __post_init__(self) -> None:
        if not self.rate > 0:
            raise ValueError(f"world clock rate must be > 0, got {self.rate}")
        if self.fc_boot_offset_s < 0:
            raise ValueError(f"fc_boot_offset_s must be ≥ 0 (time since FC boot), got {self.fc_boot_offset_s}")
        self._t0_host = self.host_clock()

    def now(self) -> float:
        """World time t in seconds."""
        if self.real_time:
            return (self.host_clock() - self._t0_host) * self.rate
        return self._t_stepped

    def advance(self, dt_s: float) -> float:
        """Stepped mode only: move world time forward by `dt_s`; returns the new t."""
        if self.real_time:
            raise RuntimeError("advance() is for a stepped WorldClock (real_time=False)")
        if dt_s < 0:
            raise ValueError(f"world time cannot go backwards (dt_s = {dt_s})")
        self._t_stepped += dt_s
        return self._t_stepped

    def fc_time_s(self, t: float | None = None) -> float:
        """Flight-controller time since boot (s) at world time `t` (default: now)."""
        t = self.now() if t is None else t
        return (t + self.fc_boot_offset_s) * (1.0 + self.fc_drift_ppm * 1e-6)

    def fc_time_us(self, t: float | None = None) -> int:
        return int(round(self.fc_time_s(t) * 1e6))

    def world_time_of_fc(self, fc_s: float) -> float:
        """Inverse of `fc_time_s`."""
        return fc_s / (1.0 + self.fc_drift_ppm * 1e-6) - self.fc_boot_offset_s

    def host_time_of_world(self, t: float) -> float:
        """Host monotonic time at world time `t` (real-time mode)."""
        return self._t0_host + t / self.rate
