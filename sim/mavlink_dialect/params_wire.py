"""PX4's parameter-value encoding on the wire (PARAM_VALUE / PARAM_SET, MAVLink param protocol).

PX4 sends integer parameters *bytewise* in the float field `param_value`: the four bytes of
the little-endian int32 are reinterpreted as an IEEE-754 float (MAV_PROTOCOL_CAPABILITY_
PARAM_ENCODE_BYTEWISE). Read naively as a float, INT32 1 is 1.4e-45.
"""

from __future__ import annotations

import math
import struct

from pymavlink.dialects.v20.common import MAV_PARAM_TYPE_INT32, MAV_PARAM_TYPE_REAL32

PARAM_TYPE_NAMES = {MAV_PARAM_TYPE_INT32: "INT32", MAV_PARAM_TYPE_REAL32: "REAL32"}
PARAM_ID_LEN = 16  # PARAM_VALUE.param_id is char[16], not NUL-terminated when 16 long


def encode_param_value(value: float | int, param_type: int) -> float:
    """The float to put in `param_value` for `value` of MAV_PARAM_TYPE `param_type`."""
    if param_type == MAV_PARAM_TYPE_REAL32:
        return float(value)
    if param_type == MAV_PARAM_TYPE_INT32:
        if isinstance(value, float) and not value.is_integer():
            raise ValueError(f"INT32 parameter value must be an integer, got {value!r}")
        iv = int(value)
        if not -(2**31) <= iv < 2**31:
            raise ValueError(f"INT32 parameter value {iv} is outside the int32 range")
        return struct.unpack("<f", struct.pack("<i", iv))[0]
    raise ValueError(
        f"unsupported MAV_PARAM_TYPE {param_type}; PX4 uses INT32 ({MAV_PARAM_TYPE_INT32}) "
        f"and REAL32 ({MAV_PARAM_TYPE_REAL32})"
    )


def decode_param_value(wire: float, param_type: int) -> float | int:
    """Inverse of `encode_param_value`."""
    if param_type == MAV_PARAM_TYPE_REAL32:
        return float(wire)
    if param_type == MAV_PARAM_TYPE_INT32:
        return struct.unpack("<i", struct.pack("<f", wire))[0]
    raise ValueError(f"unsupported MAV_PARAM_TYPE {param_type}")


def values_equal(a: float | int, b: float | int, param_type: int) -> bool:
    """Equality as the flight controller stores it: exact for INT32, float32 for REAL32."""
    if param_type == MAV_PARAM_TYPE_INT32:
        return int(a) == int(b)
    fa = struct.unpack("<f", struct.pack("<f", float(a)))[0]
    fb = struct.unpack("<f", struct.pack("<f", float(b)))[0]
    return fa == fb or (math.isnan(fa) and math.isnan(fb))


def param_id_str(raw: str | bytes) -> str:
    """PARAM_VALUE.param_id as a Python string (strip NUL padding)."""
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return raw.split("\x00", 1)[0]
