"""Random and corrupted frames: the mock FC and the companion link never crash, count the
errors, and keep working."""

from __future__ import annotations

import asyncio
import random
import socket

import pytest
from _mavlink_harness import mock_and_link, run
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from rotorloc.sim.mavlink_dialect import load_dialect
from rotorloc.sim.mock_fc.server import MockFcConfig, MockFlightController

ADDR = ("127.0.0.1", 40000)


@pytest.fixture(scope="module")
def offline_fc() -> MockFlightController:
    """A mock FC fed directly (no socket): send() is a no-op until start()."""
    return MockFlightController(MockFcConfig())


def _valid_frames() -> list[bytes]:
    d = load_dialect()
    mav = d.MAVLink(None, srcSystem=1, srcComponent=191)
    msgs = [
        mav.heartbeat_encode(d.MAV_TYPE_ONBOARD_CONTROLLER, 8, 0, 0, 4),
        mav.command_long_encode(1, 1, d.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0),
        mav.param_request_read_encode(1, 1, b"EKF2_EV_CTRL", -1),
        mav.timesync_encode(0, 123456789),
        mav.vision_position_estimate_encode(1, 2.0, 2.0, -1.0, 0, 0, 0),
        mav.rotorloc_phase_plan_rotor_encode(1, 1, 5, 0, 4, 10, 0.34, [1.0] * 16, 0.0),
        mav.rotorloc_phase_plan_activate_encode(1, 1, 5, 0, 0),
        mav.rotorloc_phase_plan_stop_encode(1, 1, 0),
    ]
    return [bytes(m.pack(mav)) for m in msgs]


FRAMES = _valid_frames()


def _command_count(fc: MockFlightController) -> int:
    return sum(fc.stats.commands.values())


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(st.binary(max_size=400), max_size=8))
def test_random_datagrams_never_crash_the_fc_and_a_valid_frame_still_works(
    offline_fc: MockFlightController, datagrams: list[bytes]
) -> None:
    before = offline_fc.stats.bad_frames
    for data in datagrams:
        offline_fc.datagram_received(data, ADDR)
    if any(datagrams):
        assert offline_fc.stats.bad_frames >= before  # counted, not raised
    n = _command_count(offline_fc)
    offline_fc.datagram_received(FRAMES[1], ADDR)  # a good COMMAND_LONG right after
    assert _command_count(offline_fc) == n + 1


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    st.sampled_from(range(len(FRAMES))),
    st.lists(st.tuples(st.integers(0, 10_000), st.integers(0, 7)), min_size=1, max_size=4),
    st.integers(0, 2),
)
def test_corrupted_frames_are_counted_as_bad_and_never_acted_on(
    offline_fc: MockFlightController, which: int, flips: list[tuple[int, int]], mode: int
) -> None:
    frame = bytearray(FRAMES[which])
    if mode == 0:  # bit flips anywhere after the start marker
        for pos, bit in flips:
            frame[1 + pos % (len(frame) - 1)] ^= 1 << bit
    elif mode == 1:  # truncated
        frame = frame[: 1 + flips[0][0] % (len(frame) - 1)]
    else:  # two frames glued with garbage between
        frame = frame + bytes(b % 256 for b, _ in flips) + FRAMES[1]
    received, bad = offline_fc.stats.received, offline_fc.stats.bad_frames
    offline_fc.datagram_received(bytes(frame), ADDR)
    got = offline_fc.stats.received - received
    if mode in (0, 1) and bytes(frame) != FRAMES[which]:
        # CRC-16/MCRF4XX with the CRC extra catches these; a flip that lands in the
        # payload of a message too short to carry it could be MAVLink 2 truncation-legal,
        # but then the CRC still covers every byte sent.
        assert got == 0 and offline_fc.stats.bad_frames > bad
    if mode == 2:
        assert got >= 1  # the trailing valid frame


def test_socket_fuzz_on_both_ends_then_both_still_work() -> None:
    rng = random.Random(6)

    async def scenario() -> None:
        async with mock_and_link(link_timeout_s=2.0) as (fc, link):
            await link.wait_connected(3.0)
            targets = [("127.0.0.1", fc.port), ("127.0.0.1", link.local_udp_port)]
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                for i in range(1500):
                    if i % 3 == 0:
                        data = bytearray(rng.choice(FRAMES))
                        data[rng.randrange(1, len(data))] ^= 1 << rng.randrange(8)
                    else:
                        data = bytearray(rng.randbytes(rng.randrange(1, 300)))
                        if rng.random() < 0.5:
                            data[0] = 0xFD  # looks like a MAVLink 2 frame start
                    s.sendto(bytes(data), targets[i % 2])
                    if i % 100 == 0:
                        await asyncio.sleep(0.01)  # let both ends read
            await asyncio.sleep(0.3)
            assert fc.stats.bad_frames > 100 and link.stats.bad_frames > 100
            assert link.connected
            await link.recv("ATTITUDE", 2.0)
            from rotorloc.companion.mavlink.params import ParamClient

            assert await ParamClient(link).read("EKF2_EV_CTRL") == (0, 6)

    run(scenario(), 20)
