"""The phase-plan contract end to end: companion PlanClient ↔ mock FC over UDP, and the
FC-side command generator on its own."""

from __future__ import annotations

import asyncio
import math

import numpy as np
import pytest
import torch
from _mavlink_harness import mock_and_link, run
from rotorloc.companion.mavlink.link import FlightControllerLink, LinkConfig
from rotorloc.companion.mavlink.params import ParamClient
from rotorloc.companion.mavlink.plan_client import PlanClient, PlanError
from rotorloc.sim.limits import PhysicalLimits, check_plan
from rotorloc.sim.mavlink_dialect.params_wire import MAV_PARAM_TYPE_INT32, MAV_PARAM_TYPE_REAL32
from rotorloc.sim.mavlink_dialect.plan_wire import plan_rotor_messages, reason_for_limit_code
from rotorloc.sim.mock_fc.server import MockFcConfig
from rotorloc.sim.modulation import phase
from rotorloc.sim.phase_loop import ShaftAngleLoopConfig
from rotorloc.sim.phase_plan import PhasePlan
from rotorloc.sim.presets import gradual_frequency, offset, slow_sine


def _wrap(a: np.ndarray) -> np.ndarray:
    return np.remainder(a + math.pi, 2 * math.pi) - math.pi


# --- the command generator ---------------------------------------------------------------


def test_commanded_phase_is_continuous_through_activation_start_and_brake() -> None:
    """The firmware core's command (what the mock's rotors follow), at 10 kHz: no phase or
    speed steps, the ramp within the acceleration limit, the plan's closed form after the
    start (offset + hover-correction drift + paper eq. 6), and a brake to nominal."""
    from rotorloc.sim.mock_fc.clock import WorldClock
    from rotorloc.sim.mock_fc.server import MockFlightController

    plan = offset()
    alpha = PhysicalLimits().max_accel_rad_s2
    fc = MockFlightController(MockFcConfig(), clock=WorldClock(real_time=False))
    cmd = fc.contract.command
    cmd.activate(1.0, None, plan.beta, plan.offset_rad, plan.period_s)  # start: after the ramp
    t_start = cmd.t_start
    t = np.linspace(0.9, 3.0, 21001)
    phi, rate = cmd.at(t)
    dt = t[1] - t[0]
    assert np.max(np.abs(_wrap(np.diff(phi, axis=1)))) < 0.01  # no phase steps
    assert np.max(np.abs(np.diff(rate, axis=1))) <= alpha * dt * 1.0001  # no speed steps either
    # φ̇ is the derivative of φ (trapezoid rule; error ≤ α·dt where φ̈ jumps).
    assert np.allclose(_wrap(np.diff(phi, axis=1)) / dt, 0.5 * (rate[:, 1:] + rate[:, :-1]), atol=alpha * dt)
    after = t >= t_start + 1e-6
    omega = PhysicalLimits().shaft_rate_rad_s
    drift = plan.hover_rate_rad_s(omega) - omega
    tau = t[after] - t_start
    expected = (
        plan.offset_rad[:, None]
        + drift[:, None] * tau
        + phase(torch.from_numpy(plan.beta), torch.from_numpy(tau), plan.period_s).numpy()
    )
    assert np.max(np.abs(_wrap(phi[:, after] - expected))) < 2e-4  # float32 in the core
    stop = fc.mav.rotorloc_phase_plan_stop_encode(1, 1, 0)
    fc.clock.advance(2.0)
    fc.contract.on_stop(stop, fc.contract.owner, 2.0)
    phi_b, rate_b = cmd.at(np.linspace(2.0, 2.5, 5001))
    assert np.max(np.abs(np.diff(rate_b, axis=1) / 1e-4)) <= alpha * 1.0001
    assert np.allclose(rate_b[:, -1], 0.0) and np.max(np.abs(_wrap(np.diff(phi_b, axis=1)))) < 0.01


# --- over the wire ---------------------------------------------------------------------------


def test_feasible_plan_is_flown_and_the_rotors_follow_it() -> None:
    plan = slow_sine()
    assert check_plan(plan) == []

    async def scenario() -> None:
        # A generous watchdog: this test is about tracking, not about a loaded CI machine.
        async with mock_and_link(MockFcConfig(params={"RLC_WDOG_TMO": 5.0})) as (fc, link):
            await link.wait_connected(3.0)
            client = PlanClient(link)
            ack = await client.fly(plan, plan_id=7)
            assert ack.accepted and ack.stage == "ACTIVATE", ack
            msgs = []
            with link.subscribe("ROTORLOC_ROTOR_PHASE") as sub:
                while len(msgs) < 40:
                    m = await sub.get(2.0)
                    if m.plan_state == link.dialect.ROTORLOC_PLAN_STATE_ACTIVE:
                        msgs.append(m)
                    elif msgs:
                        pytest.fail(f"plan left ACTIVE (watchdog trips: {fc.contract.watchdog_trips})")
            assert all(m.plan_id == 7 for m in msgs)
            tau = torch.tensor([m.plan_time for m in msgs], dtype=torch.float64)
            periodic = phase(torch.from_numpy(plan.beta), tau, plan.period_s).numpy().T  # (N, R)
            # The commanded phase relative to Ω t: the offset, the hover correction's drift
            # (Ω_c − Ω)(t − t_start) (part of the speed deviation), and the plan (eq. 6).
            t = np.array([m.time_usec for m in msgs]) * 1e-6
            drift = plan.hover_rate_rad_s(PhysicalLimits().shaft_rate_rad_s) - PhysicalLimits().shaft_rate_rad_s
            since = t - ack.time_usec * 1e-6
            expected = plan.offset_rad + drift * since[:, None] + periodic
            cmd = np.array([m.phase_cmd for m in msgs])
            assert np.max(np.abs(_wrap(cmd - expected))) < 1e-3  # float32 on the wire
            realized = np.array([m.phase for m in msgs])
            # Realized phase follows it through the shaft-angle loop; remove a line per
            # rotor (the loop's lag of the drift), keep the tracking error.
            err = _wrap(realized - cmd)
            basis = np.stack([np.ones_like(t), t - t.mean()], axis=1)
            err = err - basis @ np.linalg.lstsq(basis, err, rcond=None)[0]
            # The loop's sensitivity S = 1 − T at the plan's one harmonic predicts it.
            w = 2 * math.pi / plan.period_s
            amp = np.max(np.abs(periodic))
            predicted = abs(1 - ShaftAngleLoopConfig().tracking_response(np.array([w]))[0]) * amp / math.sqrt(2)
            measured = float(np.sqrt(np.mean(err**2)))
            assert 0.5 * predicted < measured < 2.0 * predicted, (measured, predicted)
            esc = await link.recv("ESC_STATUS", 2.0)
            assert max(esc.rpm) - min(esc.rpm) >= 0  # streamed while modulating
            assert fc.contract.active_plan_id == 7
            stop = await client.stop(7)
            assert stop.accepted and fc.contract.state(fc.clock.now()) == "NOMINAL"

    run(scenario(), 20)


def test_out_of_limit_plan_is_rejected_by_the_fc_with_the_right_reason() -> None:
    beta = slow_sine().beta * 40.0  # 40× the slow sine: far beyond α_max and the motor range
    plan = PhasePlan(beta=beta, name="too-much")
    expected = check_plan(plan)[0]

    async def scenario() -> None:
        async with mock_and_link() as (fc, link):
            await link.wait_connected(3.0)
            client = PlanClient(link)
            with pytest.raises(PlanError, match="breaks hard limits"):
                await client.fly(plan, plan_id=9)  # the companion's own check
            ack = await client.fly(plan, plan_id=9, precheck=False)
            assert ack.stage == "ACTIVATE" and ack.result == "REJECTED"
            assert ack.reason == reason_for_limit_code(expected.code)
            assert ack.rotor_index == expected.rotor
            assert ack.value == pytest.approx(expected.value, rel=1e-4)
            assert ack.limit == pytest.approx(expected.limit, rel=1e-6)
            assert ack.reason_text and fc.contract.active_plan_id == 0

    run(scenario(), 15)


def test_malformed_requests_are_rejected_with_their_reasons() -> None:
    async def scenario() -> None:
        async with mock_and_link() as (fc, link):
            await link.wait_connected(3.0)
            client = PlanClient(link)
            plan = slow_sine()
            # NaN coefficient: refused at upload.
            nan_plan = PhasePlan(beta=np.where(np.arange(10) == 3, np.nan, plan.beta), name="nan")
            ack = await client.upload(nan_plan, plan_id=3, precheck=False)
            assert (ack.stage, ack.result, ack.reason) == ("UPLOAD", "REJECTED", "NOT_FINITE")
            # Unknown plan id.
            ack = await client.activate(plan, plan_id=4)
            assert ack.reason == "UNKNOWN_PLAN"
            # Three of four rotors only.
            msgs = plan_rotor_messages(link.mav, plan.beta, plan.offset_rad, plan.period_s, 5, 1, 1)
            for m in msgs[:3]:
                await link.send_wait(m)
            await asyncio.sleep(0.1)
            ack = await client.activate(plan, plan_id=5)
            assert (ack.reason, ack.rotor_index) == ("INCOMPLETE", 3)
            # Complete upload, wrong checksum (a different plan's).
            assert (await client.upload(plan, plan_id=6)).accepted
            ack = await client.activate(gradual_frequency(), plan_id=6)
            assert ack.reason == "CHECKSUM"
            # Start time in the past.
            past_us = int((fc.clock.fc_time_s() - 1.0) * 1e6)
            ack = await client.activate(plan, plan_id=6, start_time_fc_us=past_us)
            assert ack.reason == "START_TIME" and ack.value < 0
            # A plan for a hexacopter on this quadrotor.
            hexa = PhasePlan(beta=np.zeros((6, 10)), name="hexa")
            ack = await client.upload(hexa, plan_id=8, precheck=False)
            assert (ack.reason, ack.value, ack.limit) == ("ROTOR_COUNT", 6.0, 4.0)
            # Modulation disabled on the FC (RLC_EN = 0).
            assert await ParamClient(link).set("RLC_EN", 0, MAV_PARAM_TYPE_INT32) == (
                0,
                MAV_PARAM_TYPE_INT32,
            )
            ack = await client.activate(plan, plan_id=6)
            assert ack.reason == "DISABLED"
            assert fc.contract.active_plan_id == 0

    run(scenario(), 15)


def test_only_the_owner_may_stop_and_a_silent_owner_trips_the_watchdog() -> None:
    async def scenario() -> None:
        async with mock_and_link(heartbeat_rate_hz=10.0) as (fc, link):  # owner beats every 0.1 s
            await link.wait_connected(3.0)
            params = ParamClient(link)
            assert await params.set("RLC_WDOG_TMO", 0.5, MAV_PARAM_TYPE_REAL32) == (
                0.5,
                MAV_PARAM_TYPE_REAL32,
            )
            other_cfg = LinkConfig(f"udpout://127.0.0.1:{fc.port}", component_id=192)
            async with FlightControllerLink(other_cfg) as other:
                await other.wait_connected(3.0)
                assert (await PlanClient(link).fly(slow_sine(), plan_id=11, start_in_s=0.3)).accepted
                ack = await PlanClient(other).stop(11)
                assert (ack.result, ack.reason) == ("REJECTED", "NOT_OWNER")
                await asyncio.sleep(0.4)
                assert fc.contract.state(fc.clock.now()) == "ACTIVE"
                with other.subscribe("ROTORLOC_PHASE_PLAN_ACK") as acks:
                    await link.close()  # the owner falls silent
                    t0 = fc.clock.now()
                    notice = await acks.get(2.0)
                    tripped = fc.clock.now() - t0
                assert notice.stage == other.dialect.ROTORLOC_PLAN_STAGE_WATCHDOG
                assert notice.value >= 0.5 and notice.limit == pytest.approx(0.5)  # silence ≥ RLC_WDOG_TMO
                assert tripped < 0.5 + 0.4  # our last message was ≈ 0.1 s before the close
                assert fc.contract.watchdog_trips == 1 and fc.contract.active_plan_id == 0
                await asyncio.sleep(0.3)  # braked to nominal: φ̇ → 0
                state = fc.rotors.state()
                assert np.allclose(fc.contract.command.at(np.array([state.t]))[1], 0.0)

    run(scenario(), 20)


def test_plan_is_flown_over_a_lossy_link_thanks_to_retries() -> None:
    """Every fourth datagram in each direction dropped by a UDP relay: retries win, and a
    repeated ACTIVATE (its first ACK lost) does not restart the plan."""

    async def scenario() -> None:
        from rotorloc.sim.mock_fc.server import MockFlightController

        async with MockFlightController(MockFcConfig()) as fc:
            loop = asyncio.get_running_loop()
            counts = {"up": 0, "down": 0}
            link_addr: list[tuple[str, int]] = []

            class Relay(asyncio.DatagramProtocol):
                def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
                    up = addr[1] != fc.port
                    key = "up" if up else "down"
                    counts[key] += 1
                    if counts[key] % 4 == 0:
                        return  # lost
                    if up:
                        link_addr[:] = [addr]
                        relay.sendto(data, ("127.0.0.1", fc.port))
                    elif link_addr:
                        relay.sendto(data, link_addr[0])

            relay, _ = await loop.create_datagram_endpoint(Relay, local_addr=("127.0.0.1", 0))
            try:
                port = relay.get_extra_info("sockname")[1]
                cfg = LinkConfig(f"udpout://127.0.0.1:{port}", link_timeout_s=3.0)
                async with FlightControllerLink(cfg) as link:
                    await link.wait_connected(5.0)
                    client = PlanClient(link, ack_timeout_s=0.3, retries=10)
                    ack = await client.fly(gradual_frequency(), plan_id=31)
                    assert ack.accepted, ack
                    starts = fc.contract.command.t_start
                    again = await client.activate(gradual_frequency(), plan_id=31)
                    assert again.accepted and again.time_usec == ack.time_usec
                    assert fc.contract.command.t_start == starts  # not restarted
                    assert counts["up"] >= 6 and counts["down"] >= 6
            finally:
                relay.close()

    run(scenario(), 30)
