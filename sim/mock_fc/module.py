"""The rotorloc module on the mock flight controller: the C core (firmware/) in world time.

The mock's server hands every plan request, the owner's HEARTBEATs and the RLC_* parameter
changes to `RotorlocModule`, which converts world time to FC microseconds and calls the
core (sim.mock_fc.firmware); the rotor bank asks it for the commanded phase at its
control-loop steps. The speed deviation the core commands (firmware_params/README.md:
added after the control allocator) already holds the plan's hover correction Ω_c − Ω, so
the rotors' base rate stays the nominal Ω and the shaft angle follows Ω t + ψ_cmd through
the shaft-angle loop (sim.mock_fc.rotors).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from rotorloc.sim.limits import PhysicalLimits
from rotorloc.sim.mavlink_dialect.plan_wire import PlanChunk, plan_checksum
from rotorloc.sim.mock_fc.clock import WorldClock
from rotorloc.sim.mock_fc.firmware import Ack, FirmwareCore

MOCK_OWNER = (255, 190)  # who "owns" a plan activated from inside the simulator (CommandView)


def limit_params(limits: PhysicalLimits) -> dict[str, float]:
    """The airframe's envelope as RLC_* parameter values (the core's own names)."""
    return {
        "RLC_HOVER_W": limits.shaft_rate_rad_s,
        "RLC_W_MAX": limits.max_shaft_rate_rad_s,
        "RLC_ACC_MAX": limits.max_phase_accel_rad_s2,
        "RLC_RPM_MIN": limits.min_motor_rpm,
        "RLC_RPM_MAX": limits.max_motor_rpm,
        "RLC_SLEW_MAX": limits.max_motor_slew_rpm_per_s,
        "RLC_THR_CORR": limits.max_hover_correction_fraction,
        "RLC_YAW_IMB": limits.max_yaw_imbalance_fraction,
        "RLC_PERIOD_MIN": limits.min_period_s,
        "RLC_PERIOD_MAX": limits.max_period_s,
    }


class CommandView:
    """The commanded phase ψ_cmd(t) as the rotor bank and the simulated world read it."""

    def __init__(self, module: RotorlocModule) -> None:
        self.module = module
        self.n_rotors = module.n_rotors

    def at(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(ψ_cmd, dw), each (R, T), at world times t: the core's output, core unchanged."""
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        fc_us = np.array([self.module.clock.fc_time_us(float(x)) for x in t], dtype=np.uint64)
        dw, psi = self.module.core.run(fc_us, advance=False)
        return psi.T, dw.T

    @property
    def mode(self) -> str:
        """'plan' from activation (ramp included) to stop, else 'hold' (or braking)."""
        return "plan" if self.module.core.mode in ("ramp", "plan") else "hold"

    @property
    def t_start(self) -> float:
        return self.module.world_time(self.module.core.t_start_us)

    @property
    def beta(self) -> np.ndarray:
        return self.module.core.beta

    @property
    def period_s(self) -> float:
        return self.module.core.period_s

    def activate(
        self, t_now: float, t_start: float | None, beta: np.ndarray, offset_rad: np.ndarray, period_s: float
    ) -> None:
        """Fly a plan from inside the simulator (tests, the demo world): upload and activate
        through the core like any peer, as MOCK_OWNER, starting at world time t_start (None:
        as soon as the ramp allows); ValueError if the core refuses."""
        m = self.module
        beta = np.asarray(beta, dtype=np.float64)
        for r in range(beta.shape[0]):
            chunk = PlanChunk(0xFFFF, r, beta.shape[0], beta.shape[1], period_s, beta[r], float(offset_rad[r]))
            m.core.on_chunk(chunk, MOCK_OWNER)
        ack = m.core.on_activate(
            0xFFFF,
            plan_checksum(beta, offset_rad, period_s),
            0 if t_start is None else m.clock.fc_time_us(t_start),
            MOCK_OWNER,
            m.clock.fc_time_us(t_now),
        )
        if ack.result != "ACCEPTED":
            raise ValueError(f"the firmware core refused the plan: {ack.reason} {ack.text}")
        m.refresh()


class RotorlocModule:
    """What sim.mock_fc.server talks to; times in world seconds, acks as `Ack`."""

    def __init__(self, limits: PhysicalLimits, clock: WorldClock, control_dt_s: float) -> None:
        self.limits, self.clock = limits, clock
        self.n_rotors = len(limits.spin)
        self.core = FirmwareCore(limits.spin, int(round(control_dt_s * 1e6)))
        for name, value in limit_params(limits).items():
            result = self.core.set_param(name, value, 0)
            if result != "OK":
                raise ValueError(f"limits → {name} = {value!r}: the firmware core says {result}")
        self.command = CommandView(self)
        self.rejections: list[Ack] = []
        self.hover_rate_rad_s = np.full(self.n_rotors, limits.shaft_rate_rad_s)

    def us(self, t: float) -> int:
        return self.clock.fc_time_us(t)

    def world_time(self, fc_us: int) -> float:
        return self.clock.world_time_of_fc(fc_us * 1e-6)

    def refresh(self) -> None:
        """Ω_c per rotor while a plan runs (what the world extrapolates the angle with)."""
        omega = self.limits.shaft_rate_rad_s
        offset = self.core.hover_offset_rad_s if self.core.plan_id else np.zeros(self.n_rotors)
        self.hover_rate_rad_s = omega + offset

    def _record(self, ack: Ack) -> Ack:
        if ack.result == "REJECTED":
            self.rejections.append(ack)
        self.refresh()
        return ack

    # --- requests (world time) -----------------------------------------------------------

    def on_chunk(self, chunk: PlanChunk, sender: tuple[int, int]) -> Ack:
        return self._record(self.core.on_chunk(chunk, sender))

    def on_activate(self, msg: Any, sender: tuple[int, int], t_now: float) -> Ack:
        ack = self.core.on_activate(
            int(msg.plan_id), int(msg.checksum), int(msg.start_time_usec), sender, self.us(t_now)
        )
        return self._record(ack)

    def on_stop(self, msg: Any, sender: tuple[int, int], t_now: float) -> Ack:
        return self._record(self.core.on_stop(int(msg.plan_id), sender, self.us(t_now)))

    def on_heartbeat(self, sender: tuple[int, int], t_now: float) -> None:
        """The owner's HEARTBEAT is the only thing that feeds the watchdog."""
        self.core.on_heartbeat(sender, self.us(t_now))

    def set_param(self, name: str, value: float, t_now: float) -> str:
        result = self.core.set_param(name, value, self.us(t_now))
        self.refresh()
        return result

    def tick(self, t_now: float) -> Ack | None:
        """One supervision cycle: step the core to now, run its watchdog, report an event."""
        now_us = self.us(t_now)
        self.core.run(np.array([now_us]), advance=True)
        ack = self.core.tick(now_us)
        self.refresh()
        return ack

    # --- what the server and the tests read ----------------------------------------------

    def state(self, t_now: float) -> str:
        return self.core.state(self.us(t_now))

    def plan_time_s(self, t_now: float) -> float:
        return self.core.plan_time_s(self.us(t_now))

    @property
    def active_plan_id(self) -> int:
        return self.core.plan_id

    @property
    def owner(self) -> tuple[int, int] | None:
        return self.core.owner

    @property
    def watchdog_trips(self) -> int:
        return self.core.watchdog_trips

    @property
    def watchdog_s(self) -> float:
        return self.core.param("RLC_WDOG_TMO")
