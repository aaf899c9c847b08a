"""`rotorloc companion` as a process: SIGTERM during modulation (the STOP reaches the mock
before the process exits, exit code 0) and a corrupt checkpoint (clear error, non-zero)."""

from __future__ import annotations

import asyncio
import ctypes.util
import signal
import sys
import time

import numpy as np
import pytest

from tests._companion_harness import mock_fc, plan_state, record_stops, wait_until

CONFIG = """
[link]
url = "udpout://127.0.0.1:{port}"
[audio]
device = "cap8"
alsa_config = "{asoundrc}"
gap_tolerance_frames = 1000000000  # the file plugin is not paced (test_capture_alsa.py)
[modulation]
retry_after_fault_s = 0.3
[localizer]
estimator = "{estimator}"
{checkpoint}
[log]
level = "INFO"
"""


def _write_audio(tmp_path) -> str:
    raw = tmp_path / "in.raw"
    (0.01 * np.random.default_rng(0).standard_normal((48000 * 4, 8))).astype("<f4").tofile(raw)
    rc = tmp_path / "asoundrc"
    rc.write_text(
        f'pcm.f {{ type file slave.pcm "n" file "/dev/null" infile "{raw}" format "raw" }}\n'
        "pcm.n { type null }\n"
        'pcm.cap8 { type plug slave { pcm "f" format FLOAT_LE rate 48000 channels 8 } }\n'
    )
    return str(rc)


def _companion_cmd(cfg_path) -> list[str]:
    return [sys.executable, "-m", "rotorloc.companion.cli", "companion", "--config", str(cfg_path)]


@pytest.mark.skipif(ctypes.util.find_library("portaudio") is None, reason="needs libportaudio2")
def test_sigterm_during_modulation_stops_the_plan_before_exit(tmp_path):
    async def main():
        fc = mock_fc()
        await fc.start()
        stops = record_stops(fc)
        cfg = tmp_path / "companion.toml"
        cfg.write_text(CONFIG.format(port=fc.port, asoundrc=_write_audio(tmp_path), estimator="physics", checkpoint=""))
        proc = await asyncio.create_subprocess_exec(*_companion_cmd(cfg), stderr=asyncio.subprocess.PIPE)
        try:
            await wait_until(lambda: plan_state(fc) == "ACTIVE", 30.0, "the daemon to modulate")
            proc.send_signal(signal.SIGTERM)
            _, err = await asyncio.wait_for(proc.communicate(), 15.0)
            exited = time.monotonic()
        finally:
            if proc.returncode is None:
                proc.kill()
                await proc.wait()
            await fc.close()
        assert proc.returncode == 0, err.decode()[-2000:]
        assert stops and stops[-1] < exited  # the STOP arrived before the process ended
        assert plan_state(fc) == "NOMINAL"
        assert b"companion stopped" in err

    asyncio.run(main())


def test_corrupt_checkpoint_is_a_clear_error_and_a_non_zero_exit(tmp_path):
    ckpt = tmp_path / "ckpt"
    ckpt.mkdir()
    (ckpt / "checkpoint.json").write_text('{"format": "rotorloc.neural.checkpoint/1", "sha256": "0"}')
    (ckpt / "checkpoint.safetensors").write_bytes(b"\x00garbage" * 100)
    cfg = tmp_path / "companion.toml"
    cfg.write_text(
        CONFIG.format(port=9, asoundrc="/nonexistent", estimator="neural", checkpoint=f'checkpoint = "{ckpt}"')
    )
    import subprocess

    proc = subprocess.run(_companion_cmd(cfg), capture_output=True, text=True, timeout=60)
    assert proc.returncode == 3
    assert "localizer.estimator 'neural'" in proc.stderr and "failed to load" in proc.stderr
    assert "Traceback" not in proc.stderr
