"""Reliability in the field (issue 17): the hold after a fault, the STOP ack, the clock map
through a flight-controller reboot, the latency cap. Mock FC, real UDP on 127.0.0.1, each
scenario bounded in seconds."""

from __future__ import annotations

import asyncio
import contextlib
import time

from _mavlink_harness import mock_and_link, run
from rotorloc.companion.mavlink.plan_client import PlanClient
from rotorloc.sim.presets import slow_sine

from tests._companion_harness import ToneDevice, make_companion, mock_fc, plan_state, record_stops, wait_until

TIMEOUT_S = 15.0  # generous: the 2-core machine is shared; each wait ends as soon as it holds


def test_stop_of_whatever_runs_is_acked_on_the_first_try() -> None:
    """STOP plan 0 is answered about the plan it stopped (plan_id 1): that answer is the ack."""

    async def scenario() -> None:
        async with mock_and_link() as (fc, link):
            await link.wait_connected(3.0)
            client = PlanClient(link, ack_timeout_s=0.5, retries=3)
            assert (await client.upload(slow_sine(), 1)).accepted
            assert (await client.activate(slow_sine(), 1)).accepted
            stops = record_stops(fc)
            t0 = time.monotonic()
            ack = await client.stop(0)
            took = time.monotonic() - t0
            assert ack.accepted and ack.plan_id == 1  # the plan that was stopped, not "already nominal"
            assert len(stops) == 1, f"{len(stops)} STOPs sent: the first ack was not matched"
            assert took < client.ack_timeout_s, took
            assert plan_state(fc) == "NOMINAL"

    run(scenario(), 20)


def _record_activations(fc) -> list[float]:
    times: list[float] = []
    orig = fc._on_plan_activate

    def on_activate(msg, addr, sender):
        times.append(time.monotonic())
        orig(msg, addr, sender)

    fc._on_plan_activate = on_activate
    return times


def _slow_stop_acks(fc, delay_s: float) -> None:
    """A radio link's latency on the STOP's answer: the FC stops at once, the ack comes late."""
    orig_send = fc._send_ack

    def send_ack(ack, addr):
        if ack.stage == "STOP":
            asyncio.get_running_loop().call_later(delay_s, orig_send, ack, addr)
        else:
            orig_send(ack, addr)

    fc._send_ack = send_ack


def test_every_fault_holds_modulation_off_for_its_configured_time() -> None:
    """Persistent NaN audio: each window is a fault. However long the STOP's ack takes, the
    next activation comes ≥ retry_after_fault_s after the stop (no restart during the ack)."""

    async def scenario() -> None:
        fc = mock_fc()
        await fc.start()
        device = ToneDevice()
        comp = make_companion(fc, device)
        # A hold well above an upload's time, so a restart during the ack shows as a short gap.
        hold = comp.cfg.modulation.retry_after_fault_s = 1.0
        task = asyncio.create_task(comp.run(install_signals=False))
        try:
            await wait_until(lambda: plan_state(fc) == "ACTIVE", TIMEOUT_S, "modulation to start")
            stops, activations = record_stops(fc), _record_activations(fc)
            _slow_stop_acks(fc, 0.25)
            device.mode = "nan"
            await wait_until(lambda: len(activations) >= 2, TIMEOUT_S, "two restarts after NaN faults")
            device.mode = "ok"
            for a in activations:
                before = [s for s in stops if s < a]
                assert before, "activated without a stop first"
                gap = a - before[-1]
                assert gap >= hold, f"restarted {gap * 1e3:.0f} ms after a stop (hold {hold} s)"
            assert not task.done(), "the daemon died"
        finally:
            comp.stop_event.set()
            with contextlib.suppress(Exception):
                await asyncio.wait_for(task, 5.0)
            await fc.close()

    run(scenario(), 40)
