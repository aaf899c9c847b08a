"""The link's receive queues and counters (companion/mavlink/link.py uses them)."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from typing import Any


@dataclass
class LinkStats:
    received: int = 0  # delivered messages from the flight controller
    foreign: int = 0  # valid messages from any other system/component, dropped
    bad_frames: int = 0  # pymavlink BAD_DATA: CRC errors, garbage, bad/missing signatures
    sent: int = 0
    rate_limited: int = 0  # application messages refused by the token bucket
    reconnects: int = 0
    io_errors: int = 0
    fc_timesync_answered: int = 0  # the FC's TIMESYNC requests we answered (PX4 syncs to us)
    by_type: dict[str, int] = field(default_factory=dict)


class Subscription:
    """Queue of received messages of some types; async-iterable; `close()` to stop."""

    def __init__(self, link: Any, types: frozenset[str] | None, maxsize: int):
        self._link = link
        self.types = types
        self.queue: asyncio.Queue[Any] = asyncio.Queue(maxsize)
        self.dropped = 0

    def _offer(self, msg: Any) -> None:
        if self.queue.full():
            self.queue.get_nowait()
            self.dropped += 1
        self.queue.put_nowait(msg)

    async def get(self, timeout_s: float | None = None) -> Any:
        return await asyncio.wait_for(self.queue.get(), timeout_s)

    def close(self) -> None:
        self._link._subs.discard(self)

    def __enter__(self) -> Subscription:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __aiter__(self) -> AsyncIterator[Any]:
        return self

    async def __anext__(self) -> Any:
        return await self.queue.get()
