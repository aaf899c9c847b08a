"""VISION_POSITION_ESTIMATE in north-aligned local NED, and STATUSTEXT for state changes.

Room frame (x, y on the floor plan, azimuth counter-clockwise from +x) to PX4's local NED:
with the room's +x axis at heading h (clockwise from north) and the room origin at
(n₀, e₀),  [n, e] = [n₀, e₀] + R [x, y],  R = [[cos h, sin h], [sin h, −cos h]],
and the body heading ψ = h − α. The covariance rotates as R Σ Rᵀ. The timestamp `usec` is
the estimate's sample time in the *companion's own* clock (the link's, the one it answers
PX4's TIMESYNC requests with): PX4's receiver sets timestamp_sample = sync_stamp(usec), adding
its TIMESYNC offset once converged (mavlink_receiver.cpp, Timesync.cpp; sim/mock_fc/timesync.py).
The fix is kept in FC time, so it is mapped back through the link's clock map. Attitude
variances are left unknown (NaN is PX4's "unknown" only for the first element, so large
values are sent instead).

The vertical. A 3-D localizer (a fix (x, y, z), z up from the room's floor, which is NED's
down = 0: sim/mock_fc/flight.py) sends down = −z with its variance in the covariance's
(z, z) entry and the horizontal-vertical cross terms in (x, z), (y, z) — URT indices 11, 2
and 7. PX4's receiver copies the 21 floats into vehicle_odometry.pose_covariance
(mavlink_receiver.cpp, handle_message_vision_position_estimate) and EKF2 takes only the
diagonal, each floored at EKF2_EVP_NOISE² (EKF2.cpp UpdateExtVisionSample, EV noise mode 0)
and z at 0.01² again in controlEvHeightFusion (ev_height_control.cpp); it fuses z only with
EKF2_EV_CTRL bit 1 (firmware_params/ekf2_vision_height.params).
A 2-D localizer (a fix (x, y)) does not estimate the height: z is the FC's own height (its
LOCAL_POSITION_NED down, echoed back) with `z_variance_m2` (100 m²). With bit 1 clear
(firmware_params/ekf2_vision.params) EKF2 never fuses it (controlEvHeightFusion's
continuing conditions need EvCtrl::VPOS); it only keeps the three variances finite, which
EKF2 needs to take the message's horizontal variances at all (else all three become
EKF2_EVP_NOISE²).

Latency cap: at send time the estimate's age, FC now (TIMESYNC) − its sample time, must
be within `max_estimate_age_s`; an older one is refused and counted in `stale`, whatever
its health — a starved estimator's seconds-old fix is not a position.

PX4's clock: until its own TIMESYNC filter has converged (500 accepted answers to its requests)
PX4 ignores `usec` and stamps the estimate on arrival. Such estimates are held and counted in
`unsynced` (`PublishConfig.hold_until_fc_synced`, `link.fc_synced`: mavlink/fc_timesync.py).
"""

from __future__ import annotations

import logging
import math
from typing import Any

import numpy as np
from rotorloc.companion.aggregate import Fix
from rotorloc.companion.config import PublishConfig

log = logging.getLogger("rotorloc.publisher")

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


def covariance_urt(cov_ned: np.ndarray, z_var: float | None = None) -> list[float]:
    """The 21-element upper-right triangle of the 6×6 pose covariance, row-major.

    `cov_ned` (3, 3): the position's, z estimated (`z_var` must be None); (2, 2): the
    horizontal's, with `z_var` for the vertical the localizer does not estimate."""
    full = np.diag([0, 0, 0, UNKNOWN_VARIANCE, UNKNOWN_VARIANCE, UNKNOWN_VARIANCE]).astype(float)
    d = cov_ned.shape[0]
    if cov_ned.shape not in ((2, 2), (3, 3)) or (d == 3) != (z_var is None):
        raise ValueError(
            f"position covariance {cov_ned.shape} with z variance {z_var}: expected (3, 3) alone or (2, 2) and z"
        )
    full[:d, :d] = cov_ned
    if z_var is not None:
        full[2, 2] = z_var
    return [float(full[i, j]) for i in range(6) for j in range(i, 6)]


class Publisher:
    def __init__(self, link: Any, cfg: PublishConfig):
        self.link = link
        self.cfg = cfg
        self.rot = room_to_ned_matrix(cfg.room_x_heading_deg)
        self.sent = 0
        self.refused = 0
        self.stale = 0  # refused for their age at send time
        self.unsynced = 0  # held: PX4's TIMESYNC filter had not converged (it would stamp on arrival)
        self._holding = False
        self.last_age_s = math.nan

    def to_ned(self, position_m: np.ndarray, cov_m2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Room (x, y) or (x, y, z) and its covariance → NED (n, e) or (n, e, d), d = −z."""
        rot = self.rot
        origin = np.asarray(self.cfg.origin_ned_m, dtype=float)
        if len(position_m) == 3:
            rot = np.block([[self.rot, np.zeros((2, 1))], [np.zeros((1, 2)), -np.ones((1, 1))]])
            origin = np.append(origin, 0.0)  # the floor is down = 0
        return origin + rot @ position_m, rot @ cov_m2 @ rot.T

    def vision(self, fix: Fix, yaw_ned_rad: float, down_m: float) -> bool:
        """Send one estimate; only healthy, finite fixes are ever sent. `down_m` (the FC's own
        height) is sent for a 2-D fix only; a 3-D fix sends its own."""
        if not fix.healthy or not np.all(np.isfinite(fix.position_m)):
            self.refused += 1
            return False
        age = self.age_s(fix.fc_s)
        self.last_age_s = age
        if not age <= self.cfg.max_estimate_age_s:  # NaN (FC clock unknown) is refused too
            self.refused += 1
            self.stale += 1
            return False
        if self.cfg.hold_until_fc_synced and not self.link.fc_synced:
            if not self._holding:
                log.info("holding estimates until PX4's TIMESYNC filter has converged (it stamps them on arrival)")
            self._holding = True
            self.refused += 1
            self.unsynced += 1
            return False
        if self._holding:
            log.info("PX4's TIMESYNC filter has converged: publishing (%d estimates held)", self.unsynced)
            self._holding = False
        try:
            sample_local_s = self.link.clock_map.fc_to_local(fix.fc_s)[0]
        except RuntimeError:  # no TIMESYNC answer yet: the sample time is unknown here
            self.refused += 1
            return False
        ned, cov = self.to_ned(fix.position_m, fix.covariance_m2)
        estimated_z = len(ned) == 3
        msg = self.link.mav.vision_position_estimate_encode(
            companion_usec(sample_local_s),
            float(ned[0]),
            float(ned[1]),
            float(ned[2] if estimated_z else down_m),
            0.0,
            0.0,
            float(yaw_ned_rad),
            covariance_urt(cov, None if estimated_z else self.cfg.z_variance_m2),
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
