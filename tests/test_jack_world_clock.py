"""The JACK world's producer follows the graph's cycle: a rendered span the graph will never
play (behind it, or far ahead of it because JACK's frame-clock estimate was off before the
first cycle) is restarted at the next cycle instead of leaving the microphones silent."""

from __future__ import annotations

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
