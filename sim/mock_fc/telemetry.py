"""Telemetry the mock streams, built from the world state (PX4 message semantics).

Each builder returns one pymavlink message for world time t. Rates are per message id and
changed by MAV_CMD_SET_MESSAGE_INTERVAL like PX4's `mavlink stream` table.
"""

from __future__ import annotations

import math
from types import ModuleType
from typing import Any

import numpy as np
from rotorloc.sim.mock_fc.flight import Pose
from rotorloc.sim.mock_fc.rotors import RotorState

PX4_CUSTOM_MAIN_MODE_POSCTL = 3  # px4_custom_mode.h
ESC_CONNECTION_TYPE_DSHOT = 5
ESC_VOLTAGE_V = 22.2  # 6S pack, nominal
INT16_MAX = 32767
MOCK_VENDOR_ID, MOCK_PRODUCT_ID = 0x26AC, 0x0032  # AUTOPILOT_VERSION ids PX4 boards report
MOCK_UID = int.from_bytes(b"ROTORLOC", "big")  # marks the mock in AUTOPILOT_VERSION.uid


def _wrap_2pi(a: np.ndarray) -> np.ndarray:
    return np.remainder(a, 2 * math.pi)


def _wrap_pi(a: np.ndarray) -> np.ndarray:
    return np.remainder(a + math.pi, 2 * math.pi) - math.pi


def heartbeat(mav: Any, d: ModuleType) -> Any:
    """HEARTBEAT as PX4 sends it: quadrotor, PX4 autopilot, armed in Position mode."""
    base = (
        d.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        | d.MAV_MODE_FLAG_SAFETY_ARMED
        | d.MAV_MODE_FLAG_STABILIZE_ENABLED
        | d.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    )
    return mav.heartbeat_encode(
        d.MAV_TYPE_QUADROTOR,
        d.MAV_AUTOPILOT_PX4,
        base,
        PX4_CUSTOM_MAIN_MODE_POSCTL << 16,
        d.MAV_STATE_ACTIVE,
    )


def autopilot_version(mav: Any, d: ModuleType) -> Any:
    """AUTOPILOT_VERSION (148) as PX4 1.15 reports it: MAVLink 2, bytewise INT32 params."""
    caps = (
        d.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        | d.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
        | d.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
        | d.MAV_PROTOCOL_CAPABILITY_MISSION_INT
        | d.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    )
    sw = (1 << 24) | (15 << 16) | (0 << 8) | 255  # 1.15.0, FIRMWARE_VERSION_TYPE_OFFICIAL
    return mav.autopilot_version_encode(
        caps,
        sw,
        0,
        0,
        0,
        [0] * 8,
        [0] * 8,
        [0] * 8,
        MOCK_VENDOR_ID,
        MOCK_PRODUCT_ID,
        MOCK_UID,
        [0] * 18,
    )


def home_position(mav: Any, time_us: int) -> Any:
    """HOME_POSITION (242): indoors without GNSS, home is the local origin (room corner)."""
    return mav.home_position_encode(0, 0, 0, 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, time_us)


def attitude(mav: Any, pose: Pose, boot_ms: int) -> Any:
    """ATTITUDE (30): level flight, yaw from the script (NED)."""
    return mav.attitude_encode(boot_ms, 0.0, 0.0, pose.yaw_ned_rad, 0.0, 0.0, -pose.yaw_rate_rad_s)


def attitude_quaternion(mav: Any, pose: Pose, boot_ms: int) -> Any:
    """ATTITUDE_QUATERNION (31): yaw-only rotation about NED down."""
    h = 0.5 * pose.yaw_ned_rad
    return mav.attitude_quaternion_encode(
        boot_ms, math.cos(h), 0.0, 0.0, math.sin(h), 0.0, 0.0, -pose.yaw_rate_rad_s, [0.0] * 4
    )


def local_position_ned(mav: Any, pose: Pose, boot_ms: int, height_error_m: float = 0.0) -> Any:
    """LOCAL_POSITION_NED (32): origin at the room corner, north = room +y; the height is the
    barometer's (true height + `height_error_m`, mock_fc.baro), so down = −(z + error)."""
    n, e, dn = pose.ned_m
    vn, ve, vd = pose.ned_velocity_m_s
    return mav.local_position_ned_encode(boot_ms, n, e, dn - height_error_m, vn, ve, vd)


def altitude(mav: Any, time_us: int, baro_altitude_m: float, local_height_m: float) -> Any:
    """ALTITUDE (141) as PX4's streams/ALTITUDE.hpp fills it indoors (no global height, no range
    finder): `altitude_monotonic` the barometer's own altitude (mock_fc.ekf_height), AMSL the same
    (the local frame is not global), local and relative the local height (home at the origin)."""
    nan = math.nan
    return mav.altitude_encode(time_us, baro_altitude_m, baro_altitude_m, local_height_m, local_height_m, nan, nan)


def esc_status(mav: Any, rates_rad_s: np.ndarray, time_us: int, thrust_current_a: float = 12.0) -> Any:
    """ESC_STATUS (291): rpm from the shaft rates, current ∝ ω³ (propeller power)."""
    rpm = [int(round(w * 60 / (2 * math.pi))) for w in rates_rad_s[:4]]
    mean = float(np.mean(rates_rad_s)) or 1.0
    current = [float(thrust_current_a * (w / mean) ** 3) for w in rates_rad_s[:4]]
    return mav.esc_status_encode(0, time_us, rpm, [ESC_VOLTAGE_V] * 4, current)


def esc_info(mav: Any, counter: int, time_us: int, n_escs: int = 4) -> Any:
    """ESC_INFO (290): all four online, no failures, 35 °C."""
    return mav.esc_info_encode(
        0,
        time_us,
        counter & 0xFFFF,
        n_escs,
        ESC_CONNECTION_TYPE_DSHOT,
        (1 << n_escs) - 1,
        [0] * 4,
        [0] * 4,
        [3500] * 4,
    )


def rotor_phase(
    mav: Any,
    d: ModuleType,
    state: RotorState,
    measured: tuple[np.ndarray, np.ndarray, np.ndarray, int],
    time_us: int,
    plan_id: int,
    plan_state: str,
    plan_time_s: float,
) -> Any:
    """ROTORLOC_ROTOR_PHASE (45100), latched at state.t: the commanded phase from the
    rotor bank's state, the rest as the module measured it (angle_sensor.AngleSensor.measure:
    angle, rate, phase, valid bits)."""
    angle, rate, phase, valid = measured
    return mav.rotorloc_rotor_phase_encode(
        time_us,
        [float(a) for a in _wrap_2pi(angle)],
        [float(w) for w in rate],
        [float(p) for p in _wrap_pi(phase)],
        [float(p) for p in _wrap_pi(state.phase_cmd_rad)],
        plan_id,
        getattr(d, f"ROTORLOC_PLAN_STATE_{plan_state}"),
        valid,
        float(plan_time_s),
    )
