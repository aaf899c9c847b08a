"""The JACK server killed mid-flight: `rotorloc companion` as its own process,
reading a `jackd -d dummy` server through PortAudio's JACK host API, against the mock FC.
When the server dies with the plan running, the daemon itself stops the plan (before the
FC's watchdog), says why, keeps HEARTBEAT and TIMESYNC flowing while it retries the device
(its supervised recovery: the capture task reopens with back-off), and still exits 0 on
SIGTERM within the device calls' timeout, the rotors at nominal. (It used to hang at exit:
PortAudio's stream abort never returns once the server is gone, and sounddevice's atexit
`Pa_Terminate` waited on it; `companion.capture.PortAudioSource.abandon`.)

Skipped where jackd, PortAudio or JACK-Client is missing (`.ci/run` installs them)."""

from __future__ import annotations

import asyncio
import signal
import sys
import time

import numpy as np
import pytest
from rotorloc.sim.demo.jack_audio import JackWorldAudio, jack_unavailable

from tests._companion_harness import mock_fc, plan_state, record_stops, record_times, record_traffic, wait_until

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(jack_unavailable() is not None, reason=f"JACK path: {jack_unavailable()}"),
]

PERIOD_FRAMES = 1024
CHANNELS = 8
STALL_S = 0.5  # audio.stall_timeout_s: no audio this long → the device is lost
START_S = 120.0  # torch and the physics estimator load in 5–30 s (idle … load 13 on 2 cores)
DEVICE_CALL_S = 3.0  # audio.device_call_timeout_s (the default): a stuck stop/start is abandoned
CONFIG = f"""
[link]
url = "udpout://127.0.0.1:{{port}}"
link_timeout_s = 2.5
[audio]
host_api = "JACK"
block_frames = {PERIOD_FRAMES}
stall_timeout_s = {STALL_S}
device_call_timeout_s = {DEVICE_CALL_S}
[modulation]
retry_after_fault_s = 0.3
[sched]
nice = 0
[log]
level = "INFO"
"""


def _tones(host_s: float, n: int) -> np.ndarray:
    t = host_s + np.arange(n) / 48000.0
    return (0.1 * np.sin(2 * np.pi * 141.0 * t)[:, None] * np.ones(CHANNELS)).astype(np.float32)


def test_jack_server_killed_mid_flight_stops_the_plan_and_keeps_the_link(tmp_path):
    async def main() -> None:
        fc = mock_fc()
        await fc.start()
        jack = JackWorldAudio(_tones, CHANNELS, period_frames=PERIOD_FRAMES)
        jack.start()  # sets JACK_DEFAULT_SERVER: the companion inherits it
        cfg = tmp_path / "companion.toml"
        cfg.write_text(CONFIG.format(port=fc.port))
        cmd = [sys.executable, "-m", "rotorloc.companion.cli", "companion", "--config", str(cfg)]
        log_path = tmp_path / "companion.log"
        log_file = log_path.open("wb")  # a file, never a pipe nobody drains: the daemon must not block on its log
        proc = await asyncio.create_subprocess_exec(*cmd, stderr=log_file)
        try:
            await wait_until(lambda: plan_state(fc) == "ACTIVE", START_S, "the daemon to modulate on JACK")
            stops, traffic = record_stops(fc), record_traffic(fc)
            activations = record_times(fc, "_on_plan_activate")
            t_kill = time.monotonic()
            jack._jackd.kill()  # SIGKILL: no goodbye to its clients
            await wait_until(lambda: bool(stops), 15.0, "the daemon's STOP after the server died")
            await asyncio.sleep(3.0 + DEVICE_CALL_S)  # reopening against a dead server all along
            assert plan_state(fc) == "NOMINAL" and not activations, "modulated again without audio"
            assert fc.contract.watchdog_trips == 0, "the FC watchdog stopped the plan, not the daemon"
            # No audio for STALL_S is the loss; 2 s more for a loaded machine's scheduling.
            assert stops[0] - t_kill < STALL_S + 2.0, stops[0] - t_kill
            beats = [t for m, t in traffic if m == "HEARTBEAT" and t > stops[0]]
            syncs = [t for m, t in traffic if m == "TIMESYNC" and t > stops[0]]
            assert len(beats) >= 3 and max(np.diff(beats)) < 2.0, np.diff(beats)
            assert len(syncs) >= 5
            assert proc.returncode is None, "the daemon died with the sound server"
            t_term = time.monotonic()
            proc.send_signal(signal.SIGTERM)
            await asyncio.wait_for(proc.wait(), 2 * DEVICE_CALL_S + 10.0)
            took = time.monotonic() - t_term
        finally:
            if proc.returncode is None:
                proc.kill()
                await asyncio.wait_for(proc.wait(), 10.0)
            jack.stop()
            await fc.close()
            log_file.close()
        text = log_path.read_text(errors="replace")
        assert proc.returncode == 0, text[-3000:]
        assert took < 2 * DEVICE_CALL_S + 5.0, took  # a dead server's stream abort cannot hold the exit
        assert "audio lost: " in text, text[-3000:]  # the reason, at the default level
        assert plan_state(fc) == "NOMINAL"

    asyncio.run(main())
