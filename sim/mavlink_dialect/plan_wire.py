"""Phase-modulation plan on the wire: ROTORLOC_PHASE_PLAN_ROTOR chunks, the activation
checksum, and ROTORLOC_PHASE_PLAN_ACK decoded (project dialect, rotorloc.xml).

Both ends use this: the companion to split a plan into messages, the flight controller
(sim/mock_fc, or the firmware module specified in firmware_params/README.md) to rebuild it.
"""

from __future__ import annotations

import math
import struct
import zlib
from dataclasses import dataclass
from types import ModuleType
from typing import Any

import numpy as np

MAX_HARMONICS = 16  # ROTORLOC_PHASE_PLAN_ROTOR.beta is float[16]
NO_ROTOR = 255  # ROTORLOC_PHASE_PLAN_ACK.rotor_index when not rotor-specific
REASON_TEXT_LEN = 50


def plan_checksum(beta: np.ndarray, offset_rad: np.ndarray, period_s: float) -> int:
    """CRC-32 of the plan exactly as the flight controller stores it (float32 on the wire).

    Bytes: period_s, then for rotor r = 0..R-1: β_r1..β_rK, offset_r; little-endian float32.
    """
    beta = np.asarray(beta, dtype="<f4")
    offset = np.asarray(offset_rad, dtype="<f4")
    body = [struct.pack("<f", period_s)]
    for r in range(beta.shape[0]):
        body.append(beta[r].tobytes() + offset[r : r + 1].tobytes())
    return zlib.crc32(b"".join(body)) & 0xFFFFFFFF


def plan_rotor_messages(
    mav: Any,
    beta: np.ndarray,
    offset_rad: np.ndarray,
    period_s: float,
    plan_id: int,
    target_system: int,
    target_component: int,
) -> list[Any]:
    """One ROTORLOC_PHASE_PLAN_ROTOR message per rotor; `mav` is a pymavlink MAVLink object."""
    beta = np.asarray(beta, dtype=np.float64)
    if beta.ndim != 2:
        raise ValueError(f"beta must be (rotors, harmonics), got shape {beta.shape}")
    n_rotors, k = beta.shape
    if not 1 <= k <= MAX_HARMONICS:
        raise ValueError(f"the wire carries 1..{MAX_HARMONICS} harmonics per rotor, plan has {k}")
    if not 1 <= n_rotors <= 8:
        raise ValueError(f"the wire carries 1..8 rotors, plan has {n_rotors}")
    if not 1 <= plan_id <= 0xFFFF:
        raise ValueError(f"plan_id must be 1..65535, got {plan_id}")
    msgs = []
    for r in range(n_rotors):
        padded = np.zeros(MAX_HARMONICS)
        padded[:k] = beta[r]
        msgs.append(
            mav.rotorloc_phase_plan_rotor_encode(
                target_system,
                target_component,
                plan_id,
                r,
                n_rotors,
                k,
                float(period_s),
                [float(b) for b in padded],
                float(offset_rad[r]),
            )
        )
    return msgs


@dataclass(frozen=True)
class PlanChunk:
    """One rotor's part of a plan as received."""

    plan_id: int
    rotor_index: int
    n_rotors: int
    n_harmonics: int
    period_s: float
    beta: np.ndarray  # (n_harmonics,) rad/s
    offset_rad: float

    @classmethod
    def from_message(cls, msg: Any) -> PlanChunk:
        beta = np.asarray(msg.beta, dtype=np.float64)
        return cls(
            int(msg.plan_id),
            int(msg.rotor_index),
            int(msg.n_rotors),
            int(msg.n_harmonics),
            float(msg.period_s),
            beta,
            float(msg.offset_rad),
        )

    def defect(self) -> tuple[str, str] | None:
        """(reason name, text) for a malformed chunk, None if well-formed."""
        if self.plan_id == 0:
            return "MALFORMED", "plan_id 0 is reserved"
        if not 1 <= self.n_rotors <= 8 or self.rotor_index >= self.n_rotors:
            return (
                "MALFORMED",
                f"rotor_index {self.rotor_index} not in 0..n_rotors-1 ({self.n_rotors})",
            )
        if not 1 <= self.n_harmonics <= MAX_HARMONICS:
            return "MALFORMED", f"n_harmonics {self.n_harmonics} not in 1..{MAX_HARMONICS}"
        if not (np.all(np.isfinite(self.beta)) and math.isfinite(self.offset_rad) and math.isfinite(self.period_s)):
            return "NOT_FINITE", f"rotor {self.rotor_index}: NaN or inf coefficient"
        if np.any(self.beta[self.n_harmonics :] != 0.0):
            return "MALFORMED", f"rotor {self.rotor_index}: beta beyond n_harmonics is not zero"
        return None


@dataclass(frozen=True)
class PlanAck:
    """ROTORLOC_PHASE_PLAN_ACK, with enum values turned into their names."""

    plan_id: int
    stage: str  # ROTORLOC_PLAN_STAGE_* without the prefix, e.g. "ACTIVATE"
    result: str  # "ACCEPTED" | "IN_PROGRESS" | "REJECTED"
    reason: str  # ROTORLOC_PLAN_REASON_* without the prefix, "NONE" when accepted
    rotor_index: int
    value: float
    limit: float
    time_usec: int
    reason_text: str

    @property
    def accepted(self) -> bool:
        return self.result == "ACCEPTED"

    @classmethod
    def from_message(cls, dialect: ModuleType, msg: Any) -> PlanAck:
        text = msg.reason_text
        if isinstance(text, bytes):
            text = text.decode("utf-8", errors="replace")
        return cls(
            int(msg.plan_id),
            *ack_enum_names(dialect, msg),
            int(msg.rotor_index),
            float(msg.value),
            float(msg.limit),
            int(msg.time_usec),
            text.split("\x00", 1)[0],
        )


def enum_value(dialect: ModuleType, enum: str, short_name: str) -> int:
    """Value of `<enum>_<short_name>` in the generated dialect, e.g. (…_PLAN_REASON, "CHECKSUM")."""
    try:
        return int(getattr(dialect, f"{enum}_{short_name}"))
    except AttributeError:
        raise ValueError(f"{enum} has no entry {short_name!r}") from None


def enum_name(dialect: ModuleType, enum: str, value: int) -> str:
    entry = dialect.enums[enum].get(int(value))
    if entry is None or entry.name.endswith("_ENUM_END"):
        return f"UNKNOWN({value})"
    return entry.name[len(enum) + 1 :]


# ROTORLOC_PHASE_PLAN_ACK's enum fields, in the message's order: (field, enum).
ACK_ENUM_FIELDS = (
    ("stage", "ROTORLOC_PLAN_STAGE"),
    ("result", "ROTORLOC_PLAN_RESULT"),
    ("reason", "ROTORLOC_PLAN_REASON"),
)


def ack_enum_names(dialect: ModuleType, ack: Any) -> tuple[str, str, str]:
    """(stage, result, reason) short names of an ack's enum fields: a received message
    (PlanAck) or the firmware core's rlc_ack_t (sim.mock_fc.firmware)."""
    stage, result, reason = (enum_name(dialect, enum, getattr(ack, f)) for f, enum in ACK_ENUM_FIELDS)
    return stage, result, reason


def ack_enum_values(dialect: ModuleType, ack: Any) -> tuple[int, int, int]:
    """The inverse: the enum values of an ack whose fields hold short names."""
    stage, result, reason = (enum_value(dialect, enum, getattr(ack, f)) for f, enum in ACK_ENUM_FIELDS)
    return stage, result, reason


# sim.limits.LimitViolation.code → ROTORLOC_PLAN_REASON entry (rotorloc.xml).
LIMIT_CODE_TO_REASON = {
    "non_finite": "NOT_FINITE",
    "rotor_count": "ROTOR_COUNT",
    "harmonic_count": "MALFORMED",
    "period_range": "PERIOD",
    "shaft_rate": "SHAFT_RATE",
    "motor_rpm_low": "MOTOR_RPM_LOW",
    "motor_rpm_high": "MOTOR_RPM_HIGH",
    "phase_accel": "PHASE_ACCEL",
    "motor_slew": "MOTOR_SLEW",
    "mean_thrust": "MEAN_THRUST",
    "yaw_balance": "YAW_BALANCE",
}


def reason_for_limit_code(code: str) -> str:
    """ROTORLOC_PLAN_REASON short name for a sim.limits violation code (OTHER if new)."""
    return LIMIT_CODE_TO_REASON.get(code, "OTHER")
