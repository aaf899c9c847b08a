"""The mock's parameter table: PX4 names, types and defaults (PX4 parameter protocol).

Types are PX4's (MAV_PARAM_TYPE_INT32 or REAL32); values go on the wire in PX4's bytewise
encoding (sim.mavlink_dialect.params_wire). Defaults follow PX4's `params_*.yaml`/`module.yaml`
where they are cited in firmware_params/README.md; the RLC_* entries are the project's own
firmware module (its contract is in that README).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from rotorloc.sim.mavlink_dialect.params_wire import MAV_PARAM_TYPE_INT32 as I32
from rotorloc.sim.mavlink_dialect.params_wire import MAV_PARAM_TYPE_REAL32 as F32
from rotorloc.sim.mavlink_dialect.params_wire import (
    PARAM_ID_LEN,
    decode_param_value,
    encode_param_value,
    param_id_str,
    values_equal,
)


@dataclass
class Param:
    name: str
    param_type: int
    value: float | int
    minimum: float | None = None
    maximum: float | None = None


PX4_DEFAULTS: tuple[Param, ...] = (
    Param("SYS_AUTOSTART", I32, 4001),  # generic quadrotor x
    Param("MAV_SYS_ID", I32, 1, 1, 250),
    Param("MAV_COMP_ID", I32, 1, 1, 250),
    # EKF2 external vision (src/modules/ekf2/params_external_vision.yaml)
    Param("EKF2_EV_CTRL", I32, 0, 0, 15),
    Param("EKF2_EV_DELAY", F32, 0.0, 0.0, 300.0),
    Param("EKF2_EV_NOISE_MD", I32, 0, 0, 1),
    Param("EKF2_EV_QMIN", I32, 0, 0, 100),
    Param("EKF2_EVP_NOISE", F32, 0.1, 0.01, None),
    Param("EKF2_EVP_GATE", F32, 5.0, 1.0, None),
    Param("EKF2_EVA_NOISE", F32, 0.1, 0.05, None),
    Param("EKF2_EV_POS_X", F32, 0.0),
    Param("EKF2_EV_POS_Y", F32, 0.0),
    Param("EKF2_EV_POS_Z", F32, 0.0),
    Param("EKF2_HGT_REF", I32, 1, 0, 3),  # 1 = GNSS
    Param("EKF2_GPS_CTRL", I32, 7, 0, 15),
    Param("EKF2_BARO_CTRL", I32, 1, 0, 1),
    Param("EKF2_DELAY_MAX", F32, 200.0, 0.0, 1000.0),
    # MAVLink instance 1 (src/modules/mavlink/module.yaml)
    Param("MAV_1_CONFIG", I32, 0),
    Param("MAV_1_MODE", I32, 2, 0, 15),
    Param("MAV_1_RATE", I32, 0, 0, None),
    Param("MAV_1_FORWARD", I32, 0, 0, 1),
    Param("SER_TEL2_BAUD", I32, 57600),
    # ESC telemetry over DShot
    Param("DSHOT_TEL_CFG", I32, 0),
    Param("MOT_POLE_COUNT", I32, 14, 2, None),
    # The project's firmware module (RLC_*) is not listed here: its parameters, ranges and
    # defaults live in the firmware core (firmware/src/rlc_core.c), see rlc_params().
)


def rlc_params() -> tuple[Param, ...]:
    """The firmware core's RLC_* table as mock parameters (its names, types, ranges, defaults)."""
    from rotorloc.sim.mock_fc.firmware import param_table

    out = []
    for p in param_table():
        value: float | int = int(p.default) if p.param_type == I32 else p.default
        out.append(Param(p.name, p.param_type, value, p.minimum, p.maximum))
    return tuple(out)


class ParamTable:
    """Ordered PX4-style parameters; index order is the PARAM_VALUE param_index."""

    def __init__(
        self,
        params: tuple[Param, ...] = PX4_DEFAULTS,
        guard: Callable[[str, float | int], str | None] | None = None,
    ):
        """`guard(name, value)` may refuse a change (returns why) after the range check: the
        firmware core's rules (a limit may not weaken while a plan runs)."""
        self.guard = guard
        self._params = [Param(p.name, p.param_type, p.value, p.minimum, p.maximum) for p in params]
        self._index = {p.name: i for i, p in enumerate(self._params)}
        for p in self._params:
            if len(p.name) > PARAM_ID_LEN:
                raise ValueError(f"parameter name {p.name!r} is longer than {PARAM_ID_LEN} characters")

    def __len__(self) -> int:
        return len(self._params)

    def __contains__(self, name: str) -> bool:
        return name in self._index

    def by_index(self, i: int) -> Param:
        return self._params[i]

    def index_of(self, name: str) -> int:
        return self._index[name]

    def get(self, name: str) -> Param:
        try:
            return self._params[self._index[name]]
        except KeyError:
            raise KeyError(f"no parameter {name!r}") from None

    def value(self, name: str) -> float | int:
        return self.get(name).value

    def set(self, name: str, value: float | int, param_type: int) -> Param:
        """Set like PX4: the type must match; out-of-range values are refused (ValueError)."""
        p = self.get(name)
        if param_type != p.param_type:
            raise ValueError(f"{name} is type {p.param_type}, PARAM_SET gave type {param_type}")
        if not math.isfinite(value):
            raise ValueError(f"{name} = {value}: not a number")
        if p.param_type == I32:
            value = int(value)
        if (p.minimum is not None and value < p.minimum) or (p.maximum is not None and value > p.maximum):
            raise ValueError(f"{name} = {value} outside [{p.minimum}, {p.maximum}]")
        refusal = self.guard(name, value) if self.guard is not None else None
        if refusal is not None:
            raise ValueError(f"{name} = {value}: {refusal}")
        if not values_equal(p.value, value, p.param_type):
            p.value = value
        return p


Address = tuple[str, int]


class ParamProtocol:
    """PX4's side of the MAVLink parameter protocol over a ParamTable.

    PARAM_REQUEST_LIST → every PARAM_VALUE; PARAM_REQUEST_READ (by index, or by name when
    the index is −1) → one PARAM_VALUE, silence for an unknown name; PARAM_SET → the value
    now held, broadcast (refused values: a STATUSTEXT and the old value).
    """

    def __init__(
        self,
        table: ParamTable,
        mav: Any,
        severity_error: int,
        send: Callable[[Any, Address | None], None],
        on_change: Callable[[], None],
    ):
        self.table, self.mav, self.severity_error = table, mav, severity_error
        self.send, self.on_change = send, on_change

    def value_message(self, i: int) -> Any:
        p = self.table.by_index(i)
        return self.mav.param_value_encode(
            p.name.encode("ascii"),
            encode_param_value(p.value, p.param_type),
            p.param_type,
            len(self.table),
            i,
        )

    def on_list(self, msg: Any, addr: Address, sender: tuple[int, int]) -> None:
        for i in range(len(self.table)):
            self.send(self.value_message(i), addr)

    def on_read(self, msg: Any, addr: Address, sender: tuple[int, int]) -> None:
        name = param_id_str(msg.param_id)
        if msg.param_index >= 0:
            if msg.param_index < len(self.table):
                self.send(self.value_message(int(msg.param_index)), addr)
        elif name in self.table:
            self.send(self.value_message(self.table.index_of(name)), addr)

    def on_set(self, msg: Any, addr: Address, sender: tuple[int, int]) -> None:
        name = param_id_str(msg.param_id)
        if name not in self.table:
            return
        p = self.table.get(name)
        try:
            self.table.set(name, decode_param_value(msg.param_value, p.param_type), int(msg.param_type))
        except ValueError as exc:
            self.send(self.mav.statustext_encode(self.severity_error, f"param: {exc}"[:50].encode()), addr)
        self.on_change()
        self.send(self.value_message(self.table.index_of(name)), None)
