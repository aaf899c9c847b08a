"""Shutdown steps that must not stop the rest of the shutdown, and must not fail silently."""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterator


@contextlib.contextmanager
def logged_failure(log: logging.Logger, what: str, level: int = logging.WARNING) -> Iterator[None]:
    """Run a cleanup step; an exception from it is logged with `what` and swallowed.

    For the steps of a shutdown (close a stream, remove a reader, await a cancelled task):
    the next step must still run, and the operator must still see what went wrong.
    """
    try:
        yield
    except Exception as exc:  # noqa: BLE001 - logged, then the shutdown goes on
        log.log(level, "%s failed during shutdown: %s: %s", what, type(exc).__name__, exc)
