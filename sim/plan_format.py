"""The phase-plan file format, read without torch: commands check a plan file in a second.

`sim.phase_plan.PhasePlan.load` builds the plan from what `read_plan_fields` returns; a
command line checks the file with it before it imports torch (a bad file is reported
before the ~10 s import, not after the world has started).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

PLAN_FORMAT = "rotorloc.phase_plan"
PLAN_VERSION = 1
PLAN_KEYS = {"format", "version", "name", "period_s", "beta_rad_s", "offset_rad", "limits", "provenance"}


class PlanFormatError(ValueError):
    """A plan file that cannot be read as a phase plan; the message says where and why."""


def read_plan_json(path: str | Path) -> Any:
    """The JSON of a plan file; FileNotFoundError or PlanFormatError naming the file."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise FileNotFoundError(f"phase plan file not found: {path}") from None
    except UnicodeDecodeError:
        raise PlanFormatError(f"{path}: not a text file (a plan is JSON)") from None
    try:
        return json.loads(text, parse_constant=_reject_constant)
    except json.JSONDecodeError as exc:
        raise PlanFormatError(f"{path}: not valid JSON ({exc})") from None
    except ValueError as exc:
        raise PlanFormatError(f"{path}: {exc}") from None


def read_plan_fields(data: Any, source: str = "plan") -> dict[str, Any]:
    """Check the structure; return beta (list of lists), offset_rad, period_s, name,
    provenance and limits (a dict or None, checked by PhysicalLimits.from_dict)."""
    if not isinstance(data, dict):
        raise PlanFormatError(f"{source}: expected a JSON object at top level, got {type(data).__name__}")
    if data.get("format") != PLAN_FORMAT:
        raise PlanFormatError(f"{source}: 'format' must be {PLAN_FORMAT!r}, got {data.get('format')!r}")
    if data.get("version") != PLAN_VERSION:
        raise PlanFormatError(
            f"{source}: unsupported plan version {data.get('version')!r}; this reader knows {PLAN_VERSION}"
        )
    unknown = sorted(set(data) - PLAN_KEYS)
    if unknown:
        raise PlanFormatError(f"{source}: unknown keys {unknown}; allowed keys are {sorted(PLAN_KEYS)}")
    for key in ("beta_rad_s", "period_s"):
        if key not in data:
            raise PlanFormatError(f"{source}: missing required key {key!r}")
    beta = _numeric_rows(data["beta_rad_s"], f"{source}: 'beta_rad_s'", ndim=2)
    offset = data.get("offset_rad")
    if offset is not None:
        offset = _numeric_rows(offset, f"{source}: 'offset_rad'", ndim=1)
    period = data["period_s"]
    if isinstance(period, bool) or not isinstance(period, int | float) or not (math.isfinite(period) and period > 0):
        raise PlanFormatError(f"{source}: 'period_s' must be a positive number of seconds, got {period!r}")
    provenance = data.get("provenance", {})
    if not isinstance(provenance, dict):
        raise PlanFormatError(f"{source}: 'provenance' must be an object, got {type(provenance).__name__}")
    name = data.get("name", Path(source).stem)
    if not isinstance(name, str):
        raise PlanFormatError(f"{source}: 'name' must be a string, got {name!r}")
    limits = data.get("limits")
    if limits is not None and not isinstance(limits, dict):
        raise PlanFormatError(f"{source}: 'limits' must be an object or null, got {type(limits).__name__}")
    return dict(beta=beta, offset_rad=offset, period_s=float(period), name=name, provenance=provenance, limits=limits)


def check_plan_file(path: str | Path) -> None:
    """Raise FileNotFoundError or PlanFormatError if `path` is not a readable plan file."""
    read_plan_fields(read_plan_json(path), source=str(path))


def _reject_constant(token: str) -> float:
    raise ValueError(f"non-finite number {token} in plan file; plan files hold finite numbers only")


def _numeric_rows(value: Any, what: str, ndim: int) -> list:
    def numeric(x: Any) -> bool:
        return isinstance(x, int | float) and not isinstance(x, bool)

    rows = value if ndim == 2 else [value]
    if not isinstance(value, list) or not value or not all(isinstance(r, list) and r for r in rows):
        shape = "a non-empty list of non-empty lists (rotors × harmonics)" if ndim == 2 else "a non-empty list"
        raise PlanFormatError(f"{what} must be {shape} of numbers, got {value!r:.80}")
    if len({len(r) for r in rows}) != 1:
        raise PlanFormatError(f"{what} rows have different lengths {[len(r) for r in rows]}; expected a rectangle")
    for i, r in enumerate(rows):
        for j, x in enumerate(r):
            if not numeric(x):
                where = f"[{i}][{j}]" if ndim == 2 else f"[{j}]"
                raise PlanFormatError(f"{what}{where} must be a number, got {x!r}")
    return value
