"""PX4 parameters from QGroundControl `.params` files, applied and verified over MAVLink.

File format (QGC): `#` comment lines, then one parameter per line, tab-separated:
`Vehicle-Id  Component-Id  Name  Value  Type`, Type 6 = INT32, 9 = REAL32.
Parameter protocol: PARAM_SET is answered by PARAM_VALUE with the value the FC now holds;
PARAM_REQUEST_READ by PARAM_VALUE (PX4 says nothing for an unknown name, so a read times
out). Integers travel bytewise in the float field (sim.mavlink_dialect.params_wire).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rotorloc.companion.mavlink.link import FlightControllerLink
from rotorloc.sim.mavlink_dialect.params_wire import (
    MAV_PARAM_TYPE_INT32,
    PARAM_ID_LEN,
    PARAM_TYPE_NAMES,
    decode_param_value,
    encode_param_value,
    param_id_str,
    values_equal,
)


@dataclass(frozen=True)
class ParamEntry:
    vehicle_id: int
    component_id: int
    name: str
    value: float | int
    param_type: int
    line: int = 0


def read_params_file(path: str | Path) -> list[ParamEntry]:
    """Parse a QGC `.params` file; ValueError names the file, line and problem."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise FileNotFoundError(f"parameter file not found: {path}") from None
    entries: list[ParamEntry] = []
    seen: dict[str, int] = {}
    for no, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        cols = line.split("\t")
        if len(cols) != 5:
            raise ValueError(
                f"{path}:{no}: expected 5 tab-separated columns (Vehicle-Id Component-Id "
                f"Name Value Type), got {len(cols)}: {raw!r}"
            )
        vid, cid, name, value, ptype = cols
        try:
            vehicle, comp, ptype_i = int(vid), int(cid), int(ptype)
        except ValueError:
            raise ValueError(f"{path}:{no}: Vehicle-Id, Component-Id and Type must be integers: {raw!r}") from None
        if ptype_i not in PARAM_TYPE_NAMES:
            raise ValueError(f"{path}:{no}: type {ptype_i} for {name}; PX4 uses 6 (INT32) or 9 (REAL32)")
        if not name or len(name) > PARAM_ID_LEN or not name.replace("_", "").isalnum():
            raise ValueError(f"{path}:{no}: {name!r} is not a parameter name (≤ {PARAM_ID_LEN} chars, A-Z 0-9 _)")
        try:
            v: float | int = int(value) if ptype_i == MAV_PARAM_TYPE_INT32 else float(value)
        except ValueError:
            kind = "an integer" if ptype_i == MAV_PARAM_TYPE_INT32 else "a number"
            raise ValueError(f"{path}:{no}: value {value!r} of {name} is not {kind}") from None
        if isinstance(v, float) and not math.isfinite(v):
            raise ValueError(f"{path}:{no}: value of {name} is not finite")
        if name in seen:
            raise ValueError(f"{path}:{no}: {name} already set on line {seen[name]}")
        seen[name] = no
        entries.append(ParamEntry(vehicle, comp, name, v, ptype_i, no))
    if not entries:
        raise ValueError(f"{path}: no parameters (only comments or blank lines)")
    return entries


@dataclass(frozen=True)
class ParamResult:
    name: str
    wanted: float | int
    actual: float | int | None  # None: the FC did not answer
    status: str  # "ok" | "mismatch" | "missing" | "type" (FC has another type)

    @property
    def ok(self) -> bool:
        return self.status == "ok"


class ParamClient:
    def __init__(self, link: FlightControllerLink, timeout_s: float = 0.5, retries: int = 3):
        self.link = link
        self.timeout_s = timeout_s
        self.retries = retries

    def _target(self) -> tuple[int, int]:
        return self.link.config.fc_system_id, self.link.config.fc_component_id

    async def _exchange(self, msg: Any, name: str) -> Any | None:
        with self.link.subscribe("PARAM_VALUE") as sub:
            for _ in range(self.retries + 1):
                await self.link.send_wait(msg)
                try:
                    while True:
                        m = await sub.get(self.timeout_s)
                        if param_id_str(m.param_id) == name:
                            return m
                except TimeoutError:
                    continue
        return None

    async def read(self, name: str) -> tuple[float | int, int] | None:
        """(value, MAV_PARAM_TYPE) of `name`, None if the FC does not answer."""
        ts, tc = self._target()
        m = await self._exchange(self.link.mav.param_request_read_encode(ts, tc, name.encode(), -1), name)
        if m is None:
            return None
        return decode_param_value(m.param_value, m.param_type), int(m.param_type)

    async def set(self, name: str, value: float | int, param_type: int) -> tuple[float | int, int] | None:
        """PARAM_SET and the value the FC reports back (it may refuse and keep the old one)."""
        ts, tc = self._target()
        msg = self.link.mav.param_set_encode(ts, tc, name.encode(), encode_param_value(value, param_type), param_type)
        m = await self._exchange(msg, name)
        if m is None:
            return None
        return decode_param_value(m.param_value, m.param_type), int(m.param_type)

    async def apply(self, entries: list[ParamEntry]) -> list[ParamResult]:
        """Set each parameter and check the echoed value."""
        out = []
        for e in entries:
            got = await self.set(e.name, e.value, e.param_type)
            out.append(_judge(e, got))
        return out

    async def verify(self, entries: list[ParamEntry]) -> list[ParamResult]:
        """Read each parameter and compare; nothing is written."""
        return [_judge(e, await self.read(e.name)) for e in entries]


def _judge(e: ParamEntry, got: tuple[float | int, int] | None) -> ParamResult:
    if got is None:
        return ParamResult(e.name, e.value, None, "missing")
    value, ptype = got
    if ptype != e.param_type:
        return ParamResult(e.name, e.value, value, "type")
    return ParamResult(e.name, e.value, value, "ok" if values_equal(value, e.value, ptype) else "mismatch")
