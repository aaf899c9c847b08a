"""The firmware core's C ABI for ctypes: rlc_core.h's structs and function signatures.

Mirrors firmware/include/rlc_core.h field by field; `library()` refuses a build whose
sizeof(rlc_core_t) or parameter count differ from these declarations.
"""

from __future__ import annotations

import ctypes as C
import importlib.util
from functools import cache
from typing import Any

from rotorloc.sim.mavlink_dialect.plan_wire import REASON_TEXT_LEN

MAX_ROTORS = 8
MAX_HARMONICS = 16
MAX_STORED = 4
N_PARAMS = 13


class _Ack(C.Structure):
    _fields_ = [
        ("plan_id", C.c_uint16),
        ("stage", C.c_uint8),
        ("result", C.c_uint8),
        ("reason", C.c_uint8),
        ("rotor_index", C.c_uint8),
        ("target_system", C.c_uint8),
        ("target_component", C.c_uint8),
        ("value", C.c_float),
        ("limit", C.c_float),
        ("time_usec", C.c_uint64),
        ("text", C.c_char * (REASON_TEXT_LEN + 1)),
    ]


class _Chunk(C.Structure):
    _fields_ = [
        ("plan_id", C.c_uint16),
        ("rotor_index", C.c_uint8),
        ("n_rotors", C.c_uint8),
        ("n_harmonics", C.c_uint8),
        ("period_s", C.c_float),
        ("beta", C.c_float * MAX_HARMONICS),
        ("offset_rad", C.c_float),
    ]


class _Violation(C.Structure):
    _fields_ = [("reason", C.c_uint8), ("rotor", C.c_uint8), ("value", C.c_double), ("limit", C.c_double)]


class _ParamInfo(C.Structure):
    _fields_ = [
        ("name", C.c_char_p),
        ("type", C.c_int),
        ("minimum", C.c_float),
        ("maximum", C.c_float),
        ("default_value", C.c_float),
        ("weaker", C.c_int),
    ]


class _Stored(C.Structure):
    _fields_ = [
        ("plan_id", C.c_uint16),
        ("n_rotors", C.c_uint8),
        ("n_harmonics", C.c_uint8),
        ("have", C.c_uint8),
        ("age", C.c_uint32),
        ("period_s", C.c_float),
        ("beta", (C.c_float * MAX_HARMONICS) * MAX_ROTORS),
        ("offset_rad", C.c_float * MAX_ROTORS),
    ]


class _Angle(C.Structure):
    _fields_ = [
        ("source", C.c_uint8),
        ("have", C.c_uint8),
        ("counts_per_rev", C.c_uint32),
        ("last_count", C.c_uint32),
        ("t_us", C.c_uint64),
        ("angle_rad", C.c_float),
        ("rate_rad_s", C.c_float),
    ]


_F_R = C.c_float * MAX_ROTORS


class _Core(C.Structure):
    _fields_ = [
        ("params", C.c_float * N_PARAMS),
        ("n_rotors", C.c_uint8),
        ("spin", C.c_int8 * MAX_ROTORS),
        ("control_dt_us", C.c_uint32),
        ("stored", _Stored * MAX_STORED),
        ("upload_counter", C.c_uint32),
        ("plan_id", C.c_uint16),
        ("owner_sys", C.c_uint8),
        ("owner_comp", C.c_uint8),
        ("checksum", C.c_uint32),
        ("request_start_us", C.c_uint64),
        ("last_activate_ack", _Ack),
        ("n_harmonics", C.c_uint8),
        ("period_s", C.c_float),
        ("period_ns", C.c_uint64),
        ("beta", (C.c_float * MAX_HARMONICS) * MAX_ROTORS),
        ("dw_hover", _F_R),
        ("mode", C.c_uint8),
        ("stop_state", C.c_uint8),
        ("t_mode_us", C.c_uint64),
        ("t_start_us", C.c_uint64),
        ("ramp_span_s", C.c_float),
        ("psi0", _F_R),
        ("v0", _F_R),
        ("a2", _F_R),
        ("a3", _F_R),
        ("psi_plan0", _F_R),
        ("cycle_start_ns", C.c_uint64),
        ("psi", _F_R),
        ("dw", _F_R),
        ("t_last_us", C.c_uint64),
        ("owner_heartbeat_us", C.c_uint64),
        ("watchdog_trips", C.c_uint32),
        ("event_pending", C.c_uint8),
        ("event", _Ack),
        ("angle", _Angle * MAX_ROTORS),
    ]


@cache
def library() -> C.CDLL:
    """The built core; a clear error if the install did not build it."""
    spec = importlib.util.find_spec("rotorloc.sim.mock_fc._rlc_core")
    if spec is None or spec.origin is None:
        raise ImportError(
            "the firmware core rotorloc.sim.mock_fc._rlc_core is not built: reinstall with "
            "`pip install -e .` (needs a C compiler: apt-get install gcc libc6-dev)"
        )
    lib = C.CDLL(spec.origin)
    P = C.POINTER
    sigs: dict[str, tuple[Any, list[Any]]] = {
        "rlc_core_size": (C.c_uint32, []),
        "rlc_param_count": (C.c_int, []),
        "rlc_param_info": (P(_ParamInfo), [C.c_int]),
        "rlc_param_find": (C.c_int, [C.c_char_p]),
        "rlc_core_init": (C.c_int, [P(_Core), C.c_uint8, P(C.c_int8), C.c_uint32]),
        "rlc_param_set": (C.c_int, [P(_Core), C.c_int, C.c_float, C.c_uint64]),
        "rlc_param_get": (C.c_float, [P(_Core), C.c_int]),
        "rlc_on_chunk": (None, [P(_Core), P(_Chunk), C.c_uint8, C.c_uint8, P(_Ack)]),
        "rlc_on_activate": (
            None,
            [P(_Core), C.c_uint16, C.c_uint32, C.c_uint64, C.c_uint8, C.c_uint8, C.c_uint64, P(_Ack)],
        ),
        "rlc_on_stop": (None, [P(_Core), C.c_uint16, C.c_uint8, C.c_uint8, C.c_uint64, P(_Ack)]),
        "rlc_on_heartbeat": (None, [P(_Core), C.c_uint8, C.c_uint8, C.c_uint64]),
        "rlc_tick": (None, [P(_Core), C.c_uint64]),
        "rlc_poll_event": (C.c_int, [P(_Core), P(_Ack)]),
        "rlc_run": (None, [P(_Core), P(C.c_uint64), C.c_uint32, P(C.c_float), P(C.c_float)]),
        "rlc_step": (None, [P(_Core), C.c_uint64, P(C.c_float), P(C.c_float)]),
        "rlc_state": (C.c_int, [P(_Core), C.c_uint64]),
        "rlc_plan_time": (C.c_float, [P(_Core), C.c_uint64]),
        "rlc_check_plan": (
            None,
            [P(_Core), C.c_uint8, C.c_uint8, C.c_float, P(C.c_float), P(C.c_float), P(_Violation)],
        ),
        "rlc_plan_checksum": (
            C.c_uint32,
            [C.c_uint8, C.c_uint8, C.c_float, P(C.c_float), P(C.c_float)],
        ),
        "rlc_angle_init": (None, [P(_Angle), C.c_int, C.c_uint32]),
        "rlc_angle_latch_count": (None, [P(_Angle), C.c_uint64, C.c_uint32]),
        "rlc_angle_latch_erpm": (None, [P(_Angle), C.c_uint64, C.c_float, C.c_uint8]),
        "rlc_angle_at": (C.c_float, [P(_Angle), C.c_uint64, C.c_uint32, P(C.c_uint8)]),
    }
    for name, (restype, argtypes) in sigs.items():
        fn = getattr(lib, name)
        fn.restype, fn.argtypes = restype, argtypes
    if lib.rlc_core_size() != C.sizeof(_Core) or lib.rlc_param_count() != N_PARAMS:
        raise ImportError(
            f"firmware core layout mismatch: C says {lib.rlc_core_size()} bytes and "
            f"{lib.rlc_param_count()} parameters, ctypes has {C.sizeof(_Core)} and {N_PARAMS}"
        )
    return lib
