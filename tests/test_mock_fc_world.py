"""The mock's world: one clock, the scripted flight in the room, the vision sink."""

from __future__ import annotations

import asyncio
import math

import numpy as np
import pytest
from _mavlink_harness import mock_and_link, run
from rotorloc.sim.config import load_scene
from rotorloc.sim.mock_fc.clock import WorldClock
from rotorloc.sim.mock_fc.flight import FlightScript, parse_script
from rotorloc.sim.mock_fc.server import MockFcConfig
from rotorloc.sim.mock_fc.vision_sink import VisionSink


def test_world_clock_fc_view_has_offset_and_drift() -> None:
    c = WorldClock(real_time=False, fc_boot_offset_s=10.0, fc_drift_ppm=100.0)
    assert c.now() == 0.0 and c.fc_time_s() == pytest.approx(10.001)
    c.advance(90.0)
    assert c.fc_time_s() == pytest.approx(100.0 * (1 + 1e-4))
    assert c.world_time_of_fc(c.fc_time_s(12.3)) == pytest.approx(12.3)
    with pytest.raises(ValueError, match="backwards"):
        c.advance(-1.0)
    with pytest.raises(RuntimeError, match="stepped"):
        WorldClock().advance(1.0)


def test_flight_script_is_smooth_stays_in_the_room_and_repeats() -> None:
    f = FlightScript("hover:1;yaw:360:4;move:1.5,3.5,1.2:2;move:2.5,2.5,1.2:2")
    ts = np.arange(0.0, 2 * f.period_s, 0.01)
    poses = [f.pose(t) for t in ts]
    xy = np.array([(p.x_m, p.y_m) for p in poses])
    assert xy.min() >= 0.93 - 1e-9 and xy.max() <= 5.0 - 0.93 + 1e-9
    az = np.array([p.azimuth_rad for p in poses])
    assert np.max(np.abs(np.diff(az))) < 0.05 and np.max(np.abs(np.diff(xy, axis=0))) < 0.02
    # Velocity is the derivative of position (finite differences, smooth-step profile).
    vx = np.array([p.vx_m_s for p in poses])
    assert np.allclose(np.gradient(xy[:, 0], ts)[5:-5], vx[5:-5], atol=0.02)
    assert f.pose(0.5).azimuth_rad == 0.0 and f.pose(3.0).azimuth_rad == pytest.approx(math.pi)
    assert f.pose(f.period_s + 3.0).azimuth_rad == pytest.approx(3 * math.pi)  # unwrapped: one more turn
    p = f.pose(0.0)
    assert p.ned_m == (2.5, 2.5, -1.2) and p.yaw_ned_rad == pytest.approx(math.pi / 2)


@pytest.mark.parametrize(
    ("script", "match"),
    [
        ("hover", "segment 1"),
        ("yaw:90", "segment 1"),
        ("hover:1;move:1,2:3", "segment 2"),
        ("hover:0", "duration must be > 0"),
        ("move:0.2,2.5,1:2", "not inside the room"),
        ("", "empty"),
    ],
)
def test_bad_flight_scripts_are_refused(script: str, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        FlightScript(script) if "inside" in match else parse_script(script)


def test_a_flight_in_a_3d_room_stays_between_its_floor_and_its_ceiling() -> None:
    room = load_scene("room3d-5x5x3").room
    pose = FlightScript("move:1.8,3.0,1.8:3;hover:2", room=room).pose(3.0)
    assert pose.ned_m == (3.0, 1.8, -1.8)  # NED: north is the room's y
    with pytest.raises(ValueError, match=r"\(1\.8, 3, 3\.2\) m is not inside the room .* floor and ceiling"):
        FlightScript("move:1.8,3.0,3.2:3;hover:2", room=room)


def test_vision_sink_measures_latency_and_error_against_truth() -> None:
    clock = WorldClock(real_time=False, fc_boot_offset_s=3.0)
    flight = FlightScript()
    sink = VisionSink(clock, flight)

    class Msg:
        def __init__(self, usec: int, x: float, y: float, z: float, yaw: float) -> None:
            self.usec, self.x, self.y, self.z, self.yaw = usec, x, y, z, yaw

    for i in range(50):
        t_sample = 1.0 + 0.1 * i
        truth = flight.pose(t_sample)
        n, e, d = truth.ned_m
        clock.advance(t_sample + 0.2 - clock.now())  # arrives 0.2 s after its sample time
        sink.record(Msg(0, n + 0.03, e - 0.04, d, truth.yaw_ned_rad), clock.now(), clock.fc_time_s(t_sample))
    s = sink.summary()
    assert s["count"] == 50 and s["rate_hz"] == pytest.approx(10.0)
    assert s["latency_mean_s"] == pytest.approx(0.2, abs=1e-6)
    assert s["rms_error_xy_m"] == pytest.approx(0.05, abs=1e-6)
    sink.record(Msg(0, 0.0, 0.0, 0.0, 0.0), clock.now(), None)  # PX4 not synced: on arrival
    assert not sink.samples[-1].stamp_valid and math.isnan(sink.samples[-1].latency_s)


def test_telemetry_rates_follow_set_message_interval() -> None:
    async def scenario() -> None:
        cfg = MockFcConfig()
        async with mock_and_link(cfg) as (fc, link):
            await link.wait_connected(3.0)
            d = link.dialect

            async def count(name: str, seconds: float) -> int:
                with link.subscribe(name) as sub:
                    await asyncio.sleep(seconds)
                    return sub.queue.qsize()

            async def rate_hz(name: str, n: int = 12) -> float:
                """The stream's rate from the FC's own stamps: 1 / the median interval of n
                messages (a stall of this process, on a loaded machine, is one long interval)."""
                with link.subscribe(name) as sub:
                    stamps = [(await sub.get(5.0)).time_usec for _ in range(n)]
                return 1e6 / float(np.median(np.diff(stamps)))

            assert 9.0 <= await rate_hz("ESC_STATUS") <= 11.0  # PX4 onboard default 10 Hz
            cmd = link.mav.command_long_encode(
                1,
                1,
                d.MAV_CMD_SET_MESSAGE_INTERVAL,
                0,
                d.MAVLINK_MSG_ID_ESC_STATUS,
                20_000,
                0,
                0,
                0,
                0,
                0,
            )
            with link.subscribe("COMMAND_ACK") as acks:
                link.send(cmd)
                ack = await acks.get(1.0)
            assert (ack.command, ack.result) == (
                d.MAV_CMD_SET_MESSAGE_INTERVAL,
                d.MAV_RESULT_ACCEPTED,
            )
            assert 45.0 <= await rate_hz("ESC_STATUS", 40) <= 55.0  # 50 Hz
            link.send(
                link.mav.command_long_encode(
                    1,
                    1,
                    d.MAV_CMD_SET_MESSAGE_INTERVAL,
                    0,
                    d.MAVLINK_MSG_ID_ESC_STATUS,
                    -1,
                    0,
                    0,
                    0,
                    0,
                    0,
                )
            )
            await asyncio.sleep(0.2)
            assert await count("ESC_STATUS", 0.5) == 0
            # REQUEST_MESSAGE for the two messages MAVSDK asks for on connect.
            for msg_id, name in (
                (d.MAVLINK_MSG_ID_AUTOPILOT_VERSION, "AUTOPILOT_VERSION"),
                (d.MAVLINK_MSG_ID_HOME_POSITION, "HOME_POSITION"),
            ):
                link.send(link.mav.command_long_encode(1, 1, d.MAV_CMD_REQUEST_MESSAGE, 0, msg_id, 0, 0, 0, 0, 0, 0))
                reply = await link.recv(name, 1.0)
                assert reply.get_type() == name
            assert fc.stats.commands[d.MAV_CMD_REQUEST_MESSAGE] == 2

    run(scenario(), 20)


def test_rotorloc_mock_fc_cli_serves_and_reports_the_vision_sink() -> None:
    import re
    import sys
    from pathlib import Path

    from rotorloc.companion.mavlink.link import FlightControllerLink, LinkConfig

    root = Path(__file__).resolve().parents[1]

    async def scenario() -> None:
        proc = await asyncio.create_subprocess_exec(
            sys.executable,
            "-m",
            "rotorloc.companion.cli",
            "mock-fc",
            "--port",
            "0",
            "--duration",
            "4",
            "--report-every",
            "0",
            "--rate",
            "ESC_STATUS=25",
            stdout=asyncio.subprocess.PIPE,
            stderr=asyncio.subprocess.STDOUT,
            cwd=root,
        )
        try:
            first = (await asyncio.wait_for(proc.stdout.readline(), 20)).decode()
            m = re.search(r"on udp 127\.0\.0\.1:(\d+)", first)
            assert m, first
            async with FlightControllerLink(LinkConfig(f"udpout://127.0.0.1:{m.group(1)}")) as link:
                await link.wait_connected(3.0)
                with link.subscribe("ESC_STATUS") as sub:
                    await asyncio.sleep(1.0)
                    assert 12 <= sub.queue.qsize() <= 30  # --rate ESC_STATUS=25
                for _ in range(5):
                    link.send(link.mav.vision_position_estimate_encode(0, 2.5, 2.5, -1.2, 0, 0, 0))
            rest = (await asyncio.wait_for(proc.stdout.read(), 20)).decode()
            assert await proc.wait() == 0
            assert '"count": 5.0' in rest, rest
        finally:
            if proc.returncode is None:
                proc.kill()
                await proc.wait()

    run(scenario(), 40)
