"""Where vision estimates (VISION_POSITION_ESTIMATE 102, ODOMETRY 331) end up: rate, latency,
error against the truth.

The companion stamps `usec` in its *own* clock; PX4 turns it into FC time with its TIMESYNC
offset once that has converged, and otherwise uses the arrival time (timesync.py). The sink
is given that sample time: when it is FC time from a converged timesync and within
`max_age_s` of the FC's clock the sample is `stamp_valid`, latency = arrival − sample, and the
error is against the true pose *at the sample time*. Otherwise (PX4 stamped it on arrival)
latency is unknown and the error is taken at arrival: what EKF2 would then fuse.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from rotorloc.sim.mock_fc.clock import WorldClock
from rotorloc.sim.mock_fc.flight import FlightScript, wrap_pi


@dataclass(frozen=True)
class VisionSample:
    t_arrival: float  # world time
    stamp_valid: bool
    latency_s: float  # NaN when the stamp is not FC time
    error_xy_m: float  # horizontal error vs truth
    error_z_m: float
    error_yaw_rad: float
    ned_m: tuple[float, float, float]


class VisionSink:
    def __init__(self, clock: WorldClock, flight: FlightScript, max_age_s: float = 1.0):
        self.clock = clock
        self.flight = flight
        self.max_age_s = max_age_s
        self.samples: list[VisionSample] = []
        self.refused: dict[str, int] = {}  # estimates EKF2 would not fuse, by reason

    def refuse(self, reason: str) -> None:
        self.refused[reason] = self.refused.get(reason, 0) + 1

    def record(self, msg: object, t_arrival: float, sample_fc_s: float | None) -> VisionSample:
        """One estimate (`x, y, z, yaw` in NED) and its FC sample time (None: on arrival)."""
        fc_now = self.clock.fc_time_s(t_arrival)
        stamp = fc_now if sample_fc_s is None else sample_fc_s
        valid = sample_fc_s is not None and -0.05 <= fc_now - stamp <= self.max_age_s
        t_truth = self.clock.world_time_of_fc(stamp) if valid else t_arrival
        truth = self.flight.pose(max(t_truth, 0.0))
        n, e, d = truth.ned_m
        x, y, z = msg.x, msg.y, msg.z  # type: ignore[attr-defined]
        s = VisionSample(
            t_arrival,
            valid,
            fc_now - stamp if valid else math.nan,
            math.hypot(x - n, y - e),
            z - d,
            wrap_pi(msg.yaw - truth.yaw_ned_rad),  # type: ignore[attr-defined]
            (x, y, z),
        )
        self.samples.append(s)
        return s

    def summary(self, window_s: float | None = None) -> dict[str, float]:
        """count, rate_hz, latency mean/p95/max (s), rms horizontal and vertical error (m)."""
        s = self.samples
        if window_s is not None and s:
            s = [x for x in s if x.t_arrival >= s[-1].t_arrival - window_s]
        out: dict[str, float] = {"count": float(len(s))}
        if len(s) >= 2:
            span = s[-1].t_arrival - s[0].t_arrival
            out["rate_hz"] = (len(s) - 1) / span if span > 0 else math.nan
        lat = np.array([x.latency_s for x in s if x.stamp_valid])
        if lat.size:
            out.update(
                latency_mean_s=float(lat.mean()),
                latency_p95_s=float(np.percentile(lat, 95)),
                latency_max_s=float(lat.max()),
            )
        if s:
            out["rms_error_xy_m"] = float(np.sqrt(np.mean([x.error_xy_m**2 for x in s])))
            out["rms_error_z_m"] = float(np.sqrt(np.mean([x.error_z_m**2 for x in s])))
            out["stamped_fraction"] = float(np.mean([x.stamp_valid for x in s]))
        return out
