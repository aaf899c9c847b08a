"""Upload, activate and stop a phase-modulation plan on the flight controller (project dialect).

Each request is answered by ROTORLOC_PHASE_PLAN_ACK; a request whose ack does not come in
`ack_timeout_s` is sent again, `retries` times (UDP and radios drop frames). The companion
checks the plan against the hard limits before sending (`precheck`), the flight controller
checks again on activation and its verdict is the one that counts.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from rotorloc.companion.mavlink.link import FlightControllerLink
from rotorloc.sim.limits import PhysicalLimits, check_plan
from rotorloc.sim.mavlink_dialect.plan_wire import PlanAck, enum_value, plan_checksum, plan_rotor_messages
from rotorloc.sim.phase_plan import PhasePlan


class PlanError(RuntimeError):
    """A plan request failed: refused locally, or no answer from the flight controller."""


class PlanClient:
    def __init__(
        self,
        link: FlightControllerLink,
        ack_timeout_s: float = 0.5,
        retries: int = 3,
        limits: PhysicalLimits | None = None,
    ):
        self.link = link
        self.ack_timeout_s = ack_timeout_s
        self.retries = retries
        self.limits = limits or PhysicalLimits()

    def _target(self) -> tuple[int, int]:
        return self.link.config.fc_system_id, self.link.config.fc_component_id

    async def _request(self, msg: Any, plan_id: int, stage: str, rotor: int | None = None) -> PlanAck:
        d = self.link.dialect
        stage_v = enum_value(d, "ROTORLOC_PLAN_STAGE", stage)
        me = (self.link.config.system_id, self.link.config.component_id)

        # A STOP of plan 0 ("whatever runs") is answered about the plan it stopped
        # (sim/mock_fc/plan_contract.py on_stop; ROTORLOC_PHASE_PLAN_ACK.plan_id is "the plan
        # the answer is about"): matching only plan_id 0 left the first STOP's ack unmatched
        # and every fault waited ack_timeout_s for the retry's "already nominal".
        any_plan = stage == "STOP" and plan_id == 0

        def matches(m: Any) -> bool:
            return (
                (any_plan or m.plan_id == plan_id)
                and m.stage == stage_v
                and (m.target_system, m.target_component) == me
                and (rotor is None or m.rotor_index == rotor)
            )

        with self.link.subscribe("ROTORLOC_PHASE_PLAN_ACK") as sub:
            for _ in range(self.retries + 1):
                await self.link.send_wait(msg)
                try:
                    while True:
                        m = await sub.get(self.ack_timeout_s)
                        if matches(m):
                            return PlanAck.from_message(d, m)
                except TimeoutError:
                    continue
        raise PlanError(
            f"no ROTORLOC_PHASE_PLAN_ACK for {stage} of plan {plan_id} after "
            f"{self.retries + 1} tries ({self.ack_timeout_s} s each)"
        )

    async def upload(self, plan: PhasePlan, plan_id: int, precheck: bool = True) -> PlanAck:
        """Send every rotor's chunk; returns the last ack (ACCEPTED once the plan is complete)."""
        if precheck:
            violations = check_plan(plan, self.limits)
            if violations:
                raise PlanError(
                    f"plan {plan.name!r} breaks hard limits (govern it first): "
                    + "; ".join(v.reason for v in violations)
                )
        ts, tc = self._target()
        msgs = plan_rotor_messages(self.link.mav, plan.beta, plan.offset_rad, plan.period_s, plan_id, ts, tc)
        ack: PlanAck | None = None
        for r, msg in enumerate(msgs):
            ack = await self._request(msg, plan_id, "UPLOAD", rotor=r)
            if ack.result == "REJECTED":
                return ack
        assert ack is not None
        return ack

    async def activate(self, plan: PhasePlan, plan_id: int, start_time_fc_us: int = 0) -> PlanAck:
        """Activate a stored plan; start_time_fc_us = 0 starts as soon as the FC can."""
        ts, tc = self._target()
        crc = plan_checksum(plan.beta, plan.offset_rad, plan.period_s)
        msg = self.link.mav.rotorloc_phase_plan_activate_encode(ts, tc, plan_id, crc, int(start_time_fc_us))
        return await self._request(msg, plan_id, "ACTIVATE")

    async def stop(self, plan_id: int = 0) -> PlanAck:
        ts, tc = self._target()
        return await self._request(self.link.mav.rotorloc_phase_plan_stop_encode(ts, tc, plan_id), plan_id, "STOP")

    async def fly(
        self, plan: PhasePlan, plan_id: int, start_in_s: float | None = None, precheck: bool = True
    ) -> PlanAck:
        """Upload and activate; with `start_in_s`, the start is stamped in FC time via TIMESYNC."""
        ack = await self.upload(plan, plan_id, precheck)
        if not ack.accepted:
            return ack
        start_us = 0
        if start_in_s is not None:
            fc_s, _ = self.link.clock_map.local_to_fc(self.link.now() + start_in_s)
            start_us = int(np.round(fc_s * 1e6))
        return await self.activate(plan, plan_id, start_us)
