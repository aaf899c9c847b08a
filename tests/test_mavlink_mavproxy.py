"""MAVProxy (PyPI) as a real MAVLink router between the mock FC and the companion link.

mock FC ⇄ MAVProxy (--master udpout) ⇄ MAVProxy --out udpout ⇄ companion link (udpin).
MAVProxy parses with its own dialect and forwards the project messages it does not know.

Vision timestamps through MAVProxy ("0 % in FC time against 100 % direct"):
MAVProxy forwards TIMESYNC both ways, but its Python main loop adds latency to every hop.
PX4 discards TIMESYNC answers whose round trip is ≥ 10 ms (Timesync.hpp MAX_RTT_SAMPLE), so
through MAVProxy its filter rarely or never reaches the 500 accepted answers it needs and
`sync_stamp` keeps returning the arrival time: every estimate is stamped on arrival.
Measured on the loaded 2-core dev host (2026-12-17, other jobs running, load ≈ 15):
round trip through MAVProxy median 48 ms (deciles 20-83 ms), 5 of 312 answers accepted in
6 s; direct median 1.1 ms, 423 of 505 accepted. Unloaded, the MAVProxy round trip was
≈ 10 ms median: right on the gate. Nothing on the companion can fix a router's latency:
link the companion to its own PX4 MAVLink instance (TELEM2 serial or a UDP port); the link
warns (fc_timesync.slow_path) when its own round trips exceed the gate.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator
from pathlib import Path

import pytest
from _mavlink_harness import run
from rotorloc.companion.mavlink.link import FlightControllerLink, LinkConfig
from rotorloc.companion.mavlink.plan_client import PlanClient
from rotorloc.sim.mock_fc.mavproxy import find_mavproxy, free_udp_port, start_mavproxy, stop_mavproxy
from rotorloc.sim.mock_fc.server import MockFcConfig, MockFlightController
from rotorloc.sim.presets import slow_sine

MAVPROXY = find_mavproxy()
pytestmark = pytest.mark.skipif(
    MAVPROXY is None,
    reason="MAVProxy not installed (make setup installs it: pip install --no-deps mavproxy)",
)


@contextlib.asynccontextmanager
async def _through_mavproxy(tmp_path: Path) -> AsyncIterator[tuple[MockFlightController, FlightControllerLink]]:
    """A mock FC, MAVProxy routing it, and a connected companion link behind the router."""
    async with MockFlightController(MockFcConfig()) as fc:
        out_port = free_udp_port()
        proc = await start_mavproxy(str(MAVPROXY), fc.port, out_port, tmp_path)
        try:
            async with FlightControllerLink(LinkConfig(f"udpin://127.0.0.1:{out_port}")) as link:
                await link.wait_connected(20.0)
                yield fc, link
        finally:
            await stop_mavproxy(proc)


def test_vision_stamps_through_mavproxy_follow_px4s_timesync_round_trip_gate(tmp_path: Path) -> None:
    from rotorloc.companion.mavlink.fc_timesync import PX4_MAX_RTT_SAMPLE_S
    from rotorloc.sim.mock_fc.timesync import CONVERGENCE_WINDOW

    async def scenario() -> None:
        async with _through_mavproxy(tmp_path) as (fc, link):
            await asyncio.sleep(4.0)  # the boosted TIMESYNC stream runs through MAVProxy
            st = fc.timesync.stats
            answers = st.accepted + st.high_rtt
            assert answers >= 100  # PX4's requests and our answers both cross MAVProxy
            assert fc.timesync.converged == (st.accepted >= CONVERGENCE_WINDOW)
            rtt_s = link.clock_map.estimate().rtt_median_s  # the same path, our requests
            if rtt_s >= 1.5 * PX4_MAX_RTT_SAMPLE_S:
                assert st.high_rtt > st.accepted  # PX4 refuses most of them too
            for _ in range(3):  # judged on a batch during which PX4's state did not change
                converged = fc.timesync.converged
                fc.sink.samples.clear()
                for _ in range(10):
                    usec = int((link.now() - 0.1) * 1e6)  # our clock, as the publisher sends
                    assert link.send(link.mav.vision_position_estimate_encode(usec, 2.5, 2.5, -1.2, 0, 0, 0))
                    await asyncio.sleep(0.03)
                await asyncio.sleep(0.3)
                if fc.timesync.converged == converged:
                    break
            s = fc.sink.summary()
            assert s["count"] == 10
            if converged:
                assert s["stamped_fraction"] == 1.0
                assert s["latency_mean_s"] == pytest.approx(0.1, abs=0.03)
            else:  # PX4 stamps on arrival: the estimate's age is lost
                assert s["stamped_fraction"] == 0.0

    run(scenario(), 45)


def test_companion_flies_a_plan_through_mavproxy(tmp_path: Path) -> None:
    async def scenario() -> None:
        async with _through_mavproxy(tmp_path) as (fc, link):
            phase = await link.recv("ROTORLOC_ROTOR_PHASE", 3.0)  # unknown to MAVProxy, forwarded
            assert phase.valid == 0b1111
            ack = await PlanClient(link, ack_timeout_s=1.0).fly(slow_sine(), plan_id=3)
            assert ack.accepted, ack
            assert fc.contract.active_plan_id == 3
            # The FC saw the companion's own ids through the router.
            assert fc.contract.owner == (link.config.system_id, link.config.component_id)
            assert link.stats.bad_frames == 0 and fc.stats.bad_frames == 0

    run(scenario(), 45)
