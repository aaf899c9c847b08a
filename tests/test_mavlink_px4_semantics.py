"""PX4's semantics, not ours: TIMESYNC and sync_stamp, ODOMETRY, message intervals.

The mock flight controller models PX4 from its source (sim/mock_fc/timesync.py, receiver.py):
vision `usec` is the companion's own clock, converted with PX4's TIMESYNC offset once its
filter has converged, the arrival time before that.
"""

from __future__ import annotations

import asyncio
import math
import time
from types import SimpleNamespace
from typing import Any

import pytest
from _mavlink_harness import run
from rotorloc.companion.mavlink.link import FlightControllerLink, LinkConfig
from rotorloc.sim.mavlink_dialect import load_dialect
from rotorloc.sim.mock_fc.receiver import (
    ONBOARD_RATES_HZ,
    message_id_of,
    message_rate_for_interval,
    odometry_pose,
)
from rotorloc.sim.mock_fc.server import DEFAULT_RATES_HZ, MockFcConfig, MockFlightController
from rotorloc.sim.mock_fc.timesync import CONVERGENCE_WINDOW, MAX_RTT_SAMPLE_US, Px4Timesync

COMPANION_CLOCK_OFFSET_S = 1000.0  # the companion's clock runs this far ahead of monotonic
SAMPLE_AGE_S = 0.1  # each estimate describes the pose this long before it is sent


# --- PX4's Timesync filter, fed exchanges with a known offset --------------------------------


def _exchange(ts: Px4Timesync, fc_now_us: int, offset_us: int, rtt_us: int) -> None:
    """PX4 sent at fc_now − rtt, the companion stamped midway (its clock = FC − offset)."""
    sent_us = fc_now_us - rtt_us
    remote_us = sent_us + rtt_us // 2 - offset_us
    ts.update(fc_now_us, remote_us * 1000, sent_us * 1000)


def test_px4_timesync_converges_after_its_window_and_stamps_on_arrival_before() -> None:
    ts = Px4Timesync()
    offset_us = -41_234_567  # FC − companion (the companion booted earlier: tc1 > 0)
    for i in range(CONVERGENCE_WINDOW - 1):
        _exchange(ts, 10_000_000 + 100_000 * i, offset_us, 400)
    assert not ts.converged
    assert ts.sync_stamp(5_000_000, arrival_us=777) == 777  # not converged: arrival time
    _exchange(ts, 70_000_000, offset_us, 400)
    assert ts.converged and ts.stats.accepted == CONVERGENCE_WINDOW
    assert ts.sync_stamp(5_000_000, arrival_us=777) == pytest.approx(5_000_000 + offset_us, abs=2)


def test_px4_timesync_ignores_slow_round_trips_and_resets_after_a_time_jump() -> None:
    ts = Px4Timesync()
    for i in range(20):
        _exchange(ts, 1_000_000 + 100_000 * i, 5_000, MAX_RTT_SAMPLE_US)  # 10 ms: refused
    assert ts.stats.high_rtt == 20 and ts.sequence == 0
    for i in range(CONVERGENCE_WINDOW):
        _exchange(ts, 10_000_000 + 100_000 * i, 5_000, MAX_RTT_SAMPLE_US - 100)
    assert ts.converged
    jumped = 5_000 + 2_000_000  # the companion's clock jumped 2 s
    for i in range(10):
        _exchange(ts, 70_000_000 + 100_000 * i, jumped, 400)
    assert ts.converged and ts.stats.high_deviation == 10 and ts.stats.resets == 0
    _exchange(ts, 72_000_000, jumped, 400)  # the 11th in a row: "Time jump detected"
    assert ts.stats.resets == 1 and not ts.converged and ts.sequence == 0


# --- the real link against the mock over UDP --------------------------------------------------


def _companion_clock() -> float:
    return time.monotonic() + COMPANION_CLOCK_OFFSET_S


async def _send_estimates(fc: MockFlightController, link: FlightControllerLink, n: int) -> None:
    while fc.clock.now() < SAMPLE_AGE_S:  # a sample that old must lie inside the world's flight
        await asyncio.sleep(0.01)
    for _ in range(n):
        sample_local_s = link.now() - SAMPLE_AGE_S
        world_s = fc.clock.now() - SAMPLE_AGE_S  # the same instant on the world clock
        n_m, e_m, d_m = fc.flight.pose(world_s).ned_m
        yaw = fc.flight.pose(world_s).yaw_ned_rad
        msg = link.mav.vision_position_estimate_encode(
            int(sample_local_s * 1e6), n_m + 0.03, e_m + 0.04, d_m, 0.0, 0.0, yaw
        )
        assert link.send(msg)
        await asyncio.sleep(0.03)
    await asyncio.sleep(0.1)


def test_vision_usec_in_companion_time_lands_at_fc_time_after_convergence() -> None:
    async def scenario() -> None:
        cfg = MockFcConfig(fc_boot_offset_s=42.0, flight_script="yaw:360:3;hover:1")
        async with MockFlightController(cfg) as fc:
            link_cfg = LinkConfig(f"udpout://127.0.0.1:{fc.port}", fc_timesync_boost_hz=250.0)
            async with FlightControllerLink(link_cfg, clock=_companion_clock) as link:
                await link.wait_connected(3.0)
                await _send_estimates(fc, link, 5)  # PX4 has not converged: arrival time
                early = list(fc.sink.samples)
                assert len(early) == 5 and not any(s.stamp_valid for s in early)
                assert all(math.isnan(s.latency_s) for s in early)
                deadline = time.monotonic() + 40.0  # 2 s at 250 Hz; a loaded host is far slower
                while not link.fc_synced and time.monotonic() < deadline:
                    # the companion's view never runs ahead of PX4's filter (the publisher holds on it)
                    assert fc.timesync.converged or not link.fc_synced
                    await asyncio.sleep(0.05)
                assert link.fc_synced and fc.timesync.converged, fc.timesync.stats
                # The offset PX4 learned is the true one: FC boot clock − companion clock.
                true_offset_s = fc.clock.fc_time_s() - link.now()
                assert fc.timesync.offset_us * 1e-6 == pytest.approx(true_offset_s, abs=2e-3)
                fc.sink.samples.clear()
                await _send_estimates(fc, link, 20)
                s = fc.sink.summary()
                assert s["count"] == 20 and s["stamped_fraction"] == 1.0
                assert s["latency_mean_s"] == pytest.approx(SAMPLE_AGE_S, abs=0.02)
                assert s["rms_error_xy_m"] == pytest.approx(0.05, abs=0.01)  # right instant
                # Converged: the link put PX4's TIMESYNC stream back to its default rate.
                deadline = time.monotonic() + 5.0
                while fc.rates_hz["TIMESYNC"] != ONBOARD_RATES_HZ["TIMESYNC"]:
                    assert time.monotonic() < deadline, fc.rates_hz["TIMESYNC"]
                    await asyncio.sleep(0.1)

    run(scenario(), 70)


def test_set_message_interval_nan_negative_and_heartbeat_as_px4() -> None:
    async def scenario() -> None:
        async with MockFlightController(MockFcConfig()) as fc:
            link_cfg = LinkConfig(f"udpout://127.0.0.1:{fc.port}", fc_timesync_boost_hz=0.0)
            async with FlightControllerLink(link_cfg) as link:
                await link.wait_connected(3.0)
                d = link.dialect

                async def set_interval(msg_id: float, interval_us: float) -> int:
                    cmd = link.mav.command_long_encode(
                        1, 1, d.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, interval_us, 0, 0, 0, 0, 0
                    )
                    with link.subscribe("COMMAND_ACK") as acks:
                        link.send(cmd)
                        while True:
                            ack = await acks.get(2.0)
                            if ack.command == d.MAV_CMD_SET_MESSAGE_INTERVAL:
                                return int(ack.result)

                esc = d.MAVLINK_MSG_ID_ESC_STATUS
                assert await set_interval(esc, -5.0) == d.MAV_RESULT_ACCEPTED  # any negative
                assert fc.rates_hz["ESC_STATUS"] == 0.0
                assert await set_interval(esc, math.nan) == d.MAV_RESULT_ACCEPTED
                assert fc.rates_hz["ESC_STATUS"] == DEFAULT_RATES_HZ["ESC_STATUS"]  # default
                assert await set_interval(d.MAVLINK_MSG_ID_HEARTBEAT, math.nan) == d.MAV_RESULT_FAILED
                assert await set_interval(d.MAVLINK_MSG_ID_HEARTBEAT, -1) == d.MAV_RESULT_FAILED
                assert fc.rates_hz["HEARTBEAT"] == 1.0
                assert await set_interval(math.nan, 1000.0) == d.MAV_RESULT_FAILED
                assert await set_interval(9999, 1000.0) == d.MAV_RESULT_FAILED  # no such stream
                assert await set_interval(esc + 0.4, 50_000.0) == d.MAV_RESULT_ACCEPTED  # rounded
                assert fc.rates_hz["ESC_STATUS"] == pytest.approx(20.0)
                beats = link.stats.by_type.get("HEARTBEAT", 0)
                await asyncio.sleep(1.2)
                assert link.stats.by_type.get("HEARTBEAT", 0) > beats  # never silenced

    run(scenario(), 20)


def test_interval_rules_and_default_streams_are_px4s() -> None:
    assert message_rate_for_interval(math.nan, 10.0, "ESC_STATUS") == 10.0
    assert message_rate_for_interval(0.0, 10.0, "ESC_STATUS") == 10.0
    assert message_rate_for_interval(-1e-3, 10.0, "ESC_STATUS") == 0.0
    assert message_rate_for_interval(4000.0, 10.0, "ESC_STATUS") == pytest.approx(250.0)
    assert message_rate_for_interval(math.inf, 10.0, "ESC_STATUS") == 0.0
    assert message_rate_for_interval(4000.0, 1.0, "HEARTBEAT") is None
    assert message_id_of(30.4) == 30 and message_id_of(30.6) == 31 and message_id_of(-1) is None
    # mavlink_main.cpp, MAVLINK_MODE_ONBOARD: the rates a companion reads.
    assert DEFAULT_RATES_HZ["ATTITUDE"] == 100.0 and DEFAULT_RATES_HZ["TIMESYNC"] == 10.0
    assert DEFAULT_RATES_HZ["LOCAL_POSITION_NED"] == 30.0 and DEFAULT_RATES_HZ["ESC_INFO"] == 10.0


# --- ODOMETRY (331) -----------------------------------------------------------------------------


def _odometry(d: Any, frame_id: int, xyz: tuple[float, float, float], yaw: float, **kw: object):
    q = [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]
    fields = dict(frame_id=frame_id, x=xyz[0], y=xyz[1], z=xyz[2], q=q)
    fields.update(estimator_type=d.MAV_ESTIMATOR_TYPE_VISION)
    fields.update(kw)
    return SimpleNamespace(**fields)


def test_odometry_frames_quaternion_and_the_unaligned_heading_fallback() -> None:
    d = load_dialect()
    ned = odometry_pose(_odometry(d, d.MAV_FRAME_LOCAL_NED, (1.0, 2.0, -1.0), 0.3), d, 0.3, True)
    assert (ned.x, ned.y, ned.z, ned.frame) == (1.0, 2.0, -1.0, "NED")
    enu = odometry_pose(_odometry(d, d.MAV_FRAME_LOCAL_ENU, (2.0, 1.0, 1.0), 0.0), d, 0.0, True)
    assert (enu.x, enu.y, enu.z) == (1.0, 2.0, -1.0)  # east, north, up → north, east, down
    # NED before the heading is aligned: EKF2 does not fuse it.
    assert "heading" in odometry_pose(_odometry(d, d.MAV_FRAME_LOCAL_NED, (1.0, 2.0, -1.0), 0.3), d, 0.3, False)
    # FRD: rotated into the EKF frame by the attitude difference (FC yaw 0.5, EV yaw 0.2).
    frd = odometry_pose(_odometry(d, d.MAV_FRAME_LOCAL_FRD, (1.0, 0.0, -1.0), 0.2), d, 0.5, False)
    assert (frd.x, frd.y) == pytest.approx((math.cos(0.3), math.sin(0.3)))
    assert frd.frame == "FRD" and frd.yaw == pytest.approx(0.5)
    flu = odometry_pose(_odometry(d, d.MAV_FRAME_LOCAL_FLU, (1.0, 1.0, 1.0), 0.0), d, 0.0, False)
    assert (flu.x, flu.y, flu.z) == pytest.approx((1.0, -1.0, -1.0))
    bad_q = _odometry(d, d.MAV_FRAME_LOCAL_FRD, (1.0, 0.0, -1.0), 0.0, q=[math.nan, 0, 0, 0])
    assert "quaternion" in odometry_pose(bad_q, d, 0.0, True)
    zero_q = _odometry(d, d.MAV_FRAME_LOCAL_FRD, (1.0, 0.0, -1.0), 0.0, q=[0, 0, 0, 0])
    assert "quaternion" in odometry_pose(zero_q, d, 0.0, True)
    assert "frame_id" in odometry_pose(_odometry(d, d.MAV_FRAME_BODY_FRD, (0, 0, 0), 0.0), d, 0, True)
    gps = _odometry(d, d.MAV_FRAME_LOCAL_NED, (0, 0, 0), 0.0, estimator_type=d.MAV_ESTIMATOR_TYPE_GPS)
    assert "estimator_type" in odometry_pose(gps, d, 0.0, True)
    nan_pos = _odometry(d, d.MAV_FRAME_LOCAL_NED, (math.nan, 0, 0), 0.0)
    assert "finite" in odometry_pose(nan_pos, d, 0.0, True)


def test_odometry_over_the_wire_reaches_the_sink_and_bad_frames_are_counted() -> None:
    async def scenario() -> None:
        async with MockFlightController(MockFcConfig(heading_aligned=False)) as fc:
            link_cfg = LinkConfig(f"udpout://127.0.0.1:{fc.port}")
            async with FlightControllerLink(link_cfg) as link:
                await link.wait_connected(3.0)
                d = link.dialect
                world_s = fc.clock.now()
                truth = fc.flight.pose(world_s)
                n_m, e_m, d_m = truth.ned_m
                ev_yaw = truth.yaw_ned_rad - 0.4  # the EV frame is 0.4 rad off north
                c, s = math.cos(-0.4), math.sin(-0.4)
                x, y = c * n_m - s * e_m, s * n_m + c * e_m  # the position in that frame
                q = [math.cos(ev_yaw / 2), 0.0, 0.0, math.sin(ev_yaw / 2)]
                nan21 = [math.nan] + [0.0] * 20
                for frame in (d.MAV_FRAME_LOCAL_FRD, d.MAV_FRAME_LOCAL_NED):
                    link.send(
                        link.mav.odometry_encode(
                            int(link.now() * 1e6),
                            frame,
                            d.MAV_FRAME_BODY_FRD,
                            x,
                            y,
                            d_m,
                            q,
                            0,
                            0,
                            0,
                            0,
                            0,
                            0,
                            nan21,
                            nan21,
                            0,
                            d.MAV_ESTIMATOR_TYPE_VISION,
                        )
                    )
                await asyncio.sleep(0.3)
                assert len(fc.sink.samples) == 1  # the FRD one; NED waits for heading
                assert fc.sink.samples[0].error_xy_m < 0.05  # rotated back onto north
                assert sum(fc.sink.refused.values()) == 1

    run(scenario(), 15)


def test_boost_asks_for_a_fast_timesync_stream_then_restores_the_default() -> None:
    from rotorloc.companion.mavlink.fc_timesync import RESTORE_AFTER_ANSWERS, FcTimesyncBoost

    sent: list[float] = []
    boost = FcTimesyncBoost(250.0, sent.append)
    boost.on_connected()
    assert sent == [4000.0] and boost.active
    for _ in range(RESTORE_AFTER_ANSWERS - 1):
        boost.on_answered()
    assert sent == [4000.0]
    boost.on_answered()
    assert sent == [4000.0, 0.0] and not boost.active  # 0 µs: PX4's default rate
    boost.on_connected()  # a reconnection boosts again
    assert sent[-1] == 4000.0
    assert boost.on_close() and not boost.on_close()  # closing while boosted: restore once
    off: list[float] = []
    FcTimesyncBoost(0.0, off.append).on_connected()
    assert off == []


def test_px4_counts_as_synced_after_enough_answers_inside_its_round_trip_gate() -> None:
    """PX4 stamps our `usec` only after 500 accepted answers (Timesync.hpp); answers over a path
    slower than its 10 ms gate are ones it discards; a reboot starts its filter over."""
    from rotorloc.companion.mavlink.fc_timesync import PX4_CONVERGENCE_WINDOW, SYNCED_AFTER_ANSWERS, FcTimesyncBoost

    sent: list[float] = []
    sync = FcTimesyncBoost(250.0, sent.append)
    sync.on_connected()
    assert SYNCED_AFTER_ANSWERS > PX4_CONVERGENCE_WINDOW  # a margin for answers PX4 refused
    for _ in range(SYNCED_AFTER_ANSWERS - 1):
        sync.on_answered(in_gate=True)
    for _ in range(100):
        sync.on_answered(in_gate=False)  # a router's round trips: PX4 discards these
    assert not sync.px4_synced
    sync.on_answered(in_gate=True)
    assert sync.px4_synced
    sync.on_connected()  # the FC rebooted: its filter and its TIMESYNC rate start over
    assert not sync.px4_synced and sent[-1] == 4000.0


def test_a_link_closed_early_puts_px4s_timesync_stream_back() -> None:
    async def scenario() -> None:
        async with MockFlightController(MockFcConfig()) as fc:
            link_cfg = LinkConfig(f"udpout://127.0.0.1:{fc.port}", fc_timesync_boost_hz=250.0)
            async with FlightControllerLink(link_cfg) as link:
                await link.wait_connected(10.0)
                for _ in range(50):
                    if fc.rates_hz["TIMESYNC"] == 250.0:
                        break
                    await asyncio.sleep(0.05)
                assert fc.rates_hz["TIMESYNC"] == 250.0  # boosted
            for _ in range(50):  # closed long before PX4 could converge
                if fc.rates_hz["TIMESYNC"] == ONBOARD_RATES_HZ["TIMESYNC"]:
                    break
                await asyncio.sleep(0.05)
            assert fc.rates_hz["TIMESYNC"] == ONBOARD_RATES_HZ["TIMESYNC"]

    run(scenario(), 30)


def test_slow_path_flags_round_trips_over_px4s_gate() -> None:
    from rotorloc.companion.mavlink.fc_timesync import slow_path
    from rotorloc.companion.mavlink.timesync import ClockMapper

    for rtt_s, slow in ((0.0011, False), (0.02, True)):
        cm = ClockMapper()
        for i in range(10):
            cm.add_exchange(float(i), i + 5.0 + rtt_s / 2, i + rtt_s)
        assert slow_path(cm) is slow
    assert not slow_path(ClockMapper())
