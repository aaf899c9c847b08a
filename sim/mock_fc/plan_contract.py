"""The flight-controller side of the phase-plan contract (firmware_params/README.md, §Contract).

Upload: ROTORLOC_PHASE_PLAN_ROTOR chunks are stored per plan id; a chunk that disagrees
with the ones before it (rotor count, harmonics, period) restarts that plan.
Activate: the plan must be complete, match the checksum, pass *every* hard limit again
(sim.limits.check_plan — the FC trusts nothing the companion checked), and start within
[now + ramp time, now + RLC_START_MAX]. Then the rotors ramp to the plan's offsets and
follow it from the start time. Stop, or the owner silent for longer than RLC_WDOG_TMO
(watchdog): the phase rates brake to nominal at the acceleration limit.
Every refusal is a ROTORLOC_PHASE_PLAN_ACK with the reason, the rotor, the offending
value and the limit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from types import ModuleType
from typing import Any

import numpy as np
from rotorloc.sim.limits import PhysicalLimits, check_plan
from rotorloc.sim.mavlink_dialect.plan_wire import (
    NO_ROTOR,
    REASON_TEXT_LEN,
    PlanChunk,
    enum_value,
    plan_checksum,
    reason_for_limit_code,
)
from rotorloc.sim.mock_fc.phase_command import PhaseCommand, min_ramp_time_s
from rotorloc.sim.phase_plan import PhasePlan


@dataclass
class Ack:
    """Fields of a ROTORLOC_PHASE_PLAN_ACK before encoding."""

    plan_id: int
    stage: str
    result: str
    reason: str = "NONE"
    rotor_index: int = NO_ROTOR
    value: float = math.nan
    limit: float = math.nan
    text: str = ""
    target: tuple[int, int] = (0, 0)
    time_usec: int = 0

    def encode(self, mav: Any, dialect: ModuleType) -> Any:
        return mav.rotorloc_phase_plan_ack_encode(
            self.target[0],
            self.target[1],
            self.plan_id,
            enum_value(dialect, "ROTORLOC_PLAN_STAGE", self.stage),
            enum_value(dialect, "ROTORLOC_PLAN_RESULT", self.result),
            enum_value(dialect, "ROTORLOC_PLAN_REASON", self.reason),
            self.rotor_index,
            self.value,
            self.limit,
            self.time_usec,
            self.text.encode("utf-8")[:REASON_TEXT_LEN],
        )


@dataclass
class _Pending:
    n_rotors: int
    n_harmonics: int
    period_s: float
    beta: dict[int, np.ndarray] = field(default_factory=dict)
    offset: dict[int, float] = field(default_factory=dict)


class PlanContract:
    """FC-side plan state machine; the caller gives world time and gets Acks to send."""

    def __init__(
        self,
        limits: PhysicalLimits,
        n_rotors: int,
        watchdog_s: float,
        start_max_s: float,
        enabled: bool = True,
        max_stored: int = 8,
    ):
        self.limits = limits
        self.n_rotors = n_rotors
        self.watchdog_s = watchdog_s
        self.start_max_s = start_max_s
        self.enabled = enabled
        self.max_stored = max_stored
        self.command = PhaseCommand(n_rotors, limits.max_accel_rad_s2)
        self.hover_rate_rad_s = np.full(n_rotors, limits.shaft_rate_rad_s)
        self._pending: dict[int, _Pending] = {}
        self.active_plan_id = 0
        self.owner: tuple[int, int] | None = None
        self._owner_seen = 0.0
        self.watchdog_trips = 0
        self.rejections: list[Ack] = []
        self._last_activation: tuple[tuple[int, int], Ack] | None = None

    # --- requests ---------------------------------------------------------------------------

    def on_chunk(self, chunk: PlanChunk, sender: tuple[int, int]) -> Ack:
        defect = chunk.defect()
        if defect is not None:
            return self._reject(
                chunk.plan_id,
                "UPLOAD",
                defect[0],
                defect[1],
                sender,
                rotor=chunk.rotor_index if chunk.rotor_index < 255 else NO_ROTOR,
            )
        if chunk.n_rotors != self.n_rotors:
            return self._reject(
                chunk.plan_id,
                "UPLOAD",
                "ROTOR_COUNT",
                f"plan has {chunk.n_rotors} rotors, airframe has {self.n_rotors}",
                sender,
                rotor=chunk.rotor_index,  # UPLOAD acks always name the chunk they answer
                value=chunk.n_rotors,
                limit=self.n_rotors,
            )
        p = self._pending.get(chunk.plan_id)
        if p is None or (p.n_rotors, p.n_harmonics, p.period_s) != (
            chunk.n_rotors,
            chunk.n_harmonics,
            chunk.period_s,
        ):
            if len(self._pending) >= self.max_stored and chunk.plan_id not in self._pending:
                self._pending.pop(next(iter(self._pending)))
            p = self._pending[chunk.plan_id] = _Pending(
                chunk.n_rotors, chunk.n_harmonics, chunk.period_s
            )
        p.beta[chunk.rotor_index] = chunk.beta[: chunk.n_harmonics].copy()
        p.offset[chunk.rotor_index] = chunk.offset_rad
        done = len(p.beta) == p.n_rotors
        return Ack(
            chunk.plan_id,
            "UPLOAD",
            "ACCEPTED" if done else "IN_PROGRESS",
            rotor_index=chunk.rotor_index,
            target=sender,
        )

    def on_activate(
        self, msg: Any, sender: tuple[int, int], t_now: float, fc_now_s: float, world_of_fc: Any
    ) -> Ack:
        plan_id = int(msg.plan_id)
        if not self.enabled:
            return self._reject(plan_id, "ACTIVATE", "DISABLED", "RLC_EN is 0", sender)
        if (
            self._last_activation is not None
            and self.active_plan_id == plan_id
            and sender == self.owner
            and self._last_activation[0] == (int(msg.checksum), int(msg.start_time_usec))
        ):
            # A retry whose first ACK was lost: answer the same, do not restart the plan.
            return self._last_activation[1]
        if self.owner is not None and self.active_plan_id and sender != self.owner:
            return self._reject(
                plan_id,
                "ACTIVATE",
                "NOT_OWNER",
                f"plan {self.active_plan_id} is owned by {self.owner[0]}/{self.owner[1]}",
                sender,
            )
        p = self._pending.get(plan_id)
        if p is None:
            return self._reject(
                plan_id, "ACTIVATE", "UNKNOWN_PLAN", f"no stored plan {plan_id}", sender
            )
        if len(p.beta) != p.n_rotors:
            missing = sorted(set(range(p.n_rotors)) - set(p.beta))
            return self._reject(
                plan_id,
                "ACTIVATE",
                "INCOMPLETE",
                f"rotors {missing} missing",
                sender,
                rotor=missing[0],
            )
        beta = np.stack([p.beta[r] for r in range(p.n_rotors)])
        offset = np.array([p.offset[r] for r in range(p.n_rotors)])
        crc = plan_checksum(beta, offset, p.period_s)
        if crc != int(msg.checksum):
            return self._reject(
                plan_id,
                "ACTIVATE",
                "CHECKSUM",
                f"checksum {int(msg.checksum):#010x} != stored {crc:#010x}",
                sender,
            )
        # Re-check every limit on the float32 values that actually arrived.
        plan = PhasePlan(beta=beta, period_s=p.period_s, name=f"wire-{plan_id}", offset_rad=offset)
        violations = check_plan(plan, self.limits)
        if violations:
            v = violations[0]
            return self._reject(
                plan_id,
                "ACTIVATE",
                reason_for_limit_code(v.code),
                v.reason,
                sender,
                rotor=NO_ROTOR if v.rotor is None else v.rotor,
                value=v.value,
                limit=v.limit,
            )
        phi_now, rate_now = self.command.at(np.array([t_now]))
        delta = np.remainder(offset - phi_now[:, 0] + math.pi, 2 * math.pi) - math.pi
        ramp_s = min_ramp_time_s(
            delta, rate_now[:, 0], beta.sum(axis=1), self.limits.max_accel_rad_s2
        )
        if msg.start_time_usec == 0:
            t_start = t_now + ramp_s
        else:
            t_start = world_of_fc(msg.start_time_usec * 1e-6)
            lead = t_start - t_now
            if lead < ramp_s or lead > self.start_max_s:
                return self._reject(
                    plan_id,
                    "ACTIVATE",
                    "START_TIME",
                    f"start {lead:+.3f} s from now; allowed {ramp_s:.3f}..{self.start_max_s:g} s",
                    sender,
                    value=lead,
                    limit=ramp_s if lead < ramp_s else self.start_max_s,
                )
        self.command.activate(t_now, t_start, beta, offset, p.period_s)
        self.hover_rate_rad_s = plan.hover_rate_rad_s(self.limits.shaft_rate_rad_s)
        self.active_plan_id = plan_id
        self.owner = sender
        self._owner_seen = t_now
        start_fc_us = int(round((fc_now_s + (t_start - t_now)) * 1e6))
        ack = Ack(plan_id, "ACTIVATE", "ACCEPTED", target=sender, time_usec=start_fc_us)
        self._last_activation = ((int(msg.checksum), int(msg.start_time_usec)), ack)
        return ack

    def on_stop(self, msg: Any, sender: tuple[int, int], t_now: float) -> Ack:
        plan_id = int(msg.plan_id)
        if self.active_plan_id == 0:
            return Ack(plan_id, "STOP", "ACCEPTED", text="already nominal", target=sender)
        if plan_id not in (0, self.active_plan_id):
            return self._reject(
                plan_id, "STOP", "UNKNOWN_PLAN", f"running plan is {self.active_plan_id}", sender
            )
        if sender != self.owner:
            return self._reject(
                plan_id, "STOP", "NOT_OWNER", "only the plan owner may stop it", sender
            )
        stopped = self.active_plan_id
        self._to_nominal(t_now)
        return Ack(stopped, "STOP", "ACCEPTED", target=sender)

    # --- supervision ------------------------------------------------------------------------

    def on_traffic(self, sender: tuple[int, int], t_now: float) -> None:
        """Any message from the owner feeds the watchdog."""
        if sender == self.owner:
            self._owner_seen = t_now

    def tick(self, t_now: float) -> Ack | None:
        """Watchdog check; returns the unsolicited ack to send when it trips."""
        if self.active_plan_id and t_now - self._owner_seen > self.watchdog_s:
            plan_id, owner = self.active_plan_id, self.owner or (0, 0)
            self._to_nominal(t_now)
            self.watchdog_trips += 1
            return Ack(
                plan_id,
                "WATCHDOG",
                "REJECTED",
                "WATCHDOG",
                value=t_now - self._owner_seen,
                limit=self.watchdog_s,
                text=f"owner silent > {self.watchdog_s:g} s: rotors nominal",
                target=owner,
            )
        return None

    def state(self, t_now: float) -> str:
        return self.command.state(t_now)

    def _to_nominal(self, t_now: float) -> None:
        self.command.brake(t_now)
        self.hover_rate_rad_s = np.full(self.n_rotors, self.limits.shaft_rate_rad_s)
        self.active_plan_id = 0
        self.owner = None

    def _reject(
        self,
        plan_id: int,
        stage: str,
        reason: str,
        text: str,
        sender: tuple[int, int],
        rotor: int = NO_ROTOR,
        value: float = math.nan,
        limit: float = math.nan,
    ) -> Ack:
        ack = Ack(
            plan_id, stage, "REJECTED", reason, rotor, float(value), float(limit), text, sender
        )
        self.rejections.append(ack)
        return ack
