"""The modulation commander: when to run a phase plan, and stopping it on any fault.

A plan (a preset or a plan file) is always passed through `sim.governor.govern` before it
is uploaded, so nothing sent can break the hard limits whatever produced the plan; the
flight controller re-checks on activation. It is started only while every condition of
the config holds (link up, rotor telemetry fresh and clean, armed, height in the band,
hovering). Any fault — a condition lost, stale or garbled telemetry, the localizer or the
audio failing, link loss, shutdown — sends ROTORLOC_PHASE_PLAN_STOP *first*, then reports.

The plan starts on a shaft-index mark: at an FC time where the rotors' nominal angle
(shaft angle − realized phase, from the telemetry) is a whole number of revolutions, so a
window starting on a plan period sees the rotors where the plan (and the estimator's
training) puts them at t = 0.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from rotorloc.companion.config import ModulationConfig
from rotorloc.companion.mavlink.plan_client import PlanClient, PlanError
from rotorloc.companion.telemetry import Telemetry
from rotorloc.sim.constants import PERIOD_SAMPLES
from rotorloc.sim.governor import govern
from rotorloc.sim.limits import PhysicalLimits
from rotorloc.sim.phase_loop import realize_phase
from rotorloc.sim.phase_plan import PhasePlan
from rotorloc.sim.presets import preset

log = logging.getLogger("rotorloc.commander")
GRID = PERIOD_SAMPLES  # samples per period on the model's grid


def realized_phases(plan: PhasePlan) -> np.ndarray:
    """What the rotors do under `plan`: the shaft-angle loop's periodic steady state (R, GRID)."""
    cmd = plan.phase_samples(GRID).to(torch.float64)  # (R, N)
    return realize_phase(cmd, math.inf, plan.period_s).numpy()


def load_plan(spec: str) -> PhasePlan:
    """`preset:NAME` or a plan JSON file."""
    if spec.startswith("preset:"):
        return preset(spec.split(":", 1)[1])
    return PhasePlan.load(spec)


class ModulationCommander:
    def __init__(
        self,
        link: Any,
        telem: Telemetry,
        cfg: ModulationConfig,
        limits: PhysicalLimits | None = None,
        notify: Callable[[str, str], None] | None = None,
        audio_ok: Callable[[], bool] = lambda: True,
    ):
        self.link = link
        self._plan_active = link.dialect.ROTORLOC_PLAN_STATE_ACTIVE  # the FC runs our plan
        self.telem = telem
        self.cfg = cfg
        self.limits = limits or PhysicalLimits()
        self.client = PlanClient(link, limits=self.limits)
        self.notify = notify or (lambda severity, text: None)
        self.audio_ok = audio_ok
        raw = load_plan(cfg.plan)
        self.plan, report = govern(raw, self.limits)
        if report.changed:
            log.warning("governor changed plan %s: %s", raw.name, report.summary())
        self.realized = realized_phases(self.plan)  # (R, N)
        self.state = "nominal"  # nominal | starting | active
        self.start_fc_s: float | None = None
        self.hold_until = 0.0
        self.ever_activated = False
        self.stops_sent = 0
        self.last_fault = ""
        self.recorder: Any = None  # companion.recording.Recorder: each activation and stop
        self._lock = asyncio.Lock()

    # --- conditions ---------------------------------------------------------------------------

    def conditions(self, now: float) -> tuple[bool, str]:
        if not self.cfg.enabled:
            return False, "modulation disabled in the config"
        if not self.link.connected:
            return False, "flight controller link lost"
        if not self.audio_ok():
            return False, "no audio from the microphones"
        if self.link.clock_map.estimate() is None:
            return False, "no TIMESYNC yet"
        ok, why = self.telem.rotor_fresh(now, self.cfg.telemetry_timeout_s)
        if not ok:
            return False, why
        if self.cfg.require_armed and not self.telem.armed:
            return False, "not armed"
        pos = self.telem.position_ned
        if pos is None:
            return False, "no LOCAL_POSITION_NED (height unknown)"
        height = -pos[2]
        if not self.cfg.min_altitude_m <= height <= self.cfg.max_altitude_m:
            return (
                False,
                f"height {height:.2f} m outside [{self.cfg.min_altitude_m}, {self.cfg.max_altitude_m}] m",
            )
        speed = math.hypot(pos[3], pos[4])
        if speed > self.cfg.max_speed_m_s:
            return False, f"not hovering ({speed:.2f} m/s)"
        return True, ""

    # --- actions ------------------------------------------------------------------------------

    def _index_mark_fc_s(self) -> float:
        """Next FC time ≥ now + lead at which the nominal shaft angle is 0 mod 2π, from the newest
        measured rotor angle: an ESC-rpm fallback sample (no angle, NaN) may have arrived while the
        upload waited (seen at load 15: it killed the commander with int(NaN)); none → PlanError."""
        s = next((r for r in reversed(self.telem.rotors) if np.isfinite(r.angle_rad[0] - r.phase_rad[0])), None)
        if s is None:
            raise PlanError("no measured rotor angle to time the start by (ESC rpm fallback only)")
        omega = self.limits.shaft_rate_rad_s
        nu = float(np.remainder(s.angle_rad[0] - s.phase_rad[0], 2 * math.pi))
        fc_now, _ = self.link.clock_map.local_to_fc(time.monotonic())
        earliest = max(fc_now, s.fc_s) + self.cfg.start_lead_s
        if not math.isfinite(earliest):
            raise PlanError(f"FC time unknown (TIMESYNC gives {fc_now}): cannot time the start")
        revs = math.ceil((nu + omega * (earliest - s.fc_s)) / (2 * math.pi))
        return s.fc_s + (2 * math.pi * revs - nu) / omega

    async def start(self) -> bool:
        async with self._lock:
            # A stop may have run while this call waited for the lock: its hold counts.
            if time.monotonic() < self.hold_until:
                return False
            self.state = "starting"
            try:
                ack = await self.client.upload(self.plan, self.cfg.plan_id)
                if not ack.accepted:
                    raise PlanError(f"upload rejected: {ack.reason} {ack.reason_text}")
                start_fc = self._index_mark_fc_s()
                ack = await self.client.activate(self.plan, self.cfg.plan_id, int(round(start_fc * 1e6)))
                if not ack.accepted:
                    raise PlanError(f"activation rejected: {ack.reason} {ack.reason_text}")
            except (PlanError, RuntimeError) as exc:
                self.state = "nominal"
                self.hold_until = time.monotonic() + self.cfg.retry_after_fault_s
                log.warning("plan start failed: %s", exc)
                self.notify("WARNING", "rotorloc: plan start failed")
                return False
            self.ever_activated = True
            self.start_fc_s = ack.time_usec * 1e-6 if ack.time_usec else start_fc
            self.state = "active"
            if self.recorder is not None:
                self.recorder.add_plan(json.dumps(self.plan.to_dict()), self.start_fc_s, self.cfg.plan_id)
        log.info(
            "modulation active: plan %s id %d from FC t=%.4f s",
            self.plan.name,
            self.cfg.plan_id,
            self.start_fc_s,
        )
        self.notify("INFO", f"rotorloc: modulating ({self.plan.name})")
        return True

    async def stop(self, reason: str, hold: bool = True) -> None:
        """Rotors back to nominal first (STOP with ack), then record and report the reason."""
        async with self._lock:
            was = self.state
            if was != "nominal":
                self.last_fault = reason
            # The hold starts before the STOP is awaited, not after: `run` sees "nominal" as
            # soon as the state changes and would restart during the ack. It is
            # renewed once the STOP is acked, so it lasts its full time from the stop.
            if hold:
                self.hold_until = time.monotonic() + self.cfg.retry_after_fault_s
            self.state = "nominal"
            if was == "active" and self.recorder is not None and self.link.clock_map.estimate():
                self.recorder.add_plan_stop(self.link.clock_map.local_to_fc(time.monotonic())[0])
            self.start_fc_s = None
            if was != "nominal" or self.ever_activated:
                self.stops_sent += 1
                try:
                    await self.client.stop(0)
                except (PlanError, RuntimeError) as exc:
                    log.error("plan stop got no ack: %s", exc)
            if hold:
                self.hold_until = time.monotonic() + self.cfg.retry_after_fault_s
        if was != "nominal":
            log.warning("modulation stopped: %s", reason)
            self.notify("WARNING", f"rotorloc stop: {reason}"[:50])

    async def fault(self, reason: str) -> None:
        """Called by any task that sees a fault; a no-op when nothing is running."""
        if self.state != "nominal":
            await self.stop(reason)
        else:
            self.hold_until = max(self.hold_until, time.monotonic() + self.cfg.retry_after_fault_s)

    async def shutdown(self, timeout_s: float = 3.0) -> None:
        try:
            await asyncio.wait_for(self.stop("shutdown", hold=False), timeout_s)
        except TimeoutError:
            log.error("plan stop at shutdown timed out after %.1f s", timeout_s)

    def is_active(self) -> bool:
        if self.state != "active" or not self.telem.rotors:
            return False
        return self.telem.rotors[-1].plan_state == self._plan_active

    # --- task ---------------------------------------------------------------------------------

    async def run(self, period_s: float = 0.1) -> None:
        while True:
            now = time.monotonic()
            ok, why = self.conditions(now)
            if self.state == "active":
                last = self.telem.rotors[-1] if self.telem.rotors else None
                fc_now = self.link.clock_map.local_to_fc(now)[0] if self.link.clock_map.estimate() else 0
                if not ok:
                    await self.stop(why)
                elif (
                    last is not None
                    and last.plan_state != self._plan_active
                    and self.start_fc_s
                    and last.fc_s > self.start_fc_s + 0.2
                    and fc_now > self.start_fc_s + 0.2
                ):
                    await self.stop("flight controller left the plan (watchdog or stop)")
            elif self.state == "nominal" and ok and now >= self.hold_until:
                await self.start()
            await asyncio.sleep(period_s)
