"""Capture through real PortAudio, from the ALSA `file` plugin (ECOSYSTEM.md): bit-exact
samples, the configured channel order, no dropped frames, and a broken stream seen as a gap.

Runs in a subprocess: ALSA_CONFIG_PATH must be set before PortAudio is loaded.
"""

from __future__ import annotations

import ctypes.util
import json
import subprocess
import sys
import textwrap

import numpy as np
import pytest

pytestmark = pytest.mark.skipif(ctypes.util.find_library("portaudio") is None, reason="needs Debian libportaudio2")

CHANNELS = 8
FRAMES = 96000
CHANNEL_MAP = [3, 1, 2, 0, 7, 6, 5, 4]

SCRIPT = textwrap.dedent("""
    import json, sys, time
    import numpy as np
    from rotorloc.companion.capture import WARMUP_CALLBACKS, PortAudioSource
    from rotorloc.companion.config import AudioConfig
    from rotorloc.companion.ring import AudioRing
    args = json.loads(sys.argv[1])
    cfg = AudioConfig(device="cap8", channel_map=args["map"], alsa_config=args["asoundrc"],
                      block_frames=1024)
    # The file plugin is not paced: its timestamps are not real time, so the timestamp
    # jump check is off here; the reopened stream's gap is the one under test.
    ring = AudioRing(8, 48000, 60 * 48000, gap_tolerance_frames=10**9)
    src = PortAudioSource(cfg)
    src.start(ring)
    deadline = time.monotonic() + 10
    while ring.end_frame < args["frames"] and time.monotonic() < deadline:
        time.sleep(0.01)
    src.stop()
    data, _ = ring.read(0, args["frames"])
    warm = WARMUP_CALLBACKS * 1024  # stamped while the clock medians settle: flagged
    gap = ring.read(warm, args["frames"] - warm)[1]
    first = ring.end_frame
    ring.mark_gap()  # the stream is opened again: a discontinuity
    src.start(ring)
    while ring.end_frame < first + 4096 and time.monotonic() < deadline:
        time.sleep(0.01)
    src.stop()
    np.save(args["out"], data)
    across = ring.read(first - 1024, 2048)
    print(json.dumps({"gap_in_first": bool(gap), "gap_across": bool(across[1]),
                      "overflows": ring.stats.overflows, "dropouts": src.dropouts,
                      "name": src.name}))
""")


def test_alsa_file_capture_is_bit_exact_in_channel_order_with_gaps_seen(tmp_path):
    frames = np.arange(FRAMES)[:, None]
    signal = ((frames % 4096) / 4096.0 + np.arange(CHANNELS)[None, :]).astype("<f4")  # exact
    raw = tmp_path / "in.raw"
    signal.tofile(raw)
    asoundrc = tmp_path / "asoundrc"
    asoundrc.write_text(
        f'pcm.f {{ type file slave.pcm "n" file "/dev/null" infile "{raw}" format "raw" }}\n'
        "pcm.n { type null }\n"
        'pcm.cap8 { type plug slave { pcm "f" format FLOAT_LE rate 48000 channels 8 } }\n'
    )
    out = tmp_path / "captured.npy"
    args = {"map": CHANNEL_MAP, "asoundrc": str(asoundrc), "frames": FRAMES - 4096, "out": str(out)}
    proc = subprocess.run([sys.executable, "-c", SCRIPT, json.dumps(args)], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr[-2000:]
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    got = np.load(out)
    assert got.shape == (FRAMES - 4096, CHANNELS)
    assert np.array_equal(got, signal[: FRAMES - 4096, CHANNEL_MAP])  # bit-exact, mic m ← map[m]
    assert not report["gap_in_first"] and report["dropouts"] == 0  # no dropped frames
    assert report["gap_across"]  # the reopened stream is a gap, never spliced silently
