"""Check a TOML value against a dataclass field's type hint, naming the field when it is wrong.

One checker for every configuration file (the companion's, the training's): `batch_size =
"sixteen"` is "config.batch_size: expected an integer, got 'sixteen'", not a TypeError
deep inside training.
"""

from __future__ import annotations

import types
import typing
from typing import Any


class FieldTypeError(ValueError):
    """A value of the wrong type; the message starts with the field's name."""


def check_value(value: Any, hint: Any, where: str) -> Any:
    """`value` converted to what `hint` says (int → float, list → tuple), or FieldTypeError."""
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        arms = typing.get_args(hint)
        if value is None and type(None) in arms:
            return None
        errors = []
        for arm in arms:
            if arm is type(None):
                continue
            try:
                return check_value(value, arm, where)
            except FieldTypeError as exc:
                errors.append(str(exc))
        raise FieldTypeError(errors[-1] if errors else f"{where}: unexpected value {value!r}")
    if origin in (list, tuple):
        if not isinstance(value, list | tuple):
            raise FieldTypeError(f"{where}: expected an array, got {value!r}")
        args = typing.get_args(hint)
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(value) != len(args):
                raise FieldTypeError(f"{where}: expected {len(args)} values, got {len(value)}: {value!r}")
            items = list(args)
        else:
            items = [args[0] if args else Any] * len(value)
        out = [check_value(v, h, f"{where}[{i}]") for i, (v, h) in enumerate(zip(value, items, strict=True))]
        return tuple(out) if origin is tuple else out
    if hint is Any:
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise FieldTypeError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if hint is int and (isinstance(value, bool) or not isinstance(value, int)):
        raise FieldTypeError(f"{where}: expected an integer, got {value!r}")
    if hint is bool and not isinstance(value, bool):
        raise FieldTypeError(f"{where}: expected true or false, got {value!r}")
    if hint is str and not isinstance(value, str):
        raise FieldTypeError(f"{where}: expected a string, got {value!r}")
    return value
