"""Shutdown steps: a failure is logged with what failed, and the shutdown goes on."""

from __future__ import annotations

import ast
import logging
from pathlib import Path

import pytest
from rotorloc.companion.cleanup import logged_failure

ROOT = Path(__file__).resolve().parents[1]
log = logging.getLogger("rotorloc.test_cleanup")


def test_a_failing_step_is_logged_with_its_name_and_the_next_step_runs(caplog):
    steps = []
    with caplog.at_level(logging.DEBUG, logger="rotorloc.test_cleanup"):
        with logged_failure(log, "closing the audio stream"):
            raise OSError("device vanished")
        steps.append("next")
    assert steps == ["next"]
    (record,) = caplog.records
    assert record.levelno == logging.WARNING
    assert record.getMessage() == "closing the audio stream failed during shutdown: OSError: device vanished"


def test_cancellation_and_exit_are_not_swallowed():
    import asyncio

    with pytest.raises(asyncio.CancelledError), logged_failure(log, "a task"):
        raise asyncio.CancelledError
    with pytest.raises(KeyboardInterrupt), logged_failure(log, "a task"):
        raise KeyboardInterrupt


def test_no_code_swallows_every_exception_silently():
    """`contextlib.suppress(Exception)` and `except Exception: pass` hide the fault from the operator."""
    offenders = []
    for top in ("sim", "models", "companion"):
        for path in (ROOT / top).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text())):
                where = f"{path.relative_to(ROOT)}:{getattr(node, 'lineno', 0)}"
                if isinstance(node, ast.Call) and ast.unparse(node.func).endswith("suppress"):
                    if any(ast.unparse(a) in {"Exception", "BaseException"} for a in node.args):
                        offenders.append(where)
                if isinstance(node, ast.ExceptHandler) and node.type is not None:
                    broad = ast.unparse(node.type) in {"Exception", "BaseException"}
                    if broad and all(isinstance(s, ast.Pass) for s in node.body):
                        offenders.append(where)
    assert offenders == []
