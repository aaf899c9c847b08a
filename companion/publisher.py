"""VISION_POSITION_ESTIMATE in north-aligned local NED, and STATUSTEXT for state changes.

Room frame (x, y on the floor plan, azimuth counter-clockwise from +x) to PX4's local NED:
with the room's +x axis at heading h (clockwise from north) and the room origin at
(n₀, e₀),  [n, e] = [n₀, e₀] + R [x, y],  R = [[cos h, sin h], [sin h, −cos h]],
and the body heading ψ = h − α. The covariance rotates as R Σ Rᵀ. The timestamp `usec` is
the estimate's sample time in the *companion's own* clock (the link's, the one it answers
PX4's TIMESYNC requests with): PX4's receiver sets timestamp_sample = sync_stamp(usec), adding
its TIMESYNC offset once converged (mavlink_receiver.cpp, Timesync.cpp; sim/mock_fc/timesync.py).
The fix is kept in FC time, so it is mapped back through the link's clock map. The vertical
is not estimated: z comes from the FC's own height with `z_variance_m2`; attitude variances
are left unknown (NaN is PX4's "unknown" only for the first element, so large values are
sent instead).

Latency cap: at send time the estimate's age, FC now (TIMESYNC) − its sample time, must
be within `max_estimate_age_s`; an older one is refused and counted in `stale`, whatever
its health — a starved estimator's seconds-old fix is not a position.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from rotorloc.companion.aggregate import Fix
from rotorloc.companion.config import PublishConfig

UNKNOWN_VARIANCE = 1e4
STATUSTEXT_LEN = 50


def companion_usec(local_s: float) -> int:
    """A companion-clock time (s, the link's clock) as MAVLink `usec` (PX4 sync_stamp input)."""
    return int(round(local_s * 1e6))


def room_to_ned_matrix(heading_deg: float) -> np.ndarray:
    h = math.radians(heading_deg)
    return np.array([[math.cos(h), math.sin(h)], [math.sin(h), -math.cos(h)]])


def azimuth_from_yaw(yaw_ned_rad: float, heading_deg: float) -> float:
    return math.radians(heading_deg) - yaw_ned_rad


def covariance_urt(cov_ne: np.ndarray, z_var: float) -> list[float]:
    """The 21-element upper-right triangle of the 6×6 pose covariance, row-major."""
    full = np.diag([0, 0, z_var, UNKNOWN_VARIANCE, UNKNOWN_VARIANCE, UNKNOWN_VARIANCE]).astype(float)
    full[:2, :2] = cov_ne
    return [float(full[i, j]) for i in range(6) for j in range(i, 6)]


class Publisher:
    def __init__(self, link: Any, cfg: PublishConfig):
        self.link = link
        self.cfg = cfg
        self.rot = room_to_ned_matrix(cfg.room_x_heading_deg)
        self.sent = 0
        self.refused = 0
        self.stale = 0  # refused for their age at send time
        self.last_age_s = math.nan

    def to_ned(self, position_m: np.ndarray, cov_m2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        ne = np.asarray(self.cfg.origin_ned_m) + self.rot @ position_m
        return ne, self.rot @ cov_m2 @ self.rot.T

    def vision(self, fix: Fix, yaw_ned_rad: float, down_m: float) -> bool:
        """Send one estimate; only healthy, finite fixes are ever sent."""
        if not fix.healthy or not np.all(np.isfinite(fix.position_m)):
            self.refused += 1
            return False
        age = self.age_s(fix.fc_s)
        self.last_age_s = age
        if not age <= self.cfg.max_estimate_age_s:  # NaN (FC clock unknown) is refused too
            self.refused += 1
            self.stale += 1
            return False
        try:
            sample_local_s = self.link.clock_map.fc_to_local(fix.fc_s)[0]
        except RuntimeError:  # no TIMESYNC answer yet: the sample time is unknown here
            self.refused += 1
            return False
        ne, cov = self.to_ned(fix.position_m, fix.covariance_m2)
        msg = self.link.mav.vision_position_estimate_encode(
            companion_usec(sample_local_s),
            float(ne[0]),
            float(ne[1]),
            float(down_m),
            0.0,
            0.0,
            float(yaw_ned_rad),
            covariance_urt(cov, self.cfg.z_variance_m2),
            0,
        )
        ok = self.link.send(msg)
        self.sent += int(ok)
        return ok

    def age_s(self, fc_s: float) -> float:
        """FC now − `fc_s` (s); NaN while the FC clock is unknown."""
        cmap = self.link.clock_map
        if cmap.estimate() is None:
            return math.nan
        return cmap.local_to_fc(self.link.now())[0] - fc_s

    def status(self, severity: str, text: str) -> None:
        if not self.cfg.statustext:
            return
        d = self.link.dialect
        sev = getattr(d, f"MAV_SEVERITY_{severity}")
        data = text.encode("ascii", errors="replace")[:STATUSTEXT_LEN]
        try:
            self.link.send(self.link.mav.statustext_encode(sev, data))
        except RuntimeError:  # link not open: the log still has it
            pass
