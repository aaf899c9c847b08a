"""A companion computer with busy neighbours: the daemon and two busy-loop
processes pinned to the same two CPUs, the daemon at its configured priority (`sched.nice`,
here with the mock FC in its process) and the estimator below it (`sched.estimator_nice`, as
the worker process sets it), an estimator whose full search costs 0.8 of a window period of
CPU time (so that it falls behind once it shares the CPUs) and whose tracking fit is cheap.
Estimates still reach the FC, none older than the latency cap, through the cheaper mode,
and the daemon says plainly that it fell behind. Asserts what must hold on any machine,
however loaded, never a rate (benchmarks/bench_starvation.py measures that)."""

from __future__ import annotations

import asyncio
import hashlib
import logging
import os
import subprocess
import sys
import threading
import time
from types import SimpleNamespace

import pytest
import torch
from _mavlink_harness import run
from rotorloc.companion.config import SchedConfig
from rotorloc.companion.daemon import raise_priority
from rotorloc.companion.demo import JACK_MAX_LOAD_PER_CORE
from rotorloc.companion.estimator_mode import TRACK
from rotorloc.models.physics.lm_solver import FitStatus

from tests._companion_harness import TIMEOUT_S, FixedEstimator, running_companion, wait_until

CPUS = 2  # a 2-core companion computer
NEIGHBOURS = 2
SEARCH_PERIODS = 0.8  # the full search's CPU time, in window periods
TRACK_PERIODS = 0.05
FLIGHT_S = 12.0  # with the neighbours running, after the plan started
BUSY = [sys.executable, "-c", "while True: pass"]


def _iterations_per_cpu_s() -> float:
    t0 = time.thread_time()
    hashlib.pbkdf2_hmac("sha256", b"x", b"salt", 20000)
    return 20000 / max(time.thread_time() - t0, 1e-4)


class CpuBoundEstimator(FixedEstimator):
    """Answers the room centre after burning CPU (pbkdf2 releases the interpreter lock, as
    torch's kernels do): `search_s` of CPU time for the full search, `track_s` to track; its
    thread at `nice` (what `estimator_worker._init` does in the worker process)."""

    def __init__(self, search_s: float, track_s: float, nice: int):
        super().__init__()
        rate = _iterations_per_cpu_s()
        self.search_n, self.track_n = max(int(search_s * rate), 1), max(int(track_s * rate), 1)
        self.nice = nice

    def _burn(self, n: int) -> None:
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), self.nice)  # this thread (Linux)
        hashlib.pbkdf2_hmac("sha256", b"x", b"salt", n)

    def estimate(self, signals, phases, azimuth_rad):
        self._burn(self.search_n)
        return super().estimate(signals, phases, azimuth_rad)

    def fit(self, signals, phases, azimuth_rad, initial_m=None):
        self._burn(self.track_n)
        return SimpleNamespace(position_m=initial_m.reshape(1, 2), status=torch.tensor([int(FitStatus.CONVERGED)]))


_LOAD = os.getloadavg()[0] / (os.cpu_count() or 1)


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="needs CPU affinity (Linux)")
# Beyond this load the in-process harness itself forms no windows (2 in 27 s at load 6.5 per
# core, with no neighbour at all): what is left to test there is the machine, not the daemon.
@pytest.mark.skipif(_LOAD > JACK_MAX_LOAD_PER_CORE, reason=f"load {_LOAD:.1f} per core: the harness is not real time")
def test_busy_neighbours_still_get_fresh_estimates_through_tracking(caplog) -> None:
    sched = SchedConfig()
    nice_before = os.getpriority(os.PRIO_PROCESS, 0)
    if not raise_priority(sched.nice):  # this thread: the loop's, the mock FC's and the daemon's
        pytest.skip(f"nice {sched.nice} not permitted here (the daemon's own priority needs CAP_SYS_NICE)")
    before = os.sched_getaffinity(0)
    os.sched_setaffinity(0, set(sorted(before)[:CPUS]))  # the daemon's threads and the neighbours inherit it
    busy: list[subprocess.Popen] = []

    async def scenario() -> None:
        async with running_companion(prepare=_with_estimator) as r:
            comp, fc = r.comp, r.fc
            # The premise: a synced link gets busy neighbours. Until PX4's TIMESYNC filter has
            # converged it stamps every estimate on arrival (no age the FC can check: NaN latency),
            # and round trips of ≥ 10 ms (busy neighbours') do not count towards it. The companion
            # holds its estimates until it has answered enough requests, but cannot see which ones
            # PX4 refused: any it published before PX4 converged are not judged.
            await wait_until(lambda: fc.timesync.converged, TIMEOUT_S, "PX4's TIMESYNC filter to converge")
            synced_from = len(fc.sink.samples)
            default_priority = lambda: os.setpriority(os.PRIO_PROCESS, 0, 0)  # noqa: E731 (not the daemon's)
            busy.extend(subprocess.Popen(BUSY, preexec_fn=default_priority) for _ in range(NEIGHBOURS))
            t0 = time.monotonic()
            await asyncio.sleep(FLIGHT_S)
            s, cap = comp.localizer.stats, comp.cfg.publish.max_estimate_age_s
            try:
                await wait_until(lambda: s.modes[TRACK] > 0, TIMEOUT_S, "a tracked estimate")
            except AssertionError as exc:
                seen = f"{s.windows} windows, {s.estimates} estimates {dict(s.modes)}, refused {dict(s.rejected)}"
                raise AssertionError(f"{exc}: {seen}") from None
            assert fc.sink.samples[synced_from:], (
                f"no estimate reached the FC in {time.monotonic() - t0:.0f} s: {dict(s.rejected)}"
            )
            # The cap is at send time; 0.25 s more for the loopback into this busy process's loop.
            late = [x.latency_s for x in fc.sink.samples[synced_from:] if not x.latency_s <= cap + 0.25]
            synced = f"PX4's TIMESYNC converged: {fc.timesync.converged}, {fc.timesync.stats}"
            assert not late, f"estimates older than the {cap} s cap (NaN: unstamped) reached the FC: {late}; {synced}"
            assert s.published == len(fc.sink.samples) and s.modes[TRACK] >= 1, dict(s.modes)
            assert not r.task.done(), "the daemon died"

    def _with_estimator(comp) -> None:
        from rotorloc.companion.estimator_worker import ThreadEstimator

        p = comp.commander.plan.period_s
        comp.localizer.estimator = comp.estimator = ThreadEstimator(
            CpuBoundEstimator(SEARCH_PERIODS * p, TRACK_PERIODS * p, sched.estimator_nice), comp.estimator.st
        )

    try:
        with caplog.at_level(logging.WARNING, "rotorloc.localizer"):
            run(scenario(), 60)
    finally:
        for p in busy:
            p.kill()
            p.wait()
        os.sched_setaffinity(0, before)
        os.setpriority(os.PRIO_PROCESS, 0, nice_before)
    said = [rec.getMessage() for rec in caplog.records]
    assert any(m.startswith("estimator mode track: the estimator is behind") for m in said), said
