"""MockFlightController: PX4's MAVLink behaviour over UDP on top of the simulated world.

Transport: one UDP socket bound to (host, port); every peer that sends a valid frame
becomes a destination (like PX4's UDP links learning their partner), plus fixed `udpout`
targets. Each peer has its own parser (MAVLink 2, robust: garbage becomes BAD_DATA and is
counted, never raised). Served: HEARTBEAT, the telemetry streams, COMMAND_LONG/INT
(REQUEST_MESSAGE for AUTOPILOT_VERSION and HOME_POSITION, SET_MESSAGE_INTERVAL), the
parameter protocol with PX4's bytewise INT32 encoding, TIMESYNC both ways with PX4's offset
filter (timesync.py), the project's plan messages, and VISION_POSITION_ESTIMATE / ODOMETRY
received as PX4 and EKF2 do (receiver.py) into a sink that scores them against the truth.
MAVLink 2 signing state is one per mock, keyed by link id (mavlink_dialect/signing.py).
"""

from __future__ import annotations

import asyncio
import contextlib
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pymavlink.dialects.v20.common import MAV_COMP_ID_AUTOPILOT1
from rotorloc.sim.limits import PhysicalLimits
from rotorloc.sim.mavlink_dialect import load_dialect
from rotorloc.sim.mavlink_dialect.build import discard_partial_frame
from rotorloc.sim.mavlink_dialect.plan_wire import PlanChunk
from rotorloc.sim.mavlink_dialect.signing import configure_signing
from rotorloc.sim.mock_fc import telemetry as tm
from rotorloc.sim.mock_fc.angle_sensor import AngleSensor, AngleSensorConfig
from rotorloc.sim.mock_fc.baro import BaroConfig, BaroHeight
from rotorloc.sim.mock_fc.clock import WorldClock
from rotorloc.sim.mock_fc.commands import CommandHandler
from rotorloc.sim.mock_fc.ekf_height import EkfHeight
from rotorloc.sim.mock_fc.flight import DEFAULT_SCRIPT, FlightScript
from rotorloc.sim.mock_fc.module import RotorlocModule
from rotorloc.sim.mock_fc.params import PX4_DEFAULTS, ParamProtocol, ParamTable, rlc_params
from rotorloc.sim.mock_fc.receiver import (
    ONBOARD_RATES_HZ,
    VisionReceiver,
)
from rotorloc.sim.mock_fc.rotors import RotorBank
from rotorloc.sim.mock_fc.timesync import Px4Timesync
from rotorloc.sim.mock_fc.vision_sink import VisionSink

DEFAULT_RATES_HZ = {**ONBOARD_RATES_HZ, "ROTORLOC_ROTOR_PHASE": 50.0}  # PX4 Onboard + dialect
PEER_TIMEOUT_S = 10.0
_PARAM_REFUSALS = {
    "WEAKENS": "would weaken a limit while a plan runs",
    "NOT_FINITE": "not a number",
    "RANGE": "out of range",
    "NOT_INTEGER": "not an integer",
}


@dataclass
class MockFcConfig:
    host: str = "127.0.0.1"
    port: int = 0  # 0: an ephemeral port, see MockFlightController.port
    udpout: list[tuple[str, int]] = field(default_factory=list)  # fixed destinations
    system_id: int = 1
    component_id: int = MAV_COMP_ID_AUTOPILOT1
    rates_hz: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_RATES_HZ))
    flight_script: str = DEFAULT_SCRIPT
    fc_drift_ppm: float = 0.0
    fc_boot_offset_s: float = 5.0
    loop_dt_s: float = 1e-3  # shaft-angle loop step
    phase_noise_std_rad: float = 0.002
    seed: int = 0
    signing_key: bytes | None = None
    heading_aligned: bool = True  # EKF2 yaw aligned (north): NED-frame vision is fused
    limits: PhysicalLimits = field(default_factory=PhysicalLimits)
    params: dict[str, float | int] = field(default_factory=dict)  # overrides of PX4 defaults
    angle_sensor: AngleSensorConfig = field(default_factory=AngleSensorConfig)  # what the module measures
    baro: BaroConfig = field(default_factory=BaroConfig)  # the barometer's height error (baro.py, ekf_height.py)


@dataclass
class MockStats:
    received: int = 0
    bad_frames: int = 0
    wrong_target: int = 0
    sent: int = 0
    commands: dict[int, int] = field(default_factory=dict)
    requested_messages: list[int] = field(default_factory=list)  # MAV_CMD_REQUEST_MESSAGE p1


class _Collector:
    def __init__(self) -> None:
        self.buf = b""

    def write(self, b: bytes) -> None:
        self.buf = bytes(b)


class MockFlightController(asyncio.DatagramProtocol):
    """`async with MockFlightController(MockFcConfig()) as fc:` … `fc.port`."""

    def __init__(self, config: MockFcConfig | None = None, clock: WorldClock | None = None):
        self.config = cfg = config or MockFcConfig()
        self.d = load_dialect()
        self.clock = clock or WorldClock(fc_drift_ppm=cfg.fc_drift_ppm, fc_boot_offset_s=cfg.fc_boot_offset_s)
        self.flight = FlightScript(cfg.flight_script)
        # The rotorloc module is the firmware core (firmware/, C) run through ctypes; its
        # RLC_* parameters are the core's, and every change to one goes through the core.
        self.contract = RotorlocModule(cfg.limits, self.clock, cfg.loop_dt_s)
        self.params = ParamTable(PX4_DEFAULTS + rlc_params(), guard=self._param_guard)
        for p in rlc_params():  # the table shows what the core holds (the airframe's limits)
            value = self.contract.core.param(p.name)
            self.params.get(p.name).value = int(value) if p.param_type == 6 else value
        self.params.get("MAV_SYS_ID").value = cfg.system_id
        for name, value in cfg.params.items():
            self.params.set(name, value, self.params.get(name).param_type)
        self.rotors = RotorBank(
            self.contract.command, self._base_rate, cfg.loop_dt_s, cfg.phase_noise_std_rad, cfg.seed
        )
        # ROTORLOC_ROTOR_PHASE reports the measured angle: a sensor read through the core's tracker.
        self.angles = AngleSensor(self.contract.core, cfg.angle_sensor, self.clock.fc_time_us)
        self.sink = VisionSink(self.clock, self.flight)
        self.baro = BaroHeight(cfg.baro)
        self.timesync = Px4Timesync()
        self.vision = VisionReceiver(self.d, self.clock, self.flight, self.sink, self.timesync)
        self.vision.heading_aligned = cfg.heading_aligned
        self.height = EkfHeight(self.baro, self.params)
        self.vision.on_height = self.height.on_vision
        self.stats = MockStats()
        self.commands = CommandHandler(self, DEFAULT_RATES_HZ)
        self.rates_hz = dict(cfg.rates_hz)
        self._out = _Collector()
        self.mav = self.d.MAVLink(self._out, srcSystem=cfg.system_id, srcComponent=cfg.component_id)
        self._parsers: dict[tuple[str, int], Any] = {}
        self._peers: dict[tuple[str, int], float] = {}
        self._transport: asyncio.DatagramTransport | None = None
        self._tasks: list[asyncio.Task] = []
        self._esc_counter = 0
        self.param_protocol = ParamProtocol(
            self.params, self.mav, self.d.MAV_SEVERITY_ERROR, self.send, self._params_changed
        )
        # One signing state for the whole endpoint, shared by every peer's parser: streams are
        # keyed by (link id, system, component), never by UDP address (signing.py).
        self.signing = (
            None
            if cfg.signing_key is None
            else configure_signing(self.mav, cfg.signing_key, wall_clock=self.clock.wall_clock)
        )

    # --- lifecycle --------------------------------------------------------------------------

    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        self._transport, _ = await loop.create_datagram_endpoint(
            lambda: self, local_addr=(self.config.host, self.config.port)
        )
        self._tasks = [
            asyncio.create_task(self._physics_loop(), name="mock-physics"),
            asyncio.create_task(self._stream_loop(), name="mock-streams"),
        ]

    async def close(self) -> None:
        for t in self._tasks:
            t.cancel()
        for t in self._tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await t
        if self._transport is not None:
            self._transport.close()
            self._transport = None

    async def __aenter__(self) -> MockFlightController:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    @property
    def port(self) -> int:
        assert self._transport is not None, "start() first"
        return self._transport.get_extra_info("sockname")[1]

    # --- world ------------------------------------------------------------------------------

    def world_snapshot(self) -> tuple[float, Any, Any]:
        """(world time, true Pose, RotorState) at one instant: what a simulated sensor reads."""
        t = self.clock.now()
        self.rotors.advance_to(t)
        state = self.rotors.state()
        return state.t, self.flight.pose(state.t), state

    def _base_rate(self, t: float) -> np.ndarray:
        """Ω_b per rotor: the nominal Ω (the allocator's hover speed). The plan's correction
        Ω_c − Ω is part of the core's speed deviation, so it reaches the shaft continuously."""
        return np.full(self.contract.n_rotors, self.config.limits.shaft_rate_rad_s)

    def _latch_angles(self) -> None:
        """Latch the rotor bank's steps not latched yet into the core's angle trackers."""
        steps = self.rotors.history or [self.rotors.state()]
        self.angles.latch(steps, int(self.params.get("MOT_POLE_COUNT").value) // 2)

    def _boot_ms(self) -> int:
        return int(self.clock.fc_time_s() * 1e3) & 0xFFFFFFFF

    def physics_tick(self) -> None:
        """Step the world to now: the rotors, the module's eRPM integral (every control step,
        streamed or not), the core's watchdog and its unsolicited ACK."""
        t = self.clock.now()
        self.rotors.advance_to(t)
        if self.angles.integrates:  # an absolute encoder is read when the message is built
            self._latch_angles()
        ack = self.contract.tick(t)
        if ack is not None:
            ack.time_usec = self.clock.fc_time_us(t)
            self.send(ack.encode(self.mav, self.d))

    async def _physics_loop(self) -> None:
        while True:
            self.physics_tick()
            await asyncio.sleep(0.005)

    # --- transport --------------------------------------------------------------------------

    def send(self, msg: Any, addr: tuple[str, int] | None = None) -> None:
        if self._transport is None:
            return
        self.mav.send(msg)
        buf = self._out.buf
        now = self.clock.now()
        dests = [addr] if addr else [p for p, seen in self._peers.items() if now - seen < PEER_TIMEOUT_S]
        for dest in dests + ([] if addr else list(self.config.udpout)):
            self._transport.sendto(buf, dest)
            self.stats.sent += 1

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        parser = self._parsers.get(addr)
        if parser is None:
            parser = self._parsers[addr] = self.d.MAVLink(
                None, srcSystem=self.config.system_id, srcComponent=self.config.component_id
            )
            parser.robust_parsing = True
            if self.signing is not None:
                self.signing.install(parser)
        try:
            msgs = parser.parse_buffer(data) or []
        except Exception:  # pymavlink raised despite robust parsing: count, never crash
            self.stats.bad_frames += 1
            discard_partial_frame(parser)
            return
        if discard_partial_frame(parser):
            self.stats.bad_frames += 1
        for msg in msgs:
            if msg.get_type() == "BAD_DATA" or msg.get_type().startswith("UNKNOWN_"):
                self.stats.bad_frames += 1
                continue
            self.stats.received += 1
            if addr not in self._peers:  # greet a new peer now rather than at the next 1 Hz beat
                self._peers[addr] = self.clock.now()
                self.send(tm.heartbeat(self.mav, self.d), addr)
            self._peers[addr] = self.clock.now()
            try:
                self._handle(msg, addr)
            except Exception:  # a malformed but CRC-valid message must not stop the FC
                self.stats.bad_frames += 1

    # --- dispatch ---------------------------------------------------------------------------

    def _for_us(self, msg: Any) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        ok = ts in (0, self.config.system_id) and tc in (0, self.config.component_id)
        if not ok:
            self.stats.wrong_target += 1
        return ok

    def _handle(self, msg: Any, addr: tuple[str, int]) -> None:
        mtype = msg.get_type()
        sender = (msg.get_srcSystem(), msg.get_srcComponent())
        t = self.clock.now()
        if mtype == "HEARTBEAT":  # the plan owner's liveness: its HEARTBEAT, nothing else
            self.contract.on_heartbeat(sender, t)
        if mtype == "TIMESYNC":
            self._on_timesync(msg, addr, t)
            return
        if mtype in ("VISION_POSITION_ESTIMATE", "ODOMETRY"):
            self.vision.on_message(msg, t)
            return
        if not self._for_us(msg) and mtype not in ("HEARTBEAT",):
            return
        handler = {
            "COMMAND_LONG": self.commands.on_command,
            "COMMAND_INT": self.commands.on_command,
            "PARAM_REQUEST_LIST": self.param_protocol.on_list,
            "PARAM_REQUEST_READ": self.param_protocol.on_read,
            "PARAM_SET": self.param_protocol.on_set,
            "ROTORLOC_PHASE_PLAN_ROTOR": self._on_plan_rotor,
            "ROTORLOC_PHASE_PLAN_ACTIVATE": self._on_plan_activate,
            "ROTORLOC_PHASE_PLAN_STOP": self._on_plan_stop,
        }.get(mtype)
        if handler is not None:
            handler(msg, addr, sender)

    # --- PX4's receiver: timesync (timesync.py) -----------------------------------------------

    def _on_timesync(self, msg: Any, addr: tuple[str, int], t: float) -> None:
        """MavlinkTimesync::handle_message: answer requests, learn the offset from answers."""
        if msg.tc1 == 0:
            self.send(self.mav.timesync_encode(int(self.clock.fc_time_s(t) * 1e9), msg.ts1), addr)
        elif msg.tc1 > 0:
            self.timesync.update(self.clock.fc_time_us(t), int(msg.tc1), int(msg.ts1))

    def _params_changed(self) -> None:
        """A RLC_* change took effect in the core already (_param_guard); nothing to copy."""

    def _param_guard(self, name: str, value: float | int) -> str | None:
        """RLC_* parameters are set in the firmware core, which may refuse (NaN, range, or a
        limit weakened while a plan runs); others are the mock's own."""
        if not name.startswith("RLC_"):
            return None
        result = self.contract.set_param(name, float(value), self.clock.now())
        return None if result == "OK" else _PARAM_REFUSALS.get(result, result)

    # --- plan contract ------------------------------------------------------------------------

    def _send_ack(self, ack: Any, addr: tuple[str, int]) -> None:
        if not ack.time_usec:
            ack.time_usec = self.clock.fc_time_us()
        self.send(ack.encode(self.mav, self.d), addr)

    def _on_plan_rotor(self, msg: Any, addr: tuple[str, int], sender: tuple[int, int]) -> None:
        self._send_ack(self.contract.on_chunk(PlanChunk.from_message(msg), sender), addr)

    def _on_plan_activate(self, msg: Any, addr: tuple[str, int], sender: tuple[int, int]) -> None:
        t = self.clock.now()
        self.rotors.advance_to(t)
        self._send_ack(self.contract.on_activate(msg, sender, t), addr)

    def _on_plan_stop(self, msg: Any, addr: tuple[str, int], sender: tuple[int, int]) -> None:
        t = self.clock.now()
        self.rotors.advance_to(t)
        self._send_ack(self.contract.on_stop(msg, sender, t), addr)

    # --- streams ------------------------------------------------------------------------------

    def build_message(self, name: str) -> Any:
        t = self.clock.now()
        pose = self.flight.pose(t)
        boot_ms = self._boot_ms()
        time_us = self.clock.fc_time_us(t)
        if name == "HEARTBEAT":
            return tm.heartbeat(self.mav, self.d)
        if name == "HOME_POSITION":
            return tm.home_position(self.mav, time_us)
        if name == "TIMESYNC":  # PX4's own request (streams/TIMESYNC.hpp): ts1 = boot time, ns
            return self.mav.timesync_encode(0, time_us * 1000)
        if name == "ATTITUDE":
            return tm.attitude(self.mav, pose, boot_ms)
        if name == "ATTITUDE_QUATERNION":
            return tm.attitude_quaternion(self.mav, pose, boot_ms)
        if name == "LOCAL_POSITION_NED":
            h = -pose.ned_m[2]
            return tm.local_position_ned(self.mav, pose, boot_ms, self.height.local_height_m(t, h) - h)
        if name == "ALTITUDE":
            h = -pose.ned_m[2]
            return tm.altitude(self.mav, time_us, self.height.baro_altitude_m(t, h), self.height.local_height_m(t, h))
        if name == "SYS_STATUS":
            sensors = self.d.MAV_SYS_STATUS_SENSOR_3D_GYRO | self.d.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            return self.mav.sys_status_encode(sensors, sensors, sensors, 200, 22200, 4800, 80, 0, 0, 0, 0, 0, 0)
        state = self.rotors.state()
        time_us = self.clock.fc_time_us(state.t)
        if name == "ESC_STATUS":
            return tm.esc_status(self.mav, state.rate_rad_s, time_us)
        if name == "ESC_INFO":
            self._esc_counter += 1
            return tm.esc_info(self.mav, self._esc_counter, time_us)
        if name == "ROTORLOC_ROTOR_PHASE":
            c = self.contract
            plan_time = c.plan_time_s(state.t)
            self._latch_angles()
            measured = self.angles.measure(state)
            return tm.rotor_phase(
                self.mav, self.d, state, measured, time_us, c.active_plan_id, c.state(state.t), plan_time
            )
        raise KeyError(name)

    async def _stream_loop(self) -> None:
        next_due = {name: 0.0 for name in self.rates_hz}
        while True:
            now = self.clock.now()
            self.rotors.advance_to(now)
            for name, rate in self.rates_hz.items():
                if rate <= 0:
                    continue
                due = next_due.get(name, 0.0)
                if now >= due:
                    self.send(self.build_message(name))
                    # Keep the cadence; skip missed slots rather than bursting.
                    next_due[name] = max(due + 1.0 / rate, now)
            soonest = min((next_due.get(n, now) for n, r in self.rates_hz.items() if r > 0), default=now + 0.1)
            await asyncio.sleep(min(max(soonest - self.clock.now(), 0.0005), 0.05))
