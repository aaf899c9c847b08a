"""`rotorloc demo` through the real audio path: a JACK server with the dummy backend, the
companion as its own process reading it through PortAudio's JACK host API, its live view
in a process of its own. It localizes, the server keeps time, and the rotors end at
nominal. (On a machine loaded far beyond its two cores the world itself falls behind real
time; benchmarks/RESULTS.md has the numbers by load.)

Skipped where jackd, PortAudio or JACK-Client is missing (`.ci/run` installs them)."""

from __future__ import annotations

import asyncio
import os

import pytest
from rotorloc.companion.demo import JACK_MAX_LOAD_PER_CORE, DemoOptions, run_demo
from rotorloc.sim.demo import PAPER_ROOM
from rotorloc.sim.demo.jack_audio import jack_unavailable

_LOAD = os.getloadavg()[0] / (os.cpu_count() or 1)
pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(jack_unavailable() is not None, reason=f"JACK path: {jack_unavailable()}"),
    # Four processes that must keep real time: on a machine loaded past what `rotorloc
    # demo --audio auto` accepts for JACK, it published 0–5 estimates where it needs ≥ 1.
    pytest.mark.skipif(_LOAD > JACK_MAX_LOAD_PER_CORE, reason=f"load {_LOAD:.1f} per core: not real time"),
]


def test_demo_through_jack_and_portaudio_localizes(tmp_path):
    opts = DemoOptions(
        duration_s=30.0,
        flight_script="move:1.8,3.1,1.2:2;hover:600",
        room=PAPER_ROOM,  # the loop's mechanics (the 3-D room in the loop: test_demo_loop)
        world="nominal",  # the model world (calibrated first: test_demo_field)
        audio="jack",
        view="save",
        rrd=str(tmp_path / "demo.rrd"),
    )
    # a hang (seen once, 09:34 UTC, fresh clone, jackd alive and idle) must fail the test, not stall CI
    s = asyncio.run(asyncio.wait_for(run_demo(opts), timeout=240))
    assert s["audio_path"].startswith("jack-dummy+portaudio"), s
    assert s["companion_exit_code"] == 0, s
    assert s["fc_plan_state_at_end"] == "NOMINAL", s  # the SIGTERM stop reached the FC
    assert s["estimates_published"] >= 1, str(s)
    assert s["rms_error_xy_m"] < 0.15, str(s)
    assert s["jack_xruns"] <= 2, str(s)
    from rerun.chunk import RrdReader

    reader = RrdReader(opts.rrd)
    assert len(reader.recordings()) == 1, reader.recordings()  # the truth merged into the companion's recording
    paths = {c.entity_path for c in reader.stream()}
    assert {"/room/fix", "/audio/waveform", "/room/truth"} <= paths  # the companion's view + the world's truth
