"""The PortAudio reader process the JACK probes start: the companion's capture path
(`PortAudioSource` on the JACK host API into an `AudioRing`), then the probe's own `body`."""

import textwrap


def portaudio_reader(root: str, period: int, ring_seconds: float, body: str) -> str:
    """Python source for `python -c`: `ring` and `src` started, then `body` (dedented), which stops `src`."""
    head = textwrap.dedent(f"""
        import time, json, sys
        import numpy as np
        sys.path.insert(0, {root!r})
        from rotorloc.companion.capture import PortAudioSource
        from rotorloc.companion.config import AudioConfig
        from rotorloc.companion.ring import AudioRing
        ring = AudioRing(8, 48000, int({ring_seconds} * 48000), 64)
        src = PortAudioSource(AudioConfig(host_api="JACK", block_frames={period}))
        src.start(ring)
        t0 = time.monotonic()
    """)
    return head + textwrap.dedent(body)
