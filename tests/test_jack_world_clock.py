"""The JACK world's producer follows the graph's cycle: a rendered span the graph will never
play (behind it, or far ahead of it because JACK's frame-clock estimate was off before the
first cycle) is restarted at the next cycle instead of leaving the microphones silent; and its
clock never goes NaN while the first cycle replaces the readings taken before it."""

from __future__ import annotations

import math

import numpy as np
from rotorloc.sim.demo.jack_audio import LEAD_S, JackWorldAudio


def _world() -> JackWorldAudio:
    return JackWorldAudio(lambda t, n: np.zeros((n, 2)), channels=2, period_frames=1024, realtime=False)


def test_a_span_far_ahead_of_the_graph_restarts_at_its_next_cycle() -> None:
    w = _world()
    w._valid_from, w._valid_to = 30 * 48000, 30 * 48000 + 4096  # the estimate ran 30 s ahead
    w._follow_graph(5000)
    assert (w._valid_from, w._valid_to, w.skips) == (6024, 6024, 1)


def test_a_span_the_graph_jumped_past_restarts_at_its_next_cycle() -> None:
    w = _world()
    w._valid_from, w._valid_to = 0, 8192
    w._follow_graph(10_000)
    assert (w._valid_from, w._valid_to, w.skips) == (11_024, 11_024, 1)


def test_a_span_within_the_lead_is_kept() -> None:
    w = _world()
    start = 5000 + int(LEAD_S * 48000)  # as start() places it: one lead past the clock
    w._valid_from, w._valid_to = start, start + 4096
    w._follow_graph(5000)
    w._follow_graph(5000 + 1024)
    w._valid_from = 0  # later: the buffer's history behind the graph, the lead in front
    w._follow_graph(start)
    assert (w._valid_from, w._valid_to, w.skips) == (0, start + 4096, 0)


class _Client:
    """What `_process` reads of a JACK client; the producer thread runs while it reads the clock."""

    def __init__(self, on_read) -> None:
        self.last_frame_time = self.frame_time_value = 48_000
        self.frames_since_cycle_start = 10
        self.on_read = on_read

    @property
    def frame_time(self) -> int:
        self.on_read()  # the thread switch: the producer updates its clock here
        return self.frame_time_value


def test_the_first_cycle_never_leaves_the_producer_a_clock_of_nothing() -> None:
    w = _world()
    seen: list[float] = []

    def producer_step() -> None:
        if w._cycle_frame is not None or seen:  # as the producer loop, at any moment
            w._update_t0()
        seen.append(w._t0)

    w.client = _Client(lambda: None)
    w._sync_clock()  # readings before the first cycle (from another thread)
    w.client.on_read = producer_step
    w.outports = []
    w._valid_from, w._valid_to = 0, 1 << 20
    w._process(1024)  # the first cycle: its reading replaces the earlier ones
    w._process(1024)
    producer_step()
    assert seen and all(math.isfinite(t) for t in seen), seen
    assert len(w._offsets) == 2  # the two cycles' readings only
