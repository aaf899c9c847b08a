"""End to end: the simulated flight with the companion in the loop localizes, publishes in
FC time, leaves the rotors at nominal, and records the live view (read back from the .rrd).

The physics estimator's own evaluation (reports/eval/reference.md: slow_sine, 25 dB, single
window 0.74 cm) is on ideal windows; in the loop the error budget adds the audio-to-telemetry
alignment, the yaw during a window and the plan's hover-rate correction, so the bound here
is 15 cm (`rotorloc demo` measures ≈ 4 cm).
"""

from __future__ import annotations

import asyncio

import pytest
from rotorloc.companion.demo import DemoOptions, run_demo
from rotorloc.sim.demo import PAPER_ROOM

pytestmark = pytest.mark.slow


def test_simulated_flight_is_localized_in_the_loop(tmp_path):
    rrd = tmp_path / "demo.rrd"
    opts = DemoOptions(
        duration_s=30.0,
        flight_script="move:1.8,3.1,1.2:2;hover:600",
        room=PAPER_ROOM,  # the loop's mechanics; the 3-D room's estimator is ≈ 1.5 s a window today
        audio="inprocess",
        view="save",
        rrd=str(rrd),
    )
    s = asyncio.run(run_demo(opts))
    assert s["estimates_published"] >= 3, s
    assert s["rms_error_xy_m"] < 0.15, s
    assert 0 < s["latency_fc_mean_s"] < 3.0, s  # stamped in FC time (TIMESYNC)
    assert s["fc_plan_state_at_end"] == "NOMINAL"  # the shutdown STOP reached the FC
    assert s["audio_gaps"] == 0
    from rerun.chunk import RrdReader

    paths = {c.entity_path for c in RrdReader(str(rrd)).stream()}
    assert {"/room/fix", "/room/truth", "/room/uncertainty", "/audio/waveform"} <= paths
