"""Reliability in the field: the hold after a fault, the STOP ack, the clock map
through a flight-controller reboot, the latency cap. Mock FC, real UDP on 127.0.0.1, each
scenario bounded in seconds."""

from __future__ import annotations

import asyncio
import math
import threading
import time

import numpy as np
import pytest
from _mavlink_harness import mock_and_link, run
from rotorloc.companion.capture import InProcessSource
from rotorloc.companion.config import AudioConfig
from rotorloc.companion.daemon import EXIT_TASK_DIED, keep_up_problem
from rotorloc.companion.mavlink.plan_client import PlanClient
from rotorloc.companion.mavlink.timesync import MAX_CONSECUTIVE_DEVIATIONS, MAX_DRIFT, ClockMapper
from rotorloc.companion.windows import WindowRejected, check_capture
from rotorloc.sim.mock_fc.server import MockFcConfig, MockFlightController
from rotorloc.sim.presets import slow_sine

from tests._companion_harness import (
    BLOCK,
    RATE,
    TIMEOUT_S,
    FixedEstimator,
    ToneDevice,
    plan_state,
    record_stops,
    record_times,
    record_traffic,
    running_companion,
    wait_until,
)


def test_stop_of_whatever_runs_is_acked_on_the_first_try() -> None:
    """STOP plan 0 is answered about the plan it stopped (plan_id 1): that answer is the ack."""

    async def scenario() -> None:
        # A watchdog far above any stall of a loaded machine: the STOP must find the plan running.
        async with mock_and_link(MockFcConfig(params={"RLC_WDOG_TMO": 10.0}), link_timeout_s=5.0) as (fc, link):
            await link.wait_connected(3.0)
            client = PlanClient(link, ack_timeout_s=2.0, retries=3)  # 2 s: no retry on a loaded machine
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

    hold = 1.0  # well above an upload's time, so a restart during the ack shows as a short gap

    async def scenario() -> None:
        device = ToneDevice()
        async with running_companion(
            device, prepare=lambda c: setattr(c.cfg.modulation, "retry_after_fault_s", hold)
        ) as r:
            stops, activations = record_stops(r.fc), record_times(r.fc, "_on_plan_activate")
            _slow_stop_acks(r.fc, 0.25)
            device.mode = "nan"
            await wait_until(lambda: len(activations) >= 2, TIMEOUT_S, "two restarts after NaN faults")
            device.mode = "ok"
            for a in activations:
                before = [s for s in stops if s < a]
                assert before, "activated without a stop first"
                gap = a - before[-1]
                assert gap >= hold, f"restarted {gap * 1e3:.0f} ms after a stop (hold {hold} s)"
            assert not r.task.done(), "the daemon died"

    run(scenario(), 40)


# --- flight-controller reboot -------------------------------------------------


def _feed(cmap: ClockMapper, local_s: np.ndarray, fc_minus_local_s: float, rtt_s: float = 2e-3) -> None:
    for t in local_s:
        cmap.add_exchange(t - rtt_s / 2, t + fc_minus_local_s, t + rtt_s / 2)


def test_clock_map_resets_when_the_fc_clock_goes_backwards() -> None:
    """Boot 1 has run 300 s; boot 2 restarts at 0.5 s: one fit window must never hold both."""
    cmap = ClockMapper()
    _feed(cmap, 1000.0 + 0.5 * np.arange(40), -700.0)  # fc = local − 700 (boot 1)
    _feed(cmap, 1021.0 + 0.5 * np.arange(4), -1020.5)  # fc = local − 1020.5 (boot 2)
    est = cmap.estimate()
    assert cmap.resets == 1 and "backwards" in cmap.last_reset_reason
    assert est.n_samples == 4 and abs(est.drift) < 1e-6
    assert est.offset_s == pytest.approx(-1020.5, abs=1e-6)
    local, _ = cmap.fc_to_local(10.0)
    assert local == pytest.approx(1030.5, abs=1e-6)


def test_clock_map_resets_after_consecutive_jumps_and_ignores_one_outlier() -> None:
    cmap = ClockMapper()
    _feed(cmap, 0.5 * np.arange(20), 5.0)
    _feed(cmap, [10.0], 5.3)  # one answer 300 ms off: not fitted, no reset
    assert cmap.resets == 0 and cmap.estimate().offset_s == pytest.approx(5.0, abs=1e-6)
    _feed(cmap, 10.5 + 0.5 * np.arange(MAX_CONSECUTIVE_DEVIATIONS), 42.0)  # a jump forwards
    assert cmap.resets == 1 and cmap.estimate().offset_s == pytest.approx(42.0, abs=1e-6)


def test_clock_map_drift_is_bounded_and_the_inverse_never_divides_through_zero() -> None:
    """Answers drifting at −100 % (no real clock does) cannot make 1 + drift vanish."""
    cmap = ClockMapper()
    for i in range(10):
        t = 100.0 + 0.5 * i
        cmap.add_exchange(t - 1e-3, 50.0 + 0.0 * t, t + 1e-3)  # an FC clock that stands still
    est = cmap.estimate()
    assert abs(est.drift) <= MAX_DRIFT
    local, sigma = cmap.fc_to_local(50.0)
    assert math.isfinite(local) and math.isfinite(sigma)


def test_companion_survives_an_fc_reboot_faster_than_the_link_timeout() -> None:
    """The FC process dies and a new boot answers on the same port 0.1 s later (below the
    2.5 s link timeout): its clock restarted, the companion notices from the telemetry and
    TIMESYNC, maps the new clock, and modulates again with a start time the FC accepts."""

    async def scenario() -> None:
        async with running_companion() as r:
            comp, port = r.comp, r.fc.port
            await asyncio.sleep(1.0)  # the old boot's clock is now ≥ 6 s
            await r.fc.close()
            await asyncio.sleep(0.1)
            r.fc = fc = MockFlightController(MockFcConfig(port=port, flight_script="hover:600", fc_boot_offset_s=0.2))
            await fc.start()
            await wait_until(lambda: comp.telem.stats.fc_reboots >= 1, TIMEOUT_S, "the reboot to be noticed")
            await wait_until(lambda: plan_state(fc) == "ACTIVE", TIMEOUT_S, "modulation on the new boot")
            assert comp.link.clock_map.resets >= 1
            fc_est, _ = comp.link.clock_map.local_to_fc(time.monotonic())
            # The new boot's clock (the old one is ≥ 6 s ahead); 50 ms: round trips on a loaded machine.
            assert fc_est == pytest.approx(fc.clock.fc_time_s(), abs=0.05)
            assert abs(comp.link.clock_map.estimate().drift) < MAX_DRIFT
            assert any("rebooted" in e for _, e in comp.events)
            # The new boot's TIMESYNC filter starts over at its default 10 Hz (50 s to converge):
            # the link boosts it again and holds its estimates until then.
            await wait_until(lambda: fc.timesync.converged, TIMEOUT_S, "PX4's TIMESYNC on the new boot")
            assert not r.task.done(), "the daemon died"
        assert r.task.result() == 0

    run(scenario(), 60)


def test_a_dead_task_stops_the_rotors_and_exits_non_zero() -> None:
    def explode(msg, now):
        raise OverflowError("int too large to convert to float")

    async def scenario() -> None:
        async with running_companion() as r:
            r.comp.telem.on_rotor_phase = explode
            code = await asyncio.wait_for(r.task, TIMEOUT_S)
            assert code == EXIT_TASK_DIED
            assert plan_state(r.fc) == "NOMINAL"  # the shutdown's STOP reached the FC

    run(scenario(), 40)


# --- latency cap ----------------------------------------------------------------


class StarvedEstimator(FixedEstimator):
    """The plumbing double, 0.6 s a window: a starved CPU's estimator."""

    def estimate(self, signals, phases, azimuth_rad):
        time.sleep(0.6)
        return super().estimate(signals, phases, azimuth_rad)


def test_a_starved_estimators_stale_fixes_never_reach_the_fc() -> None:
    """Each fix is > 0.4 s old when it is ready (half a window + 0.6 s): none is sent."""

    async def scenario() -> None:
        async with running_companion(estimator=StarvedEstimator()) as r:
            comp = r.comp
            await wait_until(lambda: comp.localizer.stats.estimates >= 3, 2 * TIMEOUT_S, "three estimates")
            assert comp.publisher.stale >= 3
            assert comp.publisher.last_age_s > comp.cfg.publish.max_estimate_age_s
            assert r.fc.sink.samples == [], "a stale estimate reached the flight controller"

    run(scenario(), 60)


# --- nothing blocks the safety path ----------------------------------------------


class HangingSource:
    """In-process microphones whose driver can hang: `hang()` stops the audio (a read that
    never returns), makes stop() block for 4 s (beyond the daemon's 3 s device-call timeout)
    and every later start() block until `release()`."""

    name = "hanging"

    def __init__(self, device: ToneDevice):
        self.inner = InProcessSource(device.render, RATE, BLOCK)
        self.hung = threading.Event()
        self.released = threading.Event()
        self.calls: list[str] = []

    def hang(self) -> None:
        self.inner.render = self._block
        self.hung.set()

    def _block(self, host_s: float, n: int):
        self.released.wait(30.0)
        raise OSError("driver released")

    def release(self) -> None:
        self.released.set()

    def start(self, ring) -> None:
        self.calls.append("start")
        if self.hung.is_set():
            self.released.wait(30.0)
        self.inner.start(ring)

    def stop(self) -> None:
        self.calls.append("stop")
        if self.hung.is_set():
            self.released.wait(4.0)
        self.inner.stop()


def test_a_hung_audio_driver_never_stops_heartbeats_or_the_stop() -> None:
    """Audio read, stop and start all hang: the daemon still stops the plan itself (before the
    FC watchdog), and HEARTBEAT and TIMESYNC keep flowing while the driver is stuck."""

    source = HangingSource(ToneDevice())

    async def scenario() -> None:
        async with running_companion(prepare=lambda c: setattr(c, "source", source), stop_timeout_s=10.0) as r:
            try:
                await _hang_and_watch(r.fc, r.comp, r.task, source)
            finally:
                source.release()

    run(scenario(), 60)


async def _hang_and_watch(fc, comp, task, source: HangingSource) -> None:
    stops, traffic = record_stops(fc), record_traffic(fc)
    t_hang = time.monotonic()
    source.hang()
    await wait_until(lambda: stops, TIMEOUT_S, "the daemon's STOP")
    await wait_until(lambda: source.calls.count("start") >= 2, TIMEOUT_S, "a reopen attempt")
    await asyncio.sleep(2.0)  # start() is stuck in its thread all along
    assert fc.contract.watchdog_trips == 0, "the FC watchdog stopped the plan, not the daemon"
    assert stops[0] - t_hang < 1.0 + comp.cfg.audio.stall_timeout_s
    beats = [t for m, t in traffic if m == "HEARTBEAT" and t > stops[0]]
    syncs = [t for m, t in traffic if m == "TIMESYNC" and t > stops[0]]
    assert len(beats) >= 3 and max(np.diff(beats)) < 2.0, np.diff(beats)
    assert len(syncs) >= 5
    assert not task.done(), "the daemon died"


# --- clipping and saturation -------------------------------------------------------


def _tone(n: int = 4096, amp: float = 0.3) -> np.ndarray:
    t = np.arange(n) / RATE
    return (amp * np.sin(2 * np.pi * 141.0 * t)[:, None] * np.ones(8)).astype(np.float32)  # (n, 8)


def test_raw_window_checks_refuse_clipping_dc_and_a_dead_mic_and_pass_clean_audio() -> None:
    audio = AudioConfig()
    check_capture(_tone(amp=0.98), audio)  # loud but below the clip level: accepted
    clipped = _tone()
    clipped[:, 3] = np.clip(4 * clipped[:, 3], -1.0, 1.0)  # mic 3 driven 4× into the rails
    with pytest.raises(WindowRejected, match=r"audio clipped \(mic 3: [1-9]\d\.\d\d % of samples"):
        check_capture(clipped, audio)
    dc = _tone(amp=0.05)
    dc[:, 5] += 0.4  # a biased preamp, or a channel stuck near a rail
    with pytest.raises(WindowRejected, match=r"DC offset or saturated \(mic 5: mean 0\.40"):
        check_capture(dc, audio)
    dead = _tone()
    dead[:, 6] = 0.0
    with pytest.raises(WindowRejected, match=r"channel flat \(mic 6"):
        check_capture(dead, audio)


class ClippingDevice(ToneDevice):
    """The harness's tones driven 30× into the converter's rails."""

    def render(self, host_s: float, n: int) -> np.ndarray:
        return np.clip(30 * super().render(host_s, n), -1.0, 1.0)


def test_clipped_audio_is_refused_before_an_estimator_that_accepts_everything() -> None:
    est = FixedEstimator()  # answers "ok" to any window

    async def scenario() -> None:
        async with running_companion(ClippingDevice(), est) as r:
            rejected = r.comp.localizer.stats.rejected
            await wait_until(lambda: rejected["audio clipped"] >= 3, 2 * TIMEOUT_S, "windows refused as clipped")
            assert est.calls == 0 and r.comp.localizer.stats.published == 0 and r.fc.sink.samples == []

    run(scenario(), 60)


# --- a machine that cannot keep up ------------------------------------------------


def test_the_daemon_says_plainly_when_the_estimator_cannot_keep_up() -> None:
    period = 0.34
    assert keep_up_problem([0.1] * 8, period, 0) is None
    assert keep_up_problem([3.6] * 4, period, 9) is None  # too few windows to judge
    why = keep_up_problem([0.1, 3.6, 3.7, 54.0, 3.9, 4.0], period, 9)
    assert why is not None and "cannot keep up" in why
    assert "needs 3.90 s a window, a window comes every 0.34 s (9 skipped as late" in why
