"""End to end: the simulated flight with the companion in the loop localizes, publishes in
FC time, leaves the rotors at nominal, and records the live view (read back from the .rrd).

The physics estimator's own evaluation (reports/eval/reference.md: slow_sine, 25 dB, single
window 0.74 cm) is on ideal windows; in the loop the error budget adds the audio-to-telemetry
alignment, the yaw during a window and the plan's hover-rate correction, so the bound here
is 15 cm (`rotorloc demo` measures ≈ 4 cm).
"""

from __future__ import annotations

import asyncio
import os

import pytest
from rotorloc.companion.demo import DemoOptions, run_demo
from rotorloc.sim.demo import PAPER_ROOM, ROOM_3D

pytestmark = pytest.mark.slow
_LOAD = os.getloadavg()[0] / (os.cpu_count() or 1)
# The 3-D estimator's worker runs below the demo's own process; at load 6–12 per core (other jobs)
# it got 4–5 % of a core and one full search took 40–50 s (benchmarks/RESULTS.md): not real time.
MAX_LOAD_PER_CORE_3D = 2.5


def test_simulated_flight_is_localized_in_the_loop(tmp_path):
    rrd = tmp_path / "demo.rrd"
    opts = DemoOptions(
        duration_s=22.0,
        flight_script="move:1.8,3.1,1.2:2;hover:600",
        room=PAPER_ROOM,  # the loop's mechanics (the 3-D room: the test below)
        world="nominal",  # the model world (calibrated first: test_demo_field)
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


@pytest.mark.skipif(_LOAD > MAX_LOAD_PER_CORE_3D, reason=f"load {_LOAD:.1f} per core: not real time")
def test_the_3d_demo_publishes_its_height(tmp_path):
    """The default room: floor and ceiling, the drone at 1.2 m, the mock FC's barometric height
    0.2 m high (sim.mock_fc.baro); the full search looks around it and tracking holds the height
    the audio gives. Bound on z: the single-window search at 1.2 m with a ±0.3 m prior is 3.5 cm
    RMS at 20 dB (benchmarks/height_prior_search.py); the failure this guards against, tracking
    the ceiling's twin basin, was 51 cm."""
    opts = DemoOptions(
        duration_s=22.0,
        flight_script="move:1.8,3.1,1.2:2;hover:600",
        room=ROOM_3D,
        world="nominal",
        audio="inprocess",
        view="none",
        record=None,
    )
    s = asyncio.run(run_demo(opts))
    assert s["room"] == ROOM_3D
    assert s["estimates_published"] >= 3, s
    assert s["rms_error_xy_m"] < 0.15, s
    assert s["rms_error_z_m"] < 0.10, s
