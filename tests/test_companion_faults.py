"""Faults: each one returns the rotors to nominal (a STOP the mock receives) and leaves the
daemon alive; modulation resumes once the fault clears. Real UDP on 127.0.0.1."""

from __future__ import annotations

import asyncio

import pytest

from tests._companion_harness import (
    TIMEOUT_S,
    FixedEstimator,
    ToneDevice,
    mock_fc,
    plan_state,
    record_stops,
    running_companion,
    wait_until,
)


async def _with_companion(body, estimator=None):
    """`body(fc, comp, device, stops)` while the plan runs; it returns the FC it leaves running."""
    device = ToneDevice()
    async with running_companion(device, estimator) as r:
        r.fc = await body(r.fc, r.comp, device, record_stops(r.fc)) or r.fc
        assert not r.task.done(), "the daemon died"
    assert r.task.result() == 0


async def _fault_then_recover(fc, stops, inject, clear, what, seen=lambda: True):
    """Inject a fault, wait for its STOP (and `seen`: the fault's own trace, which on a loaded
    machine can come after a STOP for another cause), clear it, wait for the modulation."""
    n = len(stops)
    inject()
    await wait_until(lambda: len(stops) > n and plan_state(fc) == "NOMINAL", TIMEOUT_S, f"a STOP on {what}")
    await wait_until(seen, TIMEOUT_S, f"the trace of {what}")
    clear()
    await wait_until(lambda: plan_state(fc) == "ACTIVE", TIMEOUT_S, f"modulation after {what}")


def test_audio_and_telemetry_faults_return_rotors_to_nominal_and_recover():
    async def body(fc, comp, device, stops):
        def set_mode(mode):
            return lambda: setattr(device, "mode", mode)

        # Audio device gone and back: the outage is a gap in the ring, never spliced.
        await _fault_then_recover(fc, stops, set_mode("gone"), set_mode("ok"), "audio loss")
        assert comp.ring.stats.gaps >= 1 and "audio lost" in comp.commander.last_fault
        # NaN audio: the window is rejected and the modulation stopped.
        rejected = comp.localizer.stats.rejected
        await _fault_then_recover(
            fc, stops, set_mode("nan"), set_mode("ok"), "NaN audio", lambda: rejected["audio contains NaN or inf"] >= 1
        )
        # Stale rotor telemetry.
        rates = fc.rates_hz
        await _fault_then_recover(
            fc,
            stops,
            lambda: rates.__setitem__("ROTORLOC_ROTOR_PHASE", 0.0),
            lambda: rates.__setitem__("ROTORLOC_ROTOR_PHASE", 50.0),
            "stale telemetry",
        )
        assert "stale" in comp.commander.last_fault
        # Garbled rotor telemetry: angles that jump against the reported rate.
        orig, garbling = fc.build_message, {"on": False}

        def build(name):
            msg = orig(name)
            if name == "ROTORLOC_ROTOR_PHASE" and garbling["on"]:
                msg.angle = [(a + 2.0) % 6.28 for a in msg.angle]
            return msg

        fc.build_message = build
        await _fault_then_recover(
            fc, stops, lambda: garbling.update(on=True), lambda: garbling.update(on=False), "garbled telemetry"
        )
        assert comp.telem.stats.garbled >= 1 and "garbled" in comp.commander.last_fault

    asyncio.run(_with_companion(body))


def test_estimates_are_published_in_fc_time_and_a_localizer_error_stops_modulation():
    est = FixedEstimator()

    async def body(fc, comp, device, stops):
        # usec is the companion's clock, which the mock PX4 maps to its own once its TIMESYNC filter
        # has converged (500 answers: ≈ 2.5 s with the link's boost); before, it stamps on arrival,
        # so the companion holds its estimates until then: none arrives unstamped
        await wait_until(lambda: len(fc.sink.samples) >= 2, TIMEOUT_S, "estimates at the FC")
        assert all(x.stamp_valid for x in fc.sink.samples), [x.stamp_valid for x in fc.sink.samples]
        assert comp.link.fc_synced and fc.timesync.converged
        s = fc.sink.samples[-1]
        assert s.ned_m[:2] == pytest.approx((2.5, 2.5), abs=1e-6)  # room centre in NED
        n = len(stops)
        est.fail = True
        await wait_until(
            lambda: len(stops) > n and plan_state(fc) == "NOMINAL", TIMEOUT_S, "a STOP on a localizer error"
        )
        assert "localizer error" in comp.commander.last_fault

    asyncio.run(_with_companion(body, est))


def test_flight_controller_killed_and_restarted_mid_flight():
    async def body(fc, comp, device, stops):
        port = fc.port
        await fc.close()
        await wait_until(lambda: not comp.link.connected, TIMEOUT_S, "link loss")
        await wait_until(lambda: comp.commander.state == "nominal", TIMEOUT_S, "fault on link loss")
        fc2 = mock_fc(port)
        await fc2.start()
        await wait_until(lambda: plan_state(fc2) == "ACTIVE", 2 * TIMEOUT_S, "modulation on the restarted FC")
        assert any("link lost" in e for _, e in comp.events)
        return fc2

    asyncio.run(_with_companion(body))
