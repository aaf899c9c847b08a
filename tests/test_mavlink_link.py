"""The companion link against the mock flight controller over real UDP on 127.0.0.1."""

from __future__ import annotations

import asyncio
import math
import os
import socket
from pathlib import Path

import pytest
from _mavlink_harness import mock_and_link, run
from rotorloc.companion.mavlink.link import FlightControllerLink, LinkConfig
from rotorloc.sim.mavlink_dialect import load_dialect
from rotorloc.sim.mock_fc.server import MockFcConfig, MockFlightController


def test_link_connects_and_receives_fc_telemetry() -> None:
    async def scenario() -> None:
        async with mock_and_link() as (fc, link):
            await link.wait_connected(3.0)
            hb = link.last_heartbeat
            assert (hb.type, hb.autopilot) == (
                link.dialect.MAV_TYPE_QUADROTOR,
                link.dialect.MAV_AUTOPILOT_PX4,
            )
            att = await link.recv("ATTITUDE", 2.0)
            phase = await link.recv("ROTORLOC_ROTOR_PHASE", 2.0)
            esc = await link.recv("ESC_STATUS", 2.0)
            assert phase.valid == 0b1111 and all(0 <= a < 6.2832 for a in phase.angle)
            assert all(1380 < rpm < 1440 for rpm in esc.rpm)  # hover 1408 rpm ± phase noise
            # Against the truth at the message's own FC time: a loaded host may deliver it late.
            truth = fc.flight.pose(fc.clock.world_time_of_fc(att.time_boot_ms * 1e-3))
            assert abs(math.remainder(att.yaw - truth.yaw_ned_rad, 2 * math.pi)) < 0.01
            # The FC sees us as an onboard controller.
            await asyncio.sleep(1.1)
            assert fc.stats.received > 0

    run(scenario(), 15)


def test_timesync_estimates_the_fc_clock_offset_and_drift() -> None:
    drift_ppm = 5000.0  # large so that 2 s of loopback exchanges resolve it

    async def scenario() -> None:
        cfg = MockFcConfig(fc_drift_ppm=drift_ppm, fc_boot_offset_s=42.0)
        async with mock_and_link(cfg, timesync_rate_hz=20.0) as (fc, link):
            await link.wait_connected(3.0)
            await asyncio.sleep(2.5)
            est = link.clock_map.estimate()
            assert est is not None and est.n_samples >= 20
            assert abs(est.drift_ppm - drift_ppm) < max(4 * est.drift_sigma * 1e6, 300.0)
            assert est.drift_sigma * 1e6 < 300.0
            # Predicted FC time now vs the mock's own clock.
            local = link.now()
            fc_pred, sigma = link.clock_map.local_to_fc(local)
            fc_true = fc.clock.fc_time_s(fc.clock.now())
            assert abs(fc_pred - fc_true) < max(5 * sigma, 2e-3)

    run(scenario(), 15)


def test_messages_from_another_system_are_ignored() -> None:
    async def scenario() -> None:
        # An autopilot with system id 2 while the link expects 1: never "connected".
        async with MockFlightController(MockFcConfig(system_id=2)) as fc:
            cfg = LinkConfig(f"udpout://127.0.0.1:{fc.port}", fc_system_id=1)
            async with FlightControllerLink(cfg) as link:
                with link.subscribe() as sub:
                    with pytest.raises(TimeoutError, match="no HEARTBEAT from flight controller 1/1"):
                        await link.wait_connected(1.5)
                    assert sub.queue.empty()
                assert link.stats.foreign > 20 and link.stats.received == 0

    run(scenario(), 15)


def test_foreign_sender_on_the_same_link_is_dropped_but_fc_still_heard() -> None:
    async def scenario() -> None:
        async with mock_and_link() as (fc, link):
            await link.wait_connected(3.0)
            d = load_dialect()
            intruder = d.MAVLink(None, srcSystem=1, srcComponent=99)  # right system, wrong component
            local_port = link.local_udp_port
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                for _ in range(10):
                    s.sendto(
                        intruder.heartbeat_encode(2, 12, 0, 0, 4).pack(intruder),
                        ("127.0.0.1", local_port),
                    )
                await asyncio.sleep(0.3)
            assert link.stats.foreign >= 10
            assert all(m.get_srcComponent() == 1 for m in [await link.recv("HEARTBEAT", 2.0)])

    run(scenario(), 15)


async def _until_lost(link: FlightControllerLink, timeout_s: float = 4.0) -> None:
    """Until the link has noticed that the FC's heartbeats stopped (fails after `timeout_s`)."""
    for _ in range(round(timeout_s / 0.1)):
        await asyncio.sleep(0.1)
        if not link.connected:
            return
    raise AssertionError(f"the link still says connected {timeout_s} s after the FC went away")


def test_link_reconnects_after_the_fc_restarts() -> None:
    async def scenario() -> None:
        fc = MockFlightController(MockFcConfig())
        await fc.start()
        port = fc.port
        cfg = LinkConfig(f"udpout://127.0.0.1:{port}", link_timeout_s=0.5, reconnect_backoff_s=(0.1, 0.4))
        async with FlightControllerLink(cfg) as link:
            await link.wait_connected(3.0)
            await fc.close()
            await _until_lost(link)
            fc2 = MockFlightController(MockFcConfig(port=port))
            await fc2.start()
            try:
                await link.wait_connected(4.0)
                assert link.stats.reconnects >= 1
                await link.recv("ATTITUDE", 2.0)
            finally:
                await fc2.close()

    run(scenario(), 20)


def test_link_closes_cleanly_after_the_fc_went_away() -> None:
    """Closing a dropped link while PX4's fast TIMESYNC stream is on has nobody to tell."""

    async def scenario() -> None:
        fc = MockFlightController(MockFcConfig())
        await fc.start()
        cfg = LinkConfig(f"udpout://127.0.0.1:{fc.port}", link_timeout_s=0.5, reconnect_backoff_s=(5.0, 5.0))
        link = FlightControllerLink(cfg)
        await link.start()
        await link.wait_connected(3.0)
        assert link.fc_timesync.active
        await fc.close()
        await _until_lost(link)
        await link.close()  # raised "link is not open" when the boost was still active

    run(scenario(), 15)


def _key_file(tmp_path: Path, name: str, key: bytes) -> str:
    p = tmp_path / name
    p.write_bytes(key)
    os.chmod(p, 0o600)
    return str(p)


def test_signed_link_talks_and_unsigned_or_wrong_key_is_refused(tmp_path: Path) -> None:
    key = bytes(range(1, 33))
    good = _key_file(tmp_path, "good.key", key)
    wrong = _key_file(tmp_path, "wrong.key", bytes(32))

    async def scenario() -> None:
        cfg = MockFcConfig(signing_key=key)
        async with mock_and_link(cfg, signing_key_file=good, timesync_rate_hz=10.0) as (fc, link):
            await link.wait_connected(3.0)
            await asyncio.sleep(0.5)
            assert link.clock_map.n_samples > 0  # the FC accepted our signed TIMESYNC
            assert fc.stats.bad_frames == 0
        async with mock_and_link(cfg, timesync_rate_hz=10.0) as (fc, link):  # companion unsigned
            await asyncio.sleep(0.8)
            assert link.clock_map.n_samples == 0 and fc.stats.bad_frames > 0 and fc.stats.received == 0
        async with mock_and_link(cfg, signing_key_file=wrong) as (fc, link):  # wrong key
            # The FC never learns a peer from badly signed frames: push to the link directly.
            await asyncio.sleep(0.2)  # the link's socket is bound by its first heartbeat
            assert link.local_udp_port is not None
            fc.config.udpout.append(("127.0.0.1", link.local_udp_port))
            with pytest.raises(TimeoutError):
                await link.wait_connected(1.0)
            assert fc.stats.bad_frames > 0 and fc.stats.received == 0
            assert link.stats.bad_frames > 10 and link.stats.received == 0

    run(scenario(), 20)


def test_send_rate_is_limited_but_heartbeats_pass() -> None:
    async def scenario() -> None:
        async with mock_and_link(max_send_rate_hz=20.0, send_burst=5) as (fc, link):
            await link.wait_connected(3.0)
            d = link.dialect
            msgs = [link.mav.vision_position_estimate_encode(0, 1.0, 1.0, -1.0, 0, 0, 0) for _ in range(50)]
            sent = sum(link.send(m) for m in msgs)
            assert sent == 5 and link.stats.rate_limited == 45
            assert link.send(link.mav.heartbeat_encode(d.MAV_TYPE_ONBOARD_CONTROLLER, 8, 0, 0, 4))
            t0 = link.now()
            for m in msgs[:10]:
                await link.send_wait(m)
            assert link.now() - t0 >= 0.4  # 10 more at 20 Hz (bucket empty)

    run(scenario(), 15)


def test_link_config_rejects_bad_values() -> None:
    with pytest.raises(ValueError, match="fc_system_id must be 1..255"):
        LinkConfig("udpout://127.0.0.1:1", fc_system_id=0)
    with pytest.raises(ValueError, match="cannot parse link URL"):
        LinkConfig("bogus")


def test_link_over_a_serial_url_through_a_pty() -> None:
    """serial:///dev/pts/N:921600 — a pseudo-terminal bridged to the mock's UDP port."""
    import tty

    async def scenario() -> None:
        async with MockFlightController(MockFcConfig()) as fc:
            master, slave = os.openpty()
            tty.setraw(slave)
            loop = asyncio.get_running_loop()

            class Bridge(asyncio.DatagramProtocol):
                def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
                    os.write(master, data)  # FC → serial line

            transport, _ = await loop.create_datagram_endpoint(Bridge, remote_addr=("127.0.0.1", fc.port))
            loop.add_reader(master, lambda: transport.sendto(os.read(master, 4096)))  # serial → FC
            try:
                cfg = LinkConfig(f"serial://{os.ttyname(slave)}:921600", timesync_rate_hz=10.0)
                async with FlightControllerLink(cfg) as link:
                    await link.wait_connected(3.0)
                    await link.recv("ROTORLOC_ROTOR_PHASE", 2.0)
                    await asyncio.sleep(0.5)
                    assert link.clock_map.n_samples > 0  # TIMESYNC round trips over the serial path
            finally:
                loop.remove_reader(master)
                transport.close()
                os.close(master)
                os.close(slave)

    run(scenario(), 15)


def test_companion_heartbeat_identifies_an_onboard_controller() -> None:
    """HEARTBEAT from the companion: MAV_TYPE_ONBOARD_CONTROLLER, no autopilot, compid 191."""

    async def scenario() -> None:
        d = load_dialect()
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as fake_fc:
            fake_fc.bind(("127.0.0.1", 0))
            fake_fc.setblocking(False)
            cfg = LinkConfig(f"udpout://127.0.0.1:{fake_fc.getsockname()[1]}", heartbeat_rate_hz=5.0)
            async with FlightControllerLink(cfg):
                loop = asyncio.get_running_loop()
                parser = d.MAVLink(None)
                for _ in range(20):
                    data = await asyncio.wait_for(loop.sock_recv(fake_fc, 4096), 2.0)
                    hbs = [m for m in parser.parse_buffer(data) or [] if m.get_type() == "HEARTBEAT"]
                    if hbs:
                        break
                hb = hbs[0]
                assert (hb.type, hb.autopilot) == (
                    d.MAV_TYPE_ONBOARD_CONTROLLER,
                    d.MAV_AUTOPILOT_INVALID,
                )
                assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 191)
                assert data[0] == 0xFD  # MAVLink 2 frame (v2 start marker)

    run(scenario(), 10)


def test_link_status_reports_rates_clock_and_identity() -> None:
    from rotorloc.companion.link_status import link_status

    async def scenario() -> None:
        async with MockFlightController(MockFcConfig(fc_drift_ppm=0.0)) as fc:
            cfg = LinkConfig(f"udpout://127.0.0.1:{fc.port}", timesync_rate_hz=10.0)
            report = await link_status(cfg, seconds=1.5, connect_timeout_s=3.0)
        assert (report["autopilot"], report["vehicle_type"]) == (
            "MAV_AUTOPILOT_PX4",
            "MAV_TYPE_QUADROTOR",
        )
        assert report["rates_hz"]["ATTITUDE"] == pytest.approx(100.0, rel=0.35)  # PX4 Onboard
        assert report["rates_hz"]["ESC_STATUS"] == pytest.approx(10.0, rel=0.4)
        assert report["clock"]["samples"] >= 10 and report["stats"]["bad_frames"] == 0
        sync = report["px4_timesync"]  # the boosted stream, answered: not yet enough for PX4 in 1.5 s
        assert sync["answered_in_gate"] >= 50 and sync["synced"] == (sync["answered_in_gate"] >= sync["needed"])

    run(scenario(), 15)
