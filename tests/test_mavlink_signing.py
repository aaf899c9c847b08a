"""MAVLink 2 signing holes, each closed: real frames over real UDP on 127.0.0.1.

- a correctly signed frame replayed from a new UDP port is refused (state per link id, not
  per address);
- one forged frame with timestamp 2⁴⁸−1 does not lock the genuine peer out (signature
  checked before the timestamp is stored);
- a signed mock that has run longer than a minute can still be joined (the outgoing
  timestamp follows the clock, not +10 µs per frame).
"""

from __future__ import annotations

import asyncio
import os
import socket
import time
from pathlib import Path
from typing import Any

import pytest
from _mavlink_harness import mock_and_link, run
from rotorloc.sim.mavlink_dialect import load_dialect
from rotorloc.sim.mavlink_dialect.signing import (
    NEW_STREAM_WINDOW_TICKS,
    TICKS_PER_S,
    ClockedSigning,
    configure_signing,
    signing_timestamp,
)
from rotorloc.sim.mock_fc.clock import WorldClock
from rotorloc.sim.mock_fc.server import MockFcConfig, MockFlightController

KEY = bytes(range(1, 33))
WRONG_KEY = bytes(32)
MAX_TIMESTAMP = 2**48 - 1


def _key_file(tmp_path: Path) -> str:
    p = tmp_path / "link.key"
    p.write_bytes(KEY)
    os.chmod(p, 0o600)
    return str(p)


def _heartbeat_frame(src: tuple[int, int], key: bytes, timestamp: int | None = None) -> bytes:
    """One signed HEARTBEAT from `src` (system, component) with `key`, link id 0."""
    d = load_dialect()
    mav = d.MAVLink(None, srcSystem=src[0], srcComponent=src[1])
    signing = configure_signing(mav, key)
    if timestamp is not None:
        signing.timestamp = timestamp
        signing._wall_clock = lambda: 0.0  # hold the given stamp (the clock is far behind it)
    return bytes(mav.heartbeat_encode(d.MAV_TYPE_ONBOARD_CONTROLLER, 8, 0, 0, 4).pack(mav))


async def _settle() -> None:
    await asyncio.sleep(0.15)


def test_a_signed_frame_replayed_from_a_new_port_is_refused() -> None:
    async def scenario() -> None:
        async with MockFlightController(MockFcConfig(signing_key=KEY)) as fc:
            frame = _heartbeat_frame((1, 191), KEY)
            with (
                socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as first,
                socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as second,
            ):
                first.sendto(frame, ("127.0.0.1", fc.port))
                await _settle()
                assert fc.stats.received == 1 and fc.signing.replayed == 0
                second.sendto(frame, ("127.0.0.1", fc.port))  # same bytes, new source port
                await _settle()
                first.sendto(frame, ("127.0.0.1", fc.port))  # and again from the old one
                await _settle()
            assert fc.stats.received == 1
            assert fc.signing.replayed == 2 and fc.stats.bad_frames == 2

    run(scenario(), 30)


def test_one_forged_max_timestamp_frame_does_not_lock_the_peer_out(tmp_path: Path) -> None:
    async def scenario() -> None:
        cfg = MockFcConfig(signing_key=KEY)
        async with mock_and_link(cfg, signing_key_file=_key_file(tmp_path), timesync_rate_hz=20.0) as (
            fc,
            link,
        ):
            await link.wait_connected(3.0)
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as attacker:
                # Claim the companion's stream (1/191, link 0) towards the FC, and the FC's
                # stream (1/1) towards the companion, both at the largest timestamp there is.
                attacker.sendto(_heartbeat_frame((1, 191), WRONG_KEY, MAX_TIMESTAMP), ("127.0.0.1", fc.port))
                attacker.sendto(
                    _heartbeat_frame((1, 1), WRONG_KEY, MAX_TIMESTAMP),
                    ("127.0.0.1", link.local_udp_port),
                )
                await _settle()
            assert fc.signing.forged == 1 and link.signing.forged == 1
            fc_received, samples = fc.stats.received, link.clock_map.n_samples
            hb_before = link.stats.by_type.get("HEARTBEAT", 0)
            await asyncio.sleep(1.3)
            # Both directions still flow: the FC answers our TIMESYNC, we hear its heartbeat.
            assert fc.stats.received - fc_received >= 20
            assert link.clock_map.n_samples - samples >= 15
            assert link.stats.by_type.get("HEARTBEAT", 0) > hb_before
            assert fc.signing.replayed == 0 and link.signing.replayed == 0

    run(scenario(), 15)


def test_a_signed_mock_running_over_a_minute_can_be_joined(tmp_path: Path) -> None:
    """The mock's wall clock starts 70 s back and then reads now: as if it ran 70 s."""
    offset_s = [-70.0]

    def mock_wall_clock() -> float:
        return time.time() + offset_s[0]

    async def scenario() -> None:
        clock = WorldClock(wall_clock=mock_wall_clock)
        async with MockFlightController(MockFcConfig(signing_key=KEY), clock=clock) as fc:
            stamp_at_boot = fc.signing.timestamp
            await asyncio.sleep(0.3)  # it streams (≈ 60 signed frames)
            offset_s[0] = 0.0  # … 70 s later
            lag = signing_timestamp() - fc.signing.timestamp
            assert abs(lag) < TICKS_PER_S // 10  # the outgoing stamp follows the clock
            assert fc.signing.timestamp - stamp_at_boot > NEW_STREAM_WINDOW_TICKS
            from rotorloc.companion.mavlink.link import FlightControllerLink, LinkConfig

            cfg = LinkConfig(f"udpout://127.0.0.1:{fc.port}", signing_key_file=_key_file(tmp_path))
            async with FlightControllerLink(cfg) as link:
                await link.wait_connected(10.0)
                for _ in range(5):  # five more signed frames after the heartbeat, each one accepted
                    await link.recv("ATTITUDE", 2.0)
                assert link.signing.stale == 0 and link.signing.goodsig_count > 5

    run(scenario(), 40)


def test_signing_state_refuses_bad_keys_and_link_ids() -> None:
    with pytest.raises(ValueError, match="must be 32 bytes, got 5"):
        ClockedSigning(b"short")
    with pytest.raises(ValueError, match="link id must be 0..255, got 256"):
        ClockedSigning(KEY, link_id=256)


def test_outgoing_timestamps_strictly_increase_within_one_clock_tick() -> None:
    frozen = time.time()
    s: Any = ClockedSigning(KEY, wall_clock=lambda: frozen)
    first = s.timestamp
    stamps = []
    for _ in range(5):  # what sign_packet does per frame: read, then add one
        stamps.append(s.timestamp)
        s.timestamp += 1
    assert stamps == [first + i for i in range(5)]


def test_a_new_stream_may_lag_our_clock_by_at_most_a_minute() -> None:
    d = load_dialect()
    receiver = d.MAVLink(None, srcSystem=1, srcComponent=1)
    state = configure_signing(receiver, KEY)
    now = signing_timestamp()
    stale = _heartbeat_frame((1, 191), KEY, now - NEW_STREAM_WINDOW_TICKS - TICKS_PER_S)  # 61 s
    fresh = _heartbeat_frame((1, 192), KEY, now - NEW_STREAM_WINDOW_TICKS + TICKS_PER_S)  # 59 s
    receiver.robust_parsing = True
    got = [m.get_type() for m in receiver.parse_buffer(stale + fresh) or []]
    assert got == ["BAD_DATA", "HEARTBEAT"]
    assert state.stale == 1 and state.stream_timestamps == {(0, 1, 192): now - 59 * TICKS_PER_S}
