"""What PX4's MAVLink receiver does with the messages a companion sends (facts, cited).

- Stream rates: PX4's Onboard-mode defaults (src/modules/mavlink/mavlink_main.cpp,
  `Mavlink::configure_streams_to_default`, case MAVLINK_MODE_ONBOARD; HEARTBEAT 1 Hz is
  configured for every mode in `Mavlink::task_main`), for the messages the mock builds.
- MAV_CMD_SET_MESSAGE_INTERVAL (mavlink_receiver.cpp, `MavlinkReceiver::set_message_interval`):
  the message id is param1 rounded, the interval param2 in µs; HEARTBEAT cannot be changed
  (error → MAV_RESULT_FAILED); interval < −1e−5 stops the stream, > 1e−5 sets 1e6/interval Hz,
  anything else — 0, and NaN, which fails both comparisons — restores the default rate; an
  id with no stream fails.
- VISION_POSITION_ESTIMATE and ODOMETRY: timestamp_sample = sync_stamp(usec) (timesync.py).
- ODOMETRY (`handle_message_odometry`): the pose is used only if x, y, z are finite and
  frame_id is MAV_FRAME_LOCAL_NED (pose frame NED), LOCAL_ENU (converted to NED), LOCAL_FRD
  or LOCAL_FLU (pose frame FRD: *not* north-aligned); the quaternion only if all four
  components are finite; estimator_type UNKNOWN, NAIVE, VISION and VIO go to
  vehicle_visual_odometry, MOCAP to mocap odometry, anything else is refused.
- EKF2 (src/modules/ekf2/EKF/aid_sources/external_vision/ev_pos_control.cpp): a NED sample is
  fused only once the EKF's heading is aligned; an FRD sample is fused as-is if EV yaw is
  fused, otherwise rotated into the EKF frame by R = q_ekf · q_ev⁻¹ (the attitude difference):
  that is the fallback when the heading is not aligned with north.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from types import ModuleType
from typing import Any

from rotorloc.sim.mock_fc.clock import WorldClock
from rotorloc.sim.mock_fc.flight import FlightScript
from rotorloc.sim.mock_fc.timesync import Px4Timesync
from rotorloc.sim.mock_fc.vision_sink import VisionSink

ONBOARD_RATES_HZ = {  # mavlink_main.cpp, MAVLINK_MODE_ONBOARD (the ones the mock builds)
    "HEARTBEAT": 1.0,
    "TIMESYNC": 10.0,
    "ATTITUDE": 100.0,
    "ATTITUDE_QUATERNION": 50.0,
    "LOCAL_POSITION_NED": 30.0,
    "ALTITUDE": 10.0,
    "ESC_INFO": 10.0,
    "ESC_STATUS": 10.0,
    "SYS_STATUS": 5.0,
    "HOME_POSITION": 0.5,
}
# Not modelled, as rotorloc reads none of them: HIGHRES_IMU 50, ODOMETRY 30,
# DISTANCE_SENSOR 10, EXTENDED_SYS_STATE 5, ESTIMATOR_STATUS 1, SYSTEM_TIME 1,
# BATTERY_STATUS 0.5 Hz and the rest of the Onboard list.
INTERVAL_EPS_US = 1e-5  # set_message_interval's "zero" band
MAX_STREAM_RATE_HZ = 1000.0  # the mock's stream loop cannot go faster (0.5 ms sleeps)


def message_rate_for_interval(interval_us: float, default_hz: float, msg_name: str) -> float | None:
    """The stream rate PX4 sets for SET_MESSAGE_INTERVAL, None if it refuses (FAILED)."""
    if msg_name == "HEARTBEAT":
        return None
    if interval_us < -INTERVAL_EPS_US:
        return 0.0
    if interval_us > INTERVAL_EPS_US:
        return min(1e6 / interval_us, MAX_STREAM_RATE_HZ)
    return default_hz  # 0, or NaN


def message_id_of(param1: float) -> int | None:
    """PX4 takes (int)(param1 + 0.5f); a non-finite or out-of-range id names no stream."""
    if not math.isfinite(param1) or not 0 <= param1 < 2**24:
        return None
    return int(param1 + 0.5)


@dataclass(frozen=True)
class VisionPose:
    """A position estimate as EKF2 would fuse it: NED metres and heading, FC sample time."""

    x: float
    y: float
    z: float
    yaw: float
    frame: str  # "NED" | "FRD" (not north-aligned, rotated by EKF2)


def _quat_yaw(q: Any) -> float:
    w, x, y, z = (float(c) for c in q)
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def odometry_pose(msg: Any, d: ModuleType, fc_yaw_rad: float, heading_aligned: bool) -> VisionPose | str:
    """The pose EKF2 fuses from an ODOMETRY (331) message, or why none."""
    if msg.estimator_type not in (
        d.MAV_ESTIMATOR_TYPE_UNKNOWN,
        d.MAV_ESTIMATOR_TYPE_NAIVE,
        d.MAV_ESTIMATOR_TYPE_VISION,
        d.MAV_ESTIMATOR_TYPE_VIO,
    ):
        return f"ODOMETRY estimator_type {msg.estimator_type} unsupported"
    x, y, z = float(msg.x), float(msg.y), float(msg.z)
    if not all(math.isfinite(v) for v in (x, y, z)):
        return "ODOMETRY position not finite"
    q_ok = all(math.isfinite(float(c)) for c in msg.q) and any(float(c) != 0 for c in msg.q)
    if msg.frame_id == d.MAV_FRAME_LOCAL_NED:
        frame = "NED"
    elif msg.frame_id == d.MAV_FRAME_LOCAL_ENU:
        frame, (x, y, z) = "NED", (y, x, -z)
    elif msg.frame_id == d.MAV_FRAME_LOCAL_FRD:
        frame = "FRD"
    elif msg.frame_id == d.MAV_FRAME_LOCAL_FLU:
        frame, (x, y, z) = "FRD", (x, -y, -z)
    else:
        return f"ODOMETRY frame_id {msg.frame_id} unsupported"
    yaw = _quat_yaw(msg.q) if q_ok else math.nan
    if frame == "NED":
        if not heading_aligned:
            return "ODOMETRY in LOCAL_NED before the EKF heading is aligned"
        return VisionPose(x, y, z, yaw, frame)
    if not q_ok:
        return "ODOMETRY in a local FRD frame needs a finite quaternion to be rotated"
    # EKF2 rotates an FRD sample by the attitude difference (yaw only for a level vehicle).
    rot = fc_yaw_rad - yaw
    c, s = math.cos(rot), math.sin(rot)
    return VisionPose(c * x - s * y, s * x + c * y, z, fc_yaw_rad, frame)


def vision_estimate_pose(msg: Any, heading_aligned: bool) -> VisionPose | str:
    """VISION_POSITION_ESTIMATE (102): always LOCAL_FRAME_NED in PX4's receiver."""
    if not heading_aligned:
        return "VISION_POSITION_ESTIMATE (NED) before the EKF heading is aligned"
    return VisionPose(float(msg.x), float(msg.y), float(msg.z), float(msg.yaw), "NED")


class VisionReceiver:
    """VISION_POSITION_ESTIMATE / ODOMETRY → the pose EKF2 fuses, at PX4's sync_stamp(usec)."""

    def __init__(
        self,
        d: ModuleType,
        clock: WorldClock,
        flight: FlightScript,
        sink: VisionSink,
        timesync: Px4Timesync,
    ):
        self.d, self.clock, self.flight, self.sink, self.timesync = d, clock, flight, sink, timesync
        self.heading_aligned = True  # EKF2 yaw aligned with north (NED-frame samples fused)
        self.on_height: Callable[[float, float], None] | None = None  # (height up, world time) fused

    def on_message(self, msg: Any, t: float) -> None:
        """One estimate arriving at world time `t`: recorded in the sink, or refused."""
        if msg.get_type() == "ODOMETRY":
            usec = int(msg.time_usec)
            fc_yaw = self.flight.pose(t).yaw_ned_rad
            pose = odometry_pose(msg, self.d, fc_yaw, self.heading_aligned)
        else:
            usec = int(msg.usec)
            pose = vision_estimate_pose(msg, self.heading_aligned)
        if isinstance(pose, str):
            self.sink.refuse(pose)
            return
        sample_us = self.timesync.sync_stamp(usec, self.clock.fc_time_us(t))
        self.sink.record(pose, t, sample_us * 1e-6 if self.timesync.converged else None)
        if self.on_height is not None:
            self.on_height(-pose.z, t)
