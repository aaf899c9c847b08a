"""The companion's link to the flight controller: pymavlink over UDP or serial, asyncio.

One task per concern (STYLE.md): heartbeat out (HEARTBEAT as MAV_TYPE_ONBOARD_CONTROLLER),
TIMESYNC exchanges both ways (our requests map the FC clock onto ours, `clock_map`; we answer
the FC's requests with our clock, which PX4 uses to convert the `usec` of our vision messages,
Timesync.cpp `sync_stamp`), link supervision (FC heartbeat lost → reconnect with back-off); the
receive side is a reader callback on the connection's file descriptor. Only messages from
the configured flight controller (system id, component id) are delivered; others are
counted and dropped. Optional MAVLink 2 signing with the key from a file; outgoing
application messages pass a token bucket (link-maintenance messages bypass it so that an
over-eager producer cannot make the FC declare the companion lost).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from types import ModuleType
from typing import Any

from pymavlink.dialects.v20.common import MAV_COMP_ID_AUTOPILOT1, MAV_COMP_ID_ONBOARD_COMPUTER
from rotorloc.companion.cleanup import logged_failure
from rotorloc.companion.mavlink.fc_timesync import (
    MAVLINK_MSG_ID_TIMESYNC,
    PX4_MAX_RTT_SAMPLE_S,
    FcTimesyncBoost,
    slow_path,
)
from rotorloc.companion.mavlink.rate_limit import TokenBucket
from rotorloc.companion.mavlink.subscription import LinkStats, Subscription
from rotorloc.companion.mavlink.timesync import ClockMapper
from rotorloc.companion.mavlink.urls import parse_url
from rotorloc.sim.mavlink_dialect import load_dialect
from rotorloc.sim.mavlink_dialect.build import discard_partial_frame
from rotorloc.sim.mavlink_dialect.signing import ClockedSigning, read_signing_key

log = logging.getLogger("rotorloc.link")
_MAINTENANCE = {"HEARTBEAT", "TIMESYNC"}


@dataclass
class LinkConfig:
    """Where the flight controller is and how to talk to it."""

    url: str  # udpout://127.0.0.1:14580, udpin://0.0.0.0:14540, serial:///dev/ttyS2:921600
    fc_system_id: int = 1  # MAV_SYS_ID of the flight controller
    fc_component_id: int = MAV_COMP_ID_AUTOPILOT1
    system_id: int = 1  # the companion is part of the same vehicle (PX4 companion guide)
    component_id: int = MAV_COMP_ID_ONBOARD_COMPUTER
    baud: int = 921600  # serial only; PX4 SER_TEL2_BAUD
    heartbeat_rate_hz: float = 1.0  # MAVLink heartbeat microservice: 1 Hz
    timesync_rate_hz: float = 2.0
    fc_timesync_boost_hz: float = 200.0  # the FC's TIMESYNC stream until it converged; 0: off
    link_timeout_s: float = 3.0  # no FC heartbeat this long → lost (MAVLink: 3-5 missed)
    reconnect_backoff_s: tuple[float, float] = (0.2, 5.0)  # first and largest retry delay
    max_send_rate_hz: float = 200.0
    send_burst: int = 20
    signing_key_file: str | None = None
    signing_link_id: int = 0
    queue_size: int = 256  # per subscription; oldest dropped when full

    def __post_init__(self) -> None:
        parse_url(self.url)
        for name in ("fc_system_id", "system_id"):
            if not 1 <= getattr(self, name) <= 255:
                raise ValueError(f"{name} must be 1..255, got {getattr(self, name)}")
        for name in ("fc_component_id", "component_id"):
            if not 1 <= getattr(self, name) <= 255:
                raise ValueError(f"{name} must be 1..255, got {getattr(self, name)}")
        for name in ("heartbeat_rate_hz", "timesync_rate_hz", "link_timeout_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not 0 <= self.fc_timesync_boost_hz <= 1000:
            raise ValueError(f"fc_timesync_boost_hz must be 0..1000, got {self.fc_timesync_boost_hz}")


class FlightControllerLink:
    """`async with FlightControllerLink(LinkConfig(url)) as link:` … `link.send(msg)`."""

    def __init__(
        self,
        config: LinkConfig,
        dialect: ModuleType | None = None,
        clock: Callable[[], float] = time.monotonic,
    ):
        self.config = config
        self.dialect = dialect or load_dialect()
        self.stats = LinkStats()
        self.clock_map = ClockMapper()
        self._clock = clock
        self._url = parse_url(config.url)
        key = read_signing_key(config.signing_key_file) if config.signing_key_file else None
        # Kept across reconnects: a reopened connection must not forget which signed streams
        # it has seen (a replay would otherwise meet a fresh state); see signing.py.
        self.signing = None if key is None else ClockedSigning(key, config.signing_link_id)
        self._bucket = TokenBucket(config.max_send_rate_hz, config.send_burst, clock)
        self._conn: Any = None
        self._subs: set[Subscription] = set()
        self._tasks: list[asyncio.Task] = []
        self._timesync_pending: dict[int, float] = {}
        self._last_fc_heartbeat: float | None = None
        self.fc_timesync = FcTimesyncBoost(config.fc_timesync_boost_hz, self._set_fc_timesync_interval)
        self._slow_path_warned = False
        self._connected = asyncio.Event()
        self._loop: asyncio.AbstractEventLoop | None = None
        self.last_heartbeat: Any = None
        self.recorder: Any = None  # companion.recording.Recorder: frames from the FC and TIMESYNC exchanges

    # --- lifecycle -------------------------------------------------------------------------

    async def start(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._open()
        self._tasks = [
            asyncio.create_task(self._heartbeat_loop(), name="link-heartbeat"),
            asyncio.create_task(self._timesync_loop(), name="link-timesync"),
            asyncio.create_task(self._supervise_loop(), name="link-supervise"),
        ]

    async def close(self) -> None:
        for t in self._tasks:
            t.cancel()
        for t in self._tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await t
        self._tasks = []
        # Leave no fast TIMESYNC stream behind on the FC; nothing to tell it when the link is down.
        if self.fc_timesync.on_close() and self._conn is not None:
            self._set_fc_timesync_interval(0.0)
        self._close_conn()

    async def __aenter__(self) -> FlightControllerLink:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    def _open(self) -> None:
        from pymavlink import mavutil

        load_dialect()  # make sure mavutil builds its parser from the project dialect
        kwargs: dict[str, Any] = dict(
            source_system=self.config.system_id,
            source_component=self.config.component_id,
            autoreconnect=False,
        )
        if self._url.kind == "serial":
            kwargs["baud"] = self._url.baud or self.config.baud
        conn = mavutil.mavlink_connection(self._url.device, **kwargs)
        conn.mav = self.dialect.MAVLink(conn, srcSystem=self.config.system_id, srcComponent=self.config.component_id)
        conn.mav.robust_parsing = True
        if self.signing is not None:
            # MAVLink 2 signing: sign everything we send, accept only correctly signed frames.
            self.signing.install(conn.mav)
        self._conn = conn
        assert self._loop is not None
        self._loop.add_reader(conn.fd, self._on_readable)

    def _close_conn(self) -> None:
        conn, self._conn = self._conn, None
        if conn is None:
            return
        if self._loop is not None:
            with logged_failure(log, "removing the link's reader", logging.DEBUG):  # the fd may be gone
                self._loop.remove_reader(conn.fd)
        with logged_failure(log, "closing the MAVLink connection"):
            conn.close()

    # --- state -----------------------------------------------------------------------------

    @property
    def mav(self) -> Any:
        """The pymavlink MAVLink object: `link.mav.<message>_encode(...)` builds messages."""
        if self._conn is None:
            raise RuntimeError("link is not open")
        return self._conn.mav

    @property
    def local_udp_port(self) -> int | None:
        """Our UDP port (bound at the first send for udpout), None for serial or before."""
        port = getattr(self._conn, "port", None)
        if port is None or not hasattr(port, "getsockname"):
            return None
        return port.getsockname()[1] or None

    def now(self) -> float:
        """Local time (s) on the clock the link stamps with (TIMESYNC maps FC time onto it)."""
        return self._clock()

    @property
    def connected(self) -> bool:
        return self._connected.is_set()

    @property
    def fc_synced(self) -> bool:
        """PX4 converts our vision `usec` to its clock by now; before, it stamps them on arrival."""
        return self.fc_timesync.px4_synced

    def on_fc_reboot(self) -> None:
        """A new boot of the FC: its clock (our map) and its TIMESYNC filter start over, and
        its TIMESYNC stream is back at the default rate."""
        self.clock_map.reset("flight controller rebooted")
        self.fc_timesync.on_connected()

    async def wait_connected(self, timeout_s: float) -> None:
        try:
            await asyncio.wait_for(self._connected.wait(), timeout_s)
        except TimeoutError:
            raise TimeoutError(
                f"no HEARTBEAT from flight controller {self.config.fc_system_id}/"
                f"{self.config.fc_component_id} on {self.config.url} within {timeout_s} s"
            ) from None

    # --- receive ---------------------------------------------------------------------------

    def subscribe(self, *types: str, maxsize: int | None = None) -> Subscription:
        """Messages of `types` (all when empty) from the flight controller from now on."""
        sub = Subscription(self, frozenset(types) or None, maxsize or self.config.queue_size)
        self._subs.add(sub)
        return sub

    async def recv(self, msg_type: str, timeout_s: float, predicate: Callable[[Any], bool] | None = None) -> Any:
        """The next `msg_type` from the FC matching `predicate`; TimeoutError otherwise."""
        with self.subscribe(msg_type) as sub:
            deadline = self._clock() + timeout_s
            while True:
                left = deadline - self._clock()
                if left <= 0:
                    raise TimeoutError(f"no {msg_type} from the flight controller within {timeout_s} s")
                try:
                    msg = await sub.get(left)
                except TimeoutError:
                    continue
                if predicate is None or predicate(msg):
                    return msg

    def _on_readable(self) -> None:
        conn = self._conn
        if conn is None:
            return
        for _ in range(256):  # bounded per callback; the loop calls again if more is queued
            try:
                msg = conn.recv_msg()
            except OSError:
                self.stats.io_errors += 1
                self._drop_connection()
                return
            except Exception:  # a parser bug must not kill the link
                self.stats.bad_frames += 1
                continue
            if msg is None:
                if self._url.kind != "serial" and discard_partial_frame(conn.mav):
                    self.stats.bad_frames += 1  # a truncated frame at a datagram's end
                return
            self._dispatch(msg)

    def _dispatch(self, msg: Any) -> None:
        mtype = msg.get_type()
        if mtype in ("BAD_DATA", "BAD_SIGNATURE") or mtype.startswith("UNKNOWN_"):
            self.stats.bad_frames += 1
            return
        if (msg.get_srcSystem(), msg.get_srcComponent()) != (
            self.config.fc_system_id,
            self.config.fc_component_id,
        ):
            self.stats.foreign += 1
            return
        self.stats.received += 1
        if self.recorder is not None:
            self.recorder.add_mavlink(msg.get_msgbuf(), self._clock())
        self.stats.by_type[mtype] = self.stats.by_type.get(mtype, 0) + 1
        if mtype == "HEARTBEAT":
            self._last_fc_heartbeat = self._clock()
            self.last_heartbeat = msg
            if not self._connected.is_set():
                self.fc_timesync.on_connected()
            self._connected.set()
        elif mtype == "TIMESYNC":
            self._on_timesync(msg)
        for sub in list(self._subs):
            if sub.types is None or mtype in sub.types:
                sub._offer(msg)

    def _on_timesync(self, msg: Any) -> None:
        now = self._clock()
        if msg.tc1 == 0:  # the FC syncs to us: answer with our clock (MAVLink timesync protocol)
            self._send(self.mav.timesync_encode(int(now * 1e9), msg.ts1), bypass=True)
            self.stats.fc_timesync_answered += 1
            self.fc_timesync.on_answered(in_gate=not slow_path(self.clock_map))
            return
        sent = self._timesync_pending.pop(int(msg.ts1), None)
        if sent is not None:
            self.clock_map.add_exchange(sent, msg.tc1 * 1e-9, now)
            if self.recorder is not None:
                self.recorder.add_timesync(sent, msg.tc1 * 1e-9, now)
            if not self._slow_path_warned and slow_path(self.clock_map):
                self._slow_path_warned = True
                log.warning(
                    "TIMESYNC round trips to the FC take %.1f ms (median), over PX4's %.0f ms gate: "
                    "PX4 will stamp vision estimates on arrival (fused their whole age late); link the "
                    "companion to the FC directly, not through a router, on a host that is not overloaded",
                    self.clock_map.estimate().rtt_median_s * 1e3,
                    PX4_MAX_RTT_SAMPLE_S * 1e3,
                )

    def _set_fc_timesync_interval(self, interval_us: float) -> None:
        d = self.dialect
        cmd = self.mav.command_long_encode(
            self.config.fc_system_id,
            self.config.fc_component_id,
            d.MAV_CMD_SET_MESSAGE_INTERVAL,
            0,
            MAVLINK_MSG_ID_TIMESYNC,
            interval_us,
            0,
            0,
            0,
            0,
            0,
        )
        self._send(cmd, bypass=True)

    # --- send ------------------------------------------------------------------------------

    def send(self, msg: Any) -> bool:
        """Send now if the rate limit allows; False (and counted) if refused or link down."""
        if msg.get_type() not in _MAINTENANCE and not self._bucket.try_take():
            self.stats.rate_limited += 1
            return False
        return self._send(msg, bypass=True)

    async def send_wait(self, msg: Any) -> bool:
        """Send, waiting for the rate limit instead of refusing."""
        while not self._bucket.try_take():
            await asyncio.sleep(self._bucket.wait_time_s())
        return self._send(msg, bypass=True)

    def _send(self, msg: Any, bypass: bool) -> bool:
        conn = self._conn
        if conn is None:
            return False
        try:
            conn.mav.send(msg)
        except OSError:
            self.stats.io_errors += 1
            self._drop_connection()
            return False
        self.stats.sent += 1
        return True

    # --- tasks -----------------------------------------------------------------------------

    async def _heartbeat_loop(self) -> None:
        d = self.dialect
        period = 1.0 / self.config.heartbeat_rate_hz
        while True:
            if self._conn is not None:
                self._send(
                    self.mav.heartbeat_encode(
                        d.MAV_TYPE_ONBOARD_CONTROLLER,
                        d.MAV_AUTOPILOT_INVALID,
                        0,
                        0,
                        d.MAV_STATE_ACTIVE,
                    ),
                    bypass=True,
                )
            await asyncio.sleep(period)

    async def _timesync_loop(self) -> None:
        period = 1.0 / self.config.timesync_rate_hz
        while True:
            if self._conn is not None:
                now = self._clock()
                ts1 = int(now * 1e9)
                self._timesync_pending[ts1] = now
                if len(self._timesync_pending) > 32:  # answers that never came
                    for k in sorted(self._timesync_pending)[:-32]:
                        del self._timesync_pending[k]
                self._send(self.mav.timesync_encode(0, ts1), bypass=True)
            await asyncio.sleep(period)

    async def _supervise_loop(self) -> None:
        first, largest = self.config.reconnect_backoff_s
        backoff = first
        while True:
            await asyncio.sleep(min(0.1, self.config.link_timeout_s / 4))
            if self._conn is None:
                await asyncio.sleep(backoff)
                backoff = min(largest, backoff * 2)
                try:
                    self._open()
                except OSError:
                    self.stats.io_errors += 1
                    continue
                self.stats.reconnects += 1
                continue
            backoff = first
            last = self._last_fc_heartbeat
            if last is not None and self._clock() - last > self.config.link_timeout_s:
                self._connected.clear()
                self._last_fc_heartbeat = None
                if self._url.kind != "udpin":  # a listener just waits; others reopen
                    self._drop_connection()

    def _drop_connection(self) -> None:
        self._connected.clear()
        self._close_conn()
