"""What the flight controller tells the companion, checked and kept on one clock.

`telemetry_task` consumes the link's messages: ROTORLOC_ROTOR_PHASE (the project dialect:
shaft angles, rates, realized and commanded phases, plan state; FC time), ESC_STATUS (rpm,
integrated to angles only as a flagged fallback when the dialect stream is missing),
ATTITUDE (yaw → azimuth), LOCAL_POSITION_NED (height and speed for the hover condition),
ALTITUDE (the barometer's own altitude: companion.height_prior) and HEARTBEAT (armed, mode).
Every message time is FC time; `link.clock_map` (TIMESYNC) maps it to the host clock the audio is stamped in.

A rotor-phase message is *garbled* when a field is not finite, a rotor is flagged invalid,
its time goes backwards, or an angle disagrees with the previous measured angle advanced by
the reported rate (a jump the motors cannot make; an rpm-fallback sample predicts nothing).
Garbled messages are dropped and counted; the last one's time is kept so the commander
treats the stream as faulty.

A flight-controller *reboot* restarts its clock: a rotor-phase or attitude time more than
`REBOOT_BACKSTEP_S` before the previous one is not a glitch but a new boot.
The histories of the old boot are dropped (their times mean nothing on the new clock),
`stats.fc_reboots` counts it, and `telemetry_task` restarts the link's clocks (`on_fc_reboot`) and
calls its `on_reboot` so the commander stops whatever it believed was running.
"""

from __future__ import annotations

import bisect
import logging
import math
import time
from collections import deque
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

log = logging.getLogger("rotorloc.telemetry")

MAX_ANGLE_RESIDUAL_RAD = 0.5  # per message at 50 Hz: ≫ loop noise, ≪ a real glitch
GARBLED_HOLD_S = 1.0  # a garbled message keeps the stream faulty this long
REANCHOR_S = 0.05  # beyond this gap the rate no longer predicts the angle: start afresh
REBOOT_BACKSTEP_S = 1.0  # FC time this far backwards: a new boot (≫ any reordering on a link)
# a height sample is held this long past its time (ALTITUDE at 10 Hz, LOCAL_POSITION_NED at 30 Hz on an
# Onboard link, mavlink_main.cpp); beyond it the height at a time is unknown
HEIGHT_HOLD_S = 0.5


def wrap_pi(a: Any) -> Any:
    return np.remainder(np.asarray(a) + math.pi, 2 * math.pi) - math.pi


TELEMETRY_TYPES = ("ROTORLOC_ROTOR_PHASE", "ESC_STATUS", "ATTITUDE", "HEARTBEAT", "LOCAL_POSITION_NED", "ALTITUDE")


@dataclass(frozen=True)
class RotorSample:
    fc_s: float  # FC time the fields were latched
    angle_rad: np.ndarray  # (R,) unwrapped along each spin
    rate_rad_s: np.ndarray  # (R,)
    phase_rad: np.ndarray  # (R,) realized φ (wrapped)
    phase_cmd_rad: np.ndarray  # (R,)
    plan_id: int
    plan_state: int
    plan_time_s: float
    source: str  # "dialect" | "esc_rpm" (fallback: no phase, angle from integrated rpm)


@dataclass
class TelemetryStats:
    rotor_messages: int = 0
    garbled: int = 0
    esc_fallback: int = 0
    attitude: int = 0
    fc_reboots: int = 0


@dataclass
class Telemetry:
    """Latest state and short histories, in FC time."""

    history_s: float = 6.0
    rotors: deque[RotorSample] = field(default_factory=lambda: deque(maxlen=2000))
    yaw: deque[tuple[float, float, float]] = field(default_factory=lambda: deque(maxlen=2000))
    # (FC s, horizontal speed m/s) of every LOCAL_POSITION_NED: what a window's motion is read from
    speed: deque[tuple[float, float]] = field(default_factory=lambda: deque(maxlen=2000))
    # (FC s, m) of LOCAL_POSITION_NED's height (−down) and of ALTITUDE's altitude_monotonic: a window's
    # height (companion.height_prior) is read from them at its centre
    heights: deque[tuple[float, float]] = field(default_factory=lambda: deque(maxlen=2000))
    baro_altitudes: deque[tuple[float, float]] = field(default_factory=lambda: deque(maxlen=2000))
    # (FC s, (n, e, d) m) of LOCAL_POSITION_NED: the drone's own displacement between two windows
    positions: deque[tuple[float, np.ndarray]] = field(default_factory=lambda: deque(maxlen=2000))
    armed: bool = False
    custom_mode: int = 0
    position_ned: tuple[float, ...] | None = None  # n, e, d, vn, ve, vd
    baro_altitude_m: float | None = None  # ALTITUDE's altitude_monotonic: the barometer's own (height_prior.py)
    last_rotor_local_s: float = -math.inf
    last_garbled_local_s: float = -math.inf
    last_reason: str = ""
    stats: TelemetryStats = field(default_factory=TelemetryStats)
    _after_garbled: bool = False

    # --- ingest -----------------------------------------------------------------------------

    def _rebooted(self, fc_s: float, latest_fc_s: float | None) -> bool:
        """A new boot when FC time falls far behind the latest seen: drop the old boot's state."""
        if latest_fc_s is None or fc_s > latest_fc_s - REBOOT_BACKSTEP_S:
            return False
        self.stats.fc_reboots += 1
        self.rotors.clear()
        self.yaw.clear()
        self.speed.clear()
        self.heights.clear()
        self.baro_altitudes.clear()
        self.positions.clear()
        self.position_ned = None
        self.baro_altitude_m = None
        self._after_garbled = False
        log.warning("flight controller rebooted: its clock went from %.3f s to %.3f s", latest_fc_s, fc_s)
        return True

    def on_rotor_phase(self, msg: Any, local_now: float) -> bool:
        """Check and store one ROTORLOC_ROTOR_PHASE; False (and counted) when garbled."""
        self.stats.rotor_messages += 1
        fc_s = msg.time_usec * 1e-6
        self._rebooted(fc_s, self.rotors[-1].fc_s if self.rotors else None)
        angle = np.asarray(msg.angle, dtype=np.float64)
        rate = np.asarray(msg.angular_velocity, dtype=np.float64)
        phase = np.asarray(msg.phase, dtype=np.float64)
        cmd = np.asarray(msg.phase_cmd, dtype=np.float64)
        n = len(angle)
        reason = ""
        values = np.concatenate([angle, rate, phase, cmd, [msg.plan_time]])
        if not np.all(np.isfinite(values)):
            reason = "non-finite field"
        elif msg.valid & ((1 << n) - 1) != (1 << n) - 1:
            reason = f"rotor valid bits {msg.valid:#x}"
        unwrapped = angle
        if not reason and self.rotors:
            prev = self.rotors[-1]
            dt = fc_s - prev.fc_s
            if dt == 0:
                return True  # the same latch instant sent twice: nothing new
            if dt < 0:
                reason = f"time went backwards by {-dt:.6f} s"
            elif dt < REANCHOR_S and not self._after_garbled:
                predicted = prev.angle_rad + 0.5 * (prev.rate_rad_s + rate) * dt
                resid = wrap_pi(angle - predicted)
                unwrapped = predicted + resid
                # Only a measured angle predicts the next one: after the rpm fallback (a stall
                # the dialect stream sat out) judge against the last dialect sample, and only
                # within REANCHOR_S of it, as after any gap.
                measured = next((r for r in reversed(self.rotors) if r.source == "dialect"), None)
                if measured is not prev and measured is not None and fc_s - measured.fc_s < REANCHOR_S:
                    gap = fc_s - measured.fc_s
                    resid = wrap_pi(angle - measured.angle_rad - 0.5 * (measured.rate_rad_s + rate) * gap)
                elif measured is not prev:
                    resid = np.zeros_like(resid)
                if np.max(np.abs(resid)) > MAX_ANGLE_RESIDUAL_RAD:
                    reason = f"angle jump {np.max(np.abs(resid)):.2f} rad against the rate"
        self._after_garbled = bool(reason)  # the next message re-anchors the unwrapping
        if reason:
            self.stats.garbled += 1
            self.last_garbled_local_s = local_now
            self.last_reason = f"garbled rotor telemetry: {reason}"
            if self.stats.garbled & (self.stats.garbled - 1) == 0:  # 1, 2, 4, 8, … : not a flood
                log.warning("%s (%d so far)", self.last_reason, self.stats.garbled)
            return False
        self.rotors.append(
            RotorSample(
                fc_s,
                unwrapped,
                rate,
                phase,
                cmd,
                int(msg.plan_id),
                int(msg.plan_state),
                float(msg.plan_time),
                "dialect",
            )
        )
        self.last_rotor_local_s = local_now
        return True

    def on_esc_status(self, msg: Any, local_now: float, dialect_timeout_s: float) -> None:
        """Fallback: integrate rpm to angles when the dialect stream has been silent."""
        if local_now - self.last_rotor_local_s < dialect_timeout_s:
            return
        fc_s = msg.time_usec * 1e-6
        rate = np.asarray(msg.rpm, dtype=np.float64) * 2 * math.pi / 60
        if not np.all(np.isfinite(rate)):
            return
        if self.rotors and 0 < fc_s - self.rotors[-1].fc_s < 1.0:
            prev = self.rotors[-1]
            angle = prev.angle_rad + 0.5 * (prev.rate_rad_s + rate) * (fc_s - prev.fc_s)
        else:
            angle = np.zeros_like(rate)
        nan = np.full_like(rate, np.nan)
        self.rotors.append(RotorSample(fc_s, angle, rate, nan, nan, 0, 0, 0.0, "esc_rpm"))
        self.stats.esc_fallback += 1

    def on_attitude(self, msg: Any) -> None:
        self._rebooted(msg.time_boot_ms * 1e-3, self.yaw[-1][0] if self.yaw else None)
        if math.isfinite(msg.yaw):
            self.yaw.append((msg.time_boot_ms * 1e-3, float(msg.yaw), float(msg.yawspeed)))
            self.stats.attitude += 1

    def on_heartbeat(self, msg: Any, dialect: Any) -> None:
        self.armed = bool(msg.base_mode & dialect.MAV_MODE_FLAG_SAFETY_ARMED)
        self.custom_mode = int(msg.custom_mode)

    def on_local_position(self, msg: Any) -> None:
        self.position_ned = (msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz)
        if math.isfinite(msg.vx) and math.isfinite(msg.vy):
            self.speed.append((msg.time_boot_ms * 1e-3, math.hypot(msg.vx, msg.vy)))
        if math.isfinite(msg.z):
            self.heights.append((msg.time_boot_ms * 1e-3, -float(msg.z)))
        ned = np.array([msg.x, msg.y, msg.z], dtype=np.float64)
        if np.all(np.isfinite(ned)):
            self.positions.append((msg.time_boot_ms * 1e-3, ned))

    def on_altitude(self, msg: Any) -> None:
        v = float(msg.altitude_monotonic)
        self.baro_altitude_m = v if math.isfinite(v) else None
        if math.isfinite(v):  # time_usec: hrt_absolute_time(), the boot clock (streams/ALTITUDE.hpp)
            self.baro_altitudes.append((msg.time_usec * 1e-6, v))

    def ingest(self, msg: Any, local_now: float, dialect: Any, dialect_timeout_s: float) -> None:
        """One message of `TELEMETRY_TYPES` received at host time `local_now` (others are ignored)."""
        mtype = msg.get_type()
        if mtype == "ROTORLOC_ROTOR_PHASE":
            self.on_rotor_phase(msg, local_now)
        elif mtype == "ATTITUDE":
            self.on_attitude(msg)
        elif mtype == "HEARTBEAT":
            self.on_heartbeat(msg, dialect)
        elif mtype == "LOCAL_POSITION_NED":
            self.on_local_position(msg)
        elif mtype == "ALTITUDE":
            self.on_altitude(msg)
        elif mtype == "ESC_STATUS":
            self.on_esc_status(msg, local_now, dialect_timeout_s)

    # --- queries ----------------------------------------------------------------------------

    def rotor_fresh(self, local_now: float, timeout_s: float) -> tuple[bool, str]:
        """Is the dialect rotor stream usable now? (False, why) otherwise."""
        if local_now - self.last_garbled_local_s < GARBLED_HOLD_S:
            return False, self.last_reason
        if not self.rotors:
            return False, "no rotor phase telemetry (ROTORLOC_ROTOR_PHASE)"
        age = local_now - self.last_rotor_local_s
        if self.rotors[-1].source != "dialect":
            return False, f"rotor phase telemetry stale ({age:.2f} s old; ESC rpm fallback only)"
        if age > timeout_s:
            return False, f"rotor phase telemetry stale ({age:.2f} s old)"
        return True, ""

    def rotor_window(self, fc_start: float, fc_end: float) -> list[RotorSample]:
        return [s for s in self.rotors if fc_start <= s.fc_s <= fc_end and s.source == "dialect"]

    def max_speed(self, fc_start: float, fc_end: float) -> float | None:
        """The largest horizontal speed (m/s) LOCAL_POSITION_NED reported over [fc_start, fc_end]
        (the sample before it included: the speed it held at the start); None without one."""
        t = [s[0] for s in self.speed]
        i0 = max(bisect.bisect_left(t, fc_start) - 1, 0)
        i1 = bisect.bisect_right(t, fc_end)
        held = list(self.speed)[i0:i1]
        return max(s[1] for s in held) if held else None

    def height_at(self, fc_s: float) -> float | None:
        """LOCAL_POSITION_NED's height (−down, m) at FC time `fc_s`; None without one."""
        return _value_at(self.heights, fc_s)

    def displacement_ned(self, fc_from: float, fc_to: float) -> np.ndarray | None:
        """LOCAL_POSITION_NED's (n, e, d) at `fc_to` less at `fc_from` (m), each interpolated as
        `height_at`; None where either has no sample."""
        p0, p1 = _value_at(self.positions, fc_from), _value_at(self.positions, fc_to)
        return None if p0 is None or p1 is None else p1 - p0

    def baro_altitude_at(self, fc_s: float) -> float | None:
        """ALTITUDE's barometric altitude (altitude_monotonic, m) at FC time `fc_s`; None without one."""
        return _value_at(self.baro_altitudes, fc_s)

    def yaw_at(self, fc_s: float) -> tuple[float, float] | None:
        """(yaw NED, yaw rate) at FC time by linear interpolation of the unwrapped yaw."""
        if len(self.yaw) < 2:
            return None
        t = np.array([y[0] for y in self.yaw])
        if not t[0] <= fc_s <= t[-1] + 0.05:
            return None
        yaw = np.unwrap(np.array([y[1] for y in self.yaw]))
        rate = np.array([y[2] for y in self.yaw])
        return float(wrap_pi(np.interp(fc_s, t, yaw))), float(np.interp(fc_s, t, rate))


def _value_at(history: deque[tuple[float, Any]], fc_s: float) -> Any:
    """(FC s, value) samples linearly interpolated at `fc_s`; across a gap longer than
    `HEIGHT_HOLD_S`, and after the last sample, a sample is held that long; None before the first
    sample or beyond the hold."""
    t = [s[0] for s in history]
    i = bisect.bisect_right(t, fc_s)
    if i == 0:
        return None
    t0, v0 = history[i - 1]
    if i == len(t) or t[i] - t0 > HEIGHT_HOLD_S:
        return v0 if fc_s - t0 <= HEIGHT_HOLD_S else None
    t1, v1 = history[i]
    return v0 + (v1 - v0) * (fc_s - t0) / (t1 - t0)


async def telemetry_task(
    link: Any,
    telem: Telemetry,
    dialect_timeout_s: float,
    on_reboot: Callable[[], Awaitable[None]] | None = None,
) -> None:
    """Feed `telem` from the link until cancelled. On a flight-controller reboot the link
    starts over (`on_fc_reboot`: its TIMESYNC map fitted the old boot's clock, PX4's own
    filter restarts) and `on_reboot` is awaited."""
    reboots = telem.stats.fc_reboots
    with link.subscribe(*TELEMETRY_TYPES, maxsize=1024) as sub:
        async for msg in sub:
            telem.ingest(msg, time.monotonic(), link.dialect, dialect_timeout_s)
            if telem.stats.fc_reboots != reboots:
                reboots = telem.stats.fc_reboots
                link.on_fc_reboot()
                if on_reboot is not None:
                    await on_reboot()
