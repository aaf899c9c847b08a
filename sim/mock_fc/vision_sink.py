"""Where VISION_POSITION_ESTIMATE (MAVLink id 102) ends up: rate, latency, error vs truth.

PX4 reads `usec` as the sample time; with TIMESYNC running, a companion stamps it in the
FC's clock (PX4 also converts companion time itself when it has a timesync estimate).
The sink takes `usec` as FC time if it is within `max_age_s` of the FC's clock; then
latency = arrival − usec, and the error is against the true pose *at the stamp*. Otherwise
(no timesync: PX4 stamps on arrival) latency is unknown and the error is taken at arrival.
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

    def record(self, msg: object, t_arrival: float) -> VisionSample:
        fc_now = self.clock.fc_time_s(t_arrival)
        stamp = msg.usec * 1e-6  # type: ignore[attr-defined]
        valid = -0.05 <= fc_now - stamp <= self.max_age_s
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
