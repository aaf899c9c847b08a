"""The estimator's mode: the localizer searches while its worker keeps up, tracks
from the last estimate when it falls behind, and searches again once caught up or when
tracking loses the fix. A real LocalizerTask and ThreadEstimator around a timed estimator;
a real ML fit for the tracking's accuracy."""

from __future__ import annotations

import asyncio
import logging
import math
import time
from types import SimpleNamespace

import numpy as np
import torch
from rotorloc.companion.config import CompanionConfig, LocalizerConfig
from rotorloc.companion.estimator_mode import CAUGHT_UP_WINDOWS, SEARCH, TRACK, EstimatorMode
from rotorloc.companion.estimator_worker import ThreadEstimator, run_window
from rotorloc.companion.localizer import LocalizerTask
from rotorloc.companion.mavlink.link import LinkConfig
from rotorloc.companion.windows import Window
from rotorloc.models.harness import Estimate, simulate_windows
from rotorloc.models.physics.lm_solver import FitStatus
from rotorloc.models.physics.ml_estimator import MaximumLikelihoodLocalizer
from rotorloc.sim.presets import preset
from rotorloc.sim.scene import Scene

PERIOD_S = 0.4  # the plan's window period in this test
SLOW_SEARCH_S = 0.6  # a full search on a starved CPU: longer than a window
TRUTH = (2.0, 3.0)


class TimedEstimator:
    """Full search `search_s` seconds; a tracking fit at once, converged unless `lose`. Answers
    near TRUTH, so the aggregate stays healthy. Records what it was asked to do."""

    name = "timed"

    def __init__(self) -> None:
        self.search_s, self.lose, self.calls = SLOW_SEARCH_S, False, []

    def estimate(self, signals, phases, azimuth_rad):
        self.calls.append("search")
        time.sleep(self.search_s)
        return Estimate(torch.tensor([TRUTH]), None, torch.tensor([True]))

    def fit(self, signals, phases, azimuth_rad, initial_m=None):
        self.calls.append("track")
        status = FitStatus.RESIDUAL_MISMATCH if self.lose else FitStatus.CONVERGED
        return SimpleNamespace(position_m=initial_m.reshape(1, 2) + 0.001, status=torch.tensor([int(status)]))


class Sent:
    def vision(self, fix, yaw_ned_rad, down_m) -> bool:
        return True


def _localizer(est: TimedEstimator) -> LocalizerTask:
    link = LinkConfig(url="udpout://127.0.0.1:1")  # never opened: no link in this test
    cfg = CompanionConfig(link=link, localizer=LocalizerConfig(aggregate_min_windows=1))
    commander = SimpleNamespace(plan=SimpleNamespace(period_s=PERIOD_S))
    telem = SimpleNamespace(position_ned=None, baro_altitude_m=None, displacement_ned=lambda t0, t1: None)
    return LocalizerTask(cfg, None, telem, commander, None, ThreadEstimator(est), Sent(), 16000.0)


def _window(fc_s: float) -> Window:
    return Window(fc_s, np.zeros((8, 1025), np.float32), np.zeros((4, 1024), np.float32), 0.0, 0.0, 0.0, 0.0)


async def _windows(loc: LocalizerTask, n: int, fc0: float) -> float:
    """`n` windows one period apart, each handed over as soon as its audio has ended and the
    previous answer came (as `LocalizerTask.run` does)."""
    fc = fc0
    for _ in range(n):
        await loc.localize(_window(fc), time.monotonic())
        fc += PERIOD_S
    return fc


def test_a_slow_search_switches_to_tracking_and_back_once_caught_up(caplog) -> None:
    est = TimedEstimator()
    loc = _localizer(est)

    async def scenario() -> None:
        fc = await _windows(loc, 1, 10.0)  # the first window: a search, 0.6 s > the 0.4 s period
        assert est.calls == ["search"] and loc.mode.mode == TRACK
        est.search_s = 0.0  # the neighbours are gone
        fc = await _windows(loc, CAUGHT_UP_WINDOWS, fc)  # tracked, each answered at once
        assert est.calls[1:] == ["track"] * CAUGHT_UP_WINDOWS and loc.mode.mode == SEARCH
        fc = await _windows(loc, 2, fc)
        assert est.calls[-2:] == ["search", "search"] and loc.mode.mode == SEARCH

    with caplog.at_level(logging.WARNING, "rotorloc.localizer"):
        asyncio.run(scenario())
    assert dict(loc.stats.modes) == {SEARCH: 3, TRACK: CAUGHT_UP_WINDOWS}
    assert loc.stats.tracked == CAUGHT_UP_WINDOWS and loc.stats.published == 3 + CAUGHT_UP_WINDOWS
    said = [r.getMessage() for r in caplog.records]
    assert any(m.startswith("estimator mode track: the estimator is behind") for m in said), said
    assert any(m.startswith("estimator mode search: caught up") for m in said), said


def test_lost_tracking_searches_the_next_window_and_a_search_still_behind_waits_longer() -> None:
    est = TimedEstimator()
    loc = _localizer(est)

    async def scenario() -> None:
        fc = await _windows(loc, 1 + CAUGHT_UP_WINDOWS, 10.0)  # slow search, then tracked ones
        assert loc.mode.mode == SEARCH  # the tracked answers kept up: try the search again
        fc = await _windows(loc, 1, fc)  # still 0.6 s: behind again
        assert loc.mode.mode == TRACK and loc.mode.caught_up_needed == 2 * CAUGHT_UP_WINDOWS
        est.lose = True  # the fit fails its χ² test
        fc = await _windows(loc, 1, fc)
        assert est.calls[-1] == "track" and loc.mode.mode == SEARCH
        assert loc.stats.rejected["estimator not ok"] == 1
        await _windows(loc, 1, fc)
        assert est.calls[-1] == "search"

    asyncio.run(scenario())
    assert loc.mode.switches == 5  # track, search, track, search (lost), track (the last slow search)


def test_windows_skipped_as_late_switch_to_tracking() -> None:
    mode = EstimatorMode()
    mode.answered(SEARCH, 0.1, PERIOD_S, True)
    assert mode.mode == SEARCH
    mode.skipped_late()
    assert mode.mode == TRACK and mode.switches == 1


def test_a_tracking_fit_from_near_the_truth_converges_to_it() -> None:
    """The reference scene, a slow_sine window at 40 dB: LM from a start 5 cm off the truth
    converges, to the noise's ≈ 1 cm (the full search of this window lands 0.01 mm from the
    tracked fit: 9.7 mm off the truth, measured by hand; not repeated here, it takes seconds)."""
    scene = Scene()
    truth, az = torch.tensor([[1.8, 3.1]]), torch.tensor([0.6])
    ph = torch.as_tensor(preset("slow_sine").phase_samples(scene.period_samples), dtype=torch.float32)
    gen = torch.Generator().manual_seed(5)
    sig, real = simulate_windows(scene.tensors(torch.float32), truth, az, ph, 40.0, math.inf, gen)
    start = truth[0].numpy() + np.array([0.04, -0.03])
    pos, ok, _, why, _ = run_window(
        MaximumLikelihoodLocalizer(scene), None, sig[0].numpy(), real[0].numpy(), 0.6, start
    )
    assert ok, why
    assert float(np.linalg.norm(pos - truth[0].numpy())) < 0.015
