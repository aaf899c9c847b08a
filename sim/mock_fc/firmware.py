"""The flight-controller core in C (firmware/, rlc_core.h) loaded with ctypes.

The shared library is built by the project's install (pyproject.toml ext-modules, the
system C compiler) as `rotorloc.sim.mock_fc._rlc_core`; it has no Python entry point, so it
is found with importlib and opened with ctypes. `FirmwareCore` is a thin typed wrapper:
every decision (limits, ramps, watchdog, parameters) is the C code's.
"""

from __future__ import annotations

import ctypes as C
import math
from dataclasses import dataclass
from functools import cache
from types import ModuleType
from typing import Any

import numpy as np
from rotorloc.sim.mavlink_dialect import load_dialect
from rotorloc.sim.mavlink_dialect.plan_wire import (
    NO_ROTOR,
    REASON_TEXT_LEN,
    ack_enum_names,
    ack_enum_values,
    enum_name,
)
from rotorloc.sim.mock_fc.firmware_abi import (
    MAX_HARMONICS,
    MAX_ROTORS,
    _Ack,
    _Angle,
    _Chunk,
    _Core,
    _Violation,
    library,
)

PARAM_RESULTS = ("OK", "UNKNOWN", "NOT_FINITE", "RANGE", "WEAKENS", "NOT_INTEGER")
STATES = ("NOMINAL", "ARMED", "ACTIVE", "WATCHDOG")
MODES = ("hold", "ramp", "plan", "brake")


@dataclass(frozen=True)
class ParamInfo:
    name: str
    param_type: int  # MAV_PARAM_TYPE: 6 = INT32, 9 = REAL32
    minimum: float
    maximum: float
    default: float


def param_table() -> list[ParamInfo]:
    """The core's RLC_* parameters, in its order (firmware/src/rlc_core.c PARAMS)."""
    lib = library()
    out = []
    for i in range(lib.rlc_param_count()):
        p = lib.rlc_param_info(i).contents
        out.append(ParamInfo(p.name.decode(), p.type, p.minimum, p.maximum, p.default_value))
    return out


@dataclass
class Ack:
    """Fields of a ROTORLOC_PHASE_PLAN_ACK before encoding (enum entries by short name)."""

    plan_id: int
    stage: str
    result: str
    reason: str = "NONE"
    rotor_index: int = NO_ROTOR
    value: float = math.nan
    limit: float = math.nan
    text: str = ""
    target: tuple[int, int] = (0, 0)
    time_usec: int = 0

    def encode(self, mav: Any, dialect: ModuleType) -> Any:
        return mav.rotorloc_phase_plan_ack_encode(
            self.target[0],
            self.target[1],
            self.plan_id,
            *ack_enum_values(dialect, self),
            self.rotor_index,
            self.value,
            self.limit,
            self.time_usec,
            self.text.encode("utf-8")[:REASON_TEXT_LEN],
        )


@cache
def _dialect() -> ModuleType:
    """The generated dialect, once (load_dialect checks the XML on every call)."""
    return load_dialect()


def _ack(raw: _Ack) -> Ack:
    return Ack(
        int(raw.plan_id),
        *ack_enum_names(_dialect(), raw),
        int(raw.rotor_index),
        float(raw.value),
        float(raw.limit),
        raw.text.decode("utf-8", errors="replace"),
        (int(raw.target_system), int(raw.target_component)),
        int(raw.time_usec),
    )


def _floats(values: Any, n: int) -> Any:
    arr = (C.c_float * n)()
    flat = np.asarray(values, dtype=np.float32).ravel()
    arr[: flat.size] = flat.tolist()
    return arr


def _rows(beta: np.ndarray) -> Any:
    """(R, K) → the core's R rows of stride MAX_HARMONICS, float32."""
    beta = np.asarray(beta, dtype=np.float32)
    padded = np.zeros((beta.shape[0], MAX_HARMONICS), dtype=np.float32)
    padded[:, : beta.shape[1]] = beta
    return _floats(padded, padded.size)


class FirmwareCore:
    """One rlc_core_t; times are FC microseconds since boot."""

    def __init__(self, spin: tuple[int, ...], control_dt_us: int = 1000) -> None:
        self.lib = library()
        self._core = _Core()
        self.n_rotors = len(spin)
        spins = (C.c_int8 * MAX_ROTORS)(*spin)
        if self.lib.rlc_core_init(C.byref(self._core), self.n_rotors, spins, control_dt_us) != 0:
            raise ValueError(f"firmware core: bad airframe (spin {spin!r}, dt {control_dt_us} µs)")
        self._ids = {p.name: i for i, p in enumerate(param_table())}

    # --- parameters ---------------------------------------------------------------------

    def set_param(self, name: str, value: float, now_us: int) -> str:
        """PARAM_SET in the core: 'OK' or why it was refused (the value is then unchanged)."""
        code = self.lib.rlc_param_set(C.byref(self._core), self._ids[name], float(value), now_us)
        return PARAM_RESULTS[code]

    def param(self, name: str) -> float:
        return float(self.lib.rlc_param_get(C.byref(self._core), self._ids[name]))

    # --- requests -----------------------------------------------------------------------

    def on_chunk(self, chunk: Any, sender: tuple[int, int]) -> Ack:
        raw, out = _Chunk(), _Ack()
        raw.plan_id = chunk.plan_id & 0xFFFF
        raw.rotor_index, raw.n_rotors = chunk.rotor_index & 0xFF, chunk.n_rotors & 0xFF
        raw.n_harmonics, raw.period_s = chunk.n_harmonics & 0xFF, chunk.period_s
        raw.beta = _floats(chunk.beta[:MAX_HARMONICS], MAX_HARMONICS)
        raw.offset_rad = chunk.offset_rad
        self.lib.rlc_on_chunk(C.byref(self._core), C.byref(raw), *sender, C.byref(out))
        return _ack(out)

    def on_activate(self, plan_id: int, checksum: int, start_us: int, sender: tuple[int, int], now_us: int) -> Ack:
        out = _Ack()
        self.lib.rlc_on_activate(C.byref(self._core), plan_id, checksum, start_us, *sender, now_us, C.byref(out))
        return _ack(out)

    def on_stop(self, plan_id: int, sender: tuple[int, int], now_us: int) -> Ack:
        out = _Ack()
        self.lib.rlc_on_stop(C.byref(self._core), plan_id, *sender, now_us, C.byref(out))
        return _ack(out)

    def on_heartbeat(self, sender: tuple[int, int], now_us: int) -> None:
        self.lib.rlc_on_heartbeat(C.byref(self._core), *sender, now_us)

    def tick(self, now_us: int) -> Ack | None:
        """The watchdog; returns an unsolicited ACK (watchdog, RLC_EN = 0) once per event."""
        self.lib.rlc_tick(C.byref(self._core), now_us)
        out = _Ack()
        return _ack(out) if self.lib.rlc_poll_event(C.byref(self._core), C.byref(out)) else None

    # --- the control loop ---------------------------------------------------------------

    def run(self, t_us: np.ndarray, advance: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """(speed deviation dw, commanded phase ψ), each (n, R), at FC times t_us (n,).

        advance=True steps the core itself (the control loop: times must not go back);
        False evaluates a copy, leaving the core as it was (a look, not a control cycle).
        """
        times = np.ascontiguousarray(np.atleast_1d(t_us), dtype=np.uint64)
        n = times.size
        dw = (C.c_float * max(1, n * self.n_rotors))()
        psi = (C.c_float * max(1, n * self.n_rotors))()
        core = self._core if advance else _Core.from_buffer_copy(self._core)
        self.lib.rlc_run(C.byref(core), times.ctypes.data_as(C.POINTER(C.c_uint64)), n, dw, psi)
        shape = (n, self.n_rotors)
        as_array = np.ctypeslib.as_array
        return (
            as_array(dw)[: n * self.n_rotors].reshape(shape).astype(np.float64),
            as_array(psi)[: n * self.n_rotors].reshape(shape).astype(np.float64),
        )

    def state(self, now_us: int) -> str:
        return STATES[self.lib.rlc_state(C.byref(self._core), now_us)]

    def plan_time_s(self, now_us: int) -> float:
        return float(self.lib.rlc_plan_time(C.byref(self._core), now_us))

    # --- the shaft-angle trackers (one per rotor, in the core's state) --------------------

    def angle_source(self, source: int, counts_per_rev: int = 1) -> None:
        """Reset every rotor's tracker to `source` (AngleTracker.ENCODER or .ERPM)."""
        for r in range(self.n_rotors):
            self.lib.rlc_angle_init(C.byref(self._core.angle[r]), source, counts_per_rev)

    def latch_counts(self, t_us: int, counts: np.ndarray) -> None:
        """Each rotor's encoder count (wraps at 2³²), latched at FC time t_us."""
        for r in range(self.n_rotors):
            self.lib.rlc_angle_latch_count(C.byref(self._core.angle[r]), t_us, int(counts[r]) & 0xFFFFFFFF)

    def latch_erpm(self, t_us: int, erpm: np.ndarray, pole_pairs: int) -> None:
        """Each rotor's bidirectional-DShot electrical rpm, latched at FC time t_us."""
        for r in range(self.n_rotors):
            self.lib.rlc_angle_latch_erpm(C.byref(self._core.angle[r]), t_us, float(erpm[r]), pole_pairs)

    @property
    def angle_rates_rad_s(self) -> np.ndarray:
        """Each tracker's shaft rate (from its last two latches, or its last eRPM)."""
        return np.array([self._core.angle[r].rate_rad_s for r in range(self.n_rotors)], dtype=np.float64)

    def angles_at(self, t_us: int, max_age_us: int) -> tuple[np.ndarray, int]:
        """(angle (R,) in [0, 2π), valid bitmask) extrapolated to t_us."""
        angles, mask = np.zeros(self.n_rotors), 0
        for r in range(self.n_rotors):
            valid = C.c_uint8()
            angles[r] = self.lib.rlc_angle_at(C.byref(self._core.angle[r]), t_us, max_age_us, C.byref(valid))
            mask |= (1 << r) if valid.value else 0
        return angles, mask

    # --- the plan check -----------------------------------------------------------------

    def check_plan(self, beta: np.ndarray, offset_rad: np.ndarray, period_s: float) -> tuple:
        """(reason short name, rotor, value, limit) of the first broken limit, 'NONE' if none."""
        beta = np.asarray(beta)
        out = _Violation()
        self.lib.rlc_check_plan(
            C.byref(self._core),
            beta.shape[0],
            beta.shape[1],
            period_s,
            _rows(beta),
            _floats(offset_rad, MAX_ROTORS),
            C.byref(out),
        )
        reason = enum_name(_dialect(), "ROTORLOC_PLAN_REASON", out.reason)
        return reason, int(out.rotor), float(out.value), float(out.limit)

    def checksum(self, beta: np.ndarray, offset_rad: np.ndarray, period_s: float) -> int:
        beta = np.asarray(beta)
        return int(
            self.lib.rlc_plan_checksum(
                beta.shape[0], beta.shape[1], period_s, _rows(beta), _floats(offset_rad, MAX_ROTORS)
            )
        )

    # --- what the C state holds (read-only views) ---------------------------------------

    @property
    def plan_id(self) -> int:
        return int(self._core.plan_id)

    @property
    def owner(self) -> tuple[int, int] | None:
        return (int(self._core.owner_sys), int(self._core.owner_comp)) if self.plan_id else None

    @property
    def watchdog_trips(self) -> int:
        return int(self._core.watchdog_trips)

    @property
    def mode(self) -> str:
        return MODES[self._core.mode]

    @property
    def t_start_us(self) -> int:
        return int(self._core.t_start_us)

    @property
    def period_s(self) -> float:
        return float(self._core.period_s)

    @property
    def beta(self) -> np.ndarray:
        k = int(self._core.n_harmonics)
        return np.array([list(self._core.beta[r])[:k] for r in range(self.n_rotors)], dtype=np.float64)

    @property
    def hover_offset_rad_s(self) -> np.ndarray:
        """Ω_c,r − Ω of the running (or last) plan."""
        return np.array(list(self._core.dw_hover)[: self.n_rotors], dtype=np.float64)


class AngleTracker:
    """One rotor's rlc_angle_t: encoder/index latches or integrated eRPM."""

    ENCODER, ERPM = 1, 2

    def __init__(self, source: int, counts_per_rev: int = 1) -> None:
        self.lib = library()
        self._a = _Angle()
        self.lib.rlc_angle_init(C.byref(self._a), source, counts_per_rev)

    def latch_count(self, t_us: int, count: int) -> None:
        self.lib.rlc_angle_latch_count(C.byref(self._a), t_us, count & 0xFFFFFFFF)

    def latch_erpm(self, t_us: int, erpm: float, pole_pairs: int) -> None:
        self.lib.rlc_angle_latch_erpm(C.byref(self._a), t_us, erpm, pole_pairs)

    def at(self, t_us: int, max_age_us: int) -> tuple[float, bool]:
        valid = C.c_uint8()
        angle = self.lib.rlc_angle_at(C.byref(self._a), t_us, max_age_us, C.byref(valid))
        return float(angle), bool(valid.value)

    @property
    def rate_rad_s(self) -> float:
        return float(self._a.rate_rad_s)
