"""Helpers for the MAVLink tests: run a coroutine with a hard time bound, mock + link pairs."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator, Awaitable
from typing import Any, TypeVar

from rotorloc.companion.mavlink.link import FlightControllerLink, LinkConfig
from rotorloc.sim.mock_fc.server import MockFcConfig, MockFlightController

T = TypeVar("T")


def run(coro: Awaitable[T], timeout_s: float = 30.0) -> T:
    """Run `coro` on a fresh event loop; fail (not hang) after `timeout_s`."""

    async def bounded() -> T:
        return await asyncio.wait_for(coro, timeout_s)

    return asyncio.run(bounded())


@contextlib.asynccontextmanager
async def mock_and_link(
    mock_cfg: MockFcConfig | None = None, **link_kwargs: Any
) -> AsyncIterator[tuple[MockFlightController, FlightControllerLink]]:
    """A mock FC on an ephemeral loopback port and a companion link (udpout) connected to it."""
    async with MockFlightController(mock_cfg or MockFcConfig()) as fc:
        # Two and a half heartbeat periods of the mock (1 Hz): one late heartbeat on a loaded
        # machine must not drop the link in a test that is not about link loss.
        link_kwargs.setdefault("link_timeout_s", 2.5)
        cfg = LinkConfig(f"udpout://127.0.0.1:{fc.port}", **link_kwargs)
        async with FlightControllerLink(cfg) as link:
            yield fc, link
