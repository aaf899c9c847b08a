"""Microphone capture: PortAudio (sounddevice) or an in-process source, into an AudioRing.

Both sources have one interface — `start(ring)`, `stop()`, `name` — so the daemon does not
know which one runs. PortAudio calls `_callback` on its own thread: the block is copied
into the ring with its ADC time mapped to the host monotonic clock (PortAudio's stream
clock is CLOCK_MONOTONIC for ALSA but stream-relative for JACK, so the offset between the
two is tracked as the median of `monotonic() − currentTime` over recent callbacks).
`capture_task` supervises: no audio for `stall_timeout_s` → the device is lost: the ring
gets a gap, `on_lost` runs (the daemon stops the modulation), and the stream is reopened
with back-off until audio flows again (`on_back`, also called when audio first flows).

Nothing that can block runs on the event loop (a stalled source froze the
heartbeats, TIMESYNC and the commander there): `source.start` (device search, stream
open) and `source.stop` (stream abort, a thread join) run in a daemon thread each,
bounded by `audio.device_call_timeout_s`. A call that does not return is abandoned as
failed (a thread cannot be killed; a daemon thread does not hold up the exit); no new call
is made while one is still stuck, so a hung driver costs one thread, never more, and the
loop keeps sending STOP and HEARTBEAT. PortAudio with a call stuck in it is not terminated at
exit (`PortAudioSource.abandon`: its atexit `Pa_Terminate` would hang the exit).
"""

from __future__ import annotations

import asyncio
import atexit
import contextlib
import logging
import os
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np
from rotorloc.companion.cleanup import logged_failure
from rotorloc.companion.config import AudioConfig
from rotorloc.companion.ring import AudioRing

log = logging.getLogger("rotorloc.capture")
WARMUP_CALLBACKS = 32
REANCHOR_BLOCKS = 3


class AudioSource(Protocol):
    name: str

    def start(self, ring: AudioRing) -> None: ...

    def stop(self) -> None: ...


def import_sounddevice(alsa_config: str | None = None) -> Any:
    """sounddevice, with ALSA_CONFIG_PATH set first (it is read when PortAudio loads)."""
    if alsa_config:
        os.environ["ALSA_CONFIG_PATH"] = f"/usr/share/alsa/alsa.conf:{alsa_config}"
    try:
        import sounddevice as sd
    except OSError as exc:  # the wheel needs the system PortAudio (Debian libportaudio2)
        raise RuntimeError(f"PortAudio not available ({exc}); apt-get install libportaudio2") from None
    return sd


def find_device(sd: Any, device: str | int | None, host_api: str | None, channels: int) -> int | None:
    """Index of the input device matching name substring / index and host API."""
    if isinstance(device, int):
        return device
    apis = sd.query_hostapis()
    candidates = []
    for i, d in enumerate(sd.query_devices()):
        api = apis[d["hostapi"]]["name"]
        if host_api and host_api.lower() not in api.lower():
            continue
        if device and device.lower() not in d["name"].lower():
            continue
        if d["max_input_channels"] >= channels:
            candidates.append(i)
    if not candidates:
        if device is None and host_api is None:
            return None
        names = [
            f"{d['name']} ({apis[d['hostapi']]['name']}, {d['max_input_channels']} in)" for d in sd.query_devices()
        ]
        raise RuntimeError(
            f"audio.device {device!r} (host API {host_api!r}) with ≥ {channels} input channels "
            f"not found; devices: {'; '.join(names)}"
        )
    return candidates[0]


class PortAudioSource:
    """sounddevice.InputStream in callback mode (blocking reads are broken on JACK)."""

    def __init__(self, cfg: AudioConfig):
        self.cfg = cfg
        self.name = "portaudio"
        self._stream: Any = None
        self._map = np.asarray(cfg.channel_map)
        self._offsets: deque[float] = deque(maxlen=64)
        self._bases: deque[float] = deque(maxlen=64)
        self._frames = 0
        self.callbacks = 0
        self.dropouts = 0
        self.reanchors = 0
        self._off_median = 0

    def start(self, ring: AudioRing) -> None:
        sd = import_sounddevice(self.cfg.alsa_config)
        n_ch = int(self._map.max()) + 1
        dev = find_device(sd, self.cfg.device, self.cfg.host_api, n_ch)
        self._ring = ring
        self._offsets.clear()
        self._bases.clear()
        self._off_median = 0
        self._frames = 0
        self.callbacks = 0
        self._stream = sd.InputStream(
            device=dev,
            channels=n_ch,
            samplerate=self.cfg.rate_hz,
            blocksize=self.cfg.block_frames,
            dtype="float32",
            callback=self._callback,
        )
        self._stream.start()
        info = sd.query_devices(self._stream.device)
        self.name = f"portaudio:{info['name']}"

    def _callback(self, indata: np.ndarray, frames: int, t: Any, status: Any) -> None:
        now = time.monotonic()
        self.callbacks += 1
        # Host time of the stream's frame 0. PortAudio's ADC times jitter by ~3 ms on JACK's
        # dummy backend (the cycle start is when the server woke), while the frames
        # themselves are contiguous; so the stamp is base + frames/rate with the base the
        # median of recent (ADC time − frames/rate). Frames really lost move the base for
        # good, the median follows within a few blocks and the ring sees the jump as a gap.
        adc = t.inputBufferAdcTime if t.inputBufferAdcTime > 0 else t.currentTime - frames / self.cfg.rate_hz
        # PortAudio clock → host clock. Not `now − t.currentTime`: `now` is read after the
        # interpreter lock was taken, which on a loaded machine is ~0.5 ms after PortAudio
        # read its clock (every stamp late by that, measured on JACK); the stream clock read
        # between two host clock readings is bracketed to a few µs.
        offset = self._clock_offset()
        if offset is not None:
            self._offsets.append(offset)
        elif not self._offsets:  # nothing better yet (the block is marked as settling)
            self._offsets.append(now - t.currentTime)
        b = adc - self._frames / self.cfg.rate_hz
        self._bases.append(b)
        # A real jump (frames lost, or the server's clock re-anchored after an xrun) moves
        # every later base: after REANCHOR_BLOCKS consecutive blocks off the median by more
        # than the gap tolerance, the median restarts from them (at once, not after half
        # the deque: the blocks in between would be stamped with the old base).
        off = abs(b - float(np.median(self._bases))) * self.cfg.rate_hz > self.cfg.gap_tolerance_frames
        self._off_median = self._off_median + 1 if off else 0
        if self._off_median >= REANCHOR_BLOCKS:
            recent = list(self._bases)[-REANCHOR_BLOCKS:]
            self._bases.clear()
            self._bases.extend(recent)
            self._off_median = 0
            self.reanchors += 1
        base = float(np.median(self._offsets)) + float(np.median(self._bases))
        stamp = base + self._frames / self.cfg.rate_hz
        self._frames += frames
        # Overflow: frames were lost; underflow: PortAudio filled the block with silence.
        dropout = bool(status.input_overflow or status.input_underflow)
        self.dropouts += int(dropout)
        # Blocks stamped while the medians settle are marked, not used.
        warm = self.callbacks <= WARMUP_CALLBACKS
        self._ring.write(indata[:, self._map], stamp, dropout, now, settling=warm)

    def _clock_offset(self) -> float | None:
        """host monotonic − PortAudio stream time, from a reading bracketed by two host
        clock readings (None when the bracket is wider than 100 µs: preempted)."""
        stream = self._stream
        if stream is None:
            return None
        a = time.monotonic()
        st = stream.time
        b = time.monotonic()
        return 0.5 * (a + b) - st if b - a < 1e-4 and st > 0 else None

    def abandon(self) -> None:
        """A call into PortAudio did not return (`_DeviceCalls`): a JACK server killed under
        the stream leaves `abort()` blocked for good, and sounddevice's atexit handler would
        then block the process's exit in `Pa_Terminate` (measured:
        tests/test_companion_jack_killed.py). The kernel releases the device when the process
        ends; PortAudio is not asked to."""
        sd = sys.modules.get("sounddevice")
        handler = getattr(sd, "_exit_handler", None)  # sounddevice.py: `_atexit.register(_exit_handler)`
        if handler is not None:
            atexit.unregister(handler)
            log.warning("PortAudio will not be terminated at exit: a device call is stuck in it")

    def stop(self) -> None:
        stream, self._stream = self._stream, None
        if stream is not None:
            with logged_failure(log, "aborting the audio stream"):
                stream.abort()
            with logged_failure(log, "closing the audio stream"):
                stream.close()


class InProcessSource:
    """A paced thread calling `render(host_time_s, n) -> (n, channels)`: the last-resort
    simulated device, same interface as PortAudioSource. An exception in `render` ends
    the thread (the device is gone), as a real device disappearing ends its callbacks."""

    def __init__(
        self,
        render: Callable[[float, int], np.ndarray],
        rate_hz: float,
        block_frames: int,
        channel_map: list[int] | None = None,
    ):
        self.render = render
        self.rate_hz = rate_hz
        self.block_frames = block_frames
        self.channel_map = None if channel_map is None else np.asarray(channel_map)
        self.name = "inprocess"
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self, ring: AudioRing) -> None:
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, args=(ring,), name="inprocess-audio", daemon=True)
        self._thread.start()

    def _run(self, ring: AudioRing) -> None:
        dt = self.block_frames / self.rate_hz
        t_block = time.monotonic()
        while not self._stop.is_set():
            wait = t_block + dt - time.monotonic()  # a block is delivered once fully captured
            if wait > 0 and self._stop.wait(wait):
                return
            try:
                block = np.asarray(self.render(t_block, self.block_frames), dtype=np.float32)
            except Exception as exc:
                log.warning("in-process audio source failed: %s", exc)
                return
            if self.channel_map is not None:
                block = block[:, self.channel_map]
            ring.write(block, t_block, False, time.monotonic())
            t_block += dt

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None


class OpenFailures:
    """An audio device that cannot be opened is logged once, then every REPEAT_S with the
    count (the reopen loop retries every reopen_backoff_s: 0.5 s would flood the journal)."""

    REPEAT_S = 60.0

    def __init__(self) -> None:
        self.count = 0
        self.first_s = self.last_log_s = 0.0

    def log(self, exc: Exception) -> None:
        now = time.monotonic()
        self.count += 1
        if self.count == 1:
            self.first_s = self.last_log_s = now
            log.warning("audio open failed: %s (retrying; repeated every %.0f s while it fails)", exc, self.REPEAT_S)
        elif now - self.last_log_s >= self.REPEAT_S:
            self.last_log_s = now
            log.warning("audio open still failing: %d attempts in %.0f s: %s", self.count, now - self.first_s, exc)

    def opened(self) -> None:
        if self.count:
            log.info("audio device opened after %d failed attempts", self.count)
        self.count = 0


class DeviceCallHung(RuntimeError):
    """An audio device call did not return in time (it is left running in its thread)."""


def _in_daemon_thread(fn: Callable[[], Any]) -> asyncio.Future:
    """`fn()` in a daemon thread (a pool's threads are joined at exit: one stuck in a driver
    would keep the process from ever exiting), its outcome delivered to the loop."""
    loop = asyncio.get_running_loop()
    fut = loop.create_future()

    def settle(ok: bool, value: Any) -> None:
        if not fut.done():
            fut.set_result(value) if ok else fut.set_exception(value)

    def target() -> None:
        try:
            ok, value = True, fn()
        except Exception as exc:
            ok, value = False, exc
        with contextlib.suppress(RuntimeError):  # the loop is gone: nobody waits any more
            loop.call_soon_threadsafe(settle, ok, value)

    threading.Thread(target=target, name="audio-device", daemon=True).start()
    return fut


class _DeviceCalls:
    """Device calls off the event loop: a timeout each, none while one is stuck."""

    def __init__(self, timeout_s: float, on_hung: Callable[[], None] | None = None):
        self.timeout_s = timeout_s
        self.on_hung = on_hung  # the source's `abandon`, where it has one
        self._stuck: tuple[str, asyncio.Future] | None = None

    async def call(self, what: str, fn: Callable[[], Any]) -> None:
        if self._stuck is not None:
            name, fut = self._stuck
            if not fut.done():
                raise DeviceCallHung(f"audio device {name}() still has not returned")
            self._stuck = None
        fut = _in_daemon_thread(fn)
        try:
            await asyncio.wait_for(asyncio.shield(fut), self.timeout_s)
        except TimeoutError:
            self._stuck = (what, fut)
            fut.add_done_callback(_log_late_result)
            if self.on_hung is not None:
                self.on_hung()
            raise DeviceCallHung(f"audio device {what}() did not return within {self.timeout_s} s") from None


def _log_late_result(fut: asyncio.Future) -> None:
    if not fut.cancelled() and fut.exception() is not None:
        log.warning("a hung audio device call ended with %r", fut.exception())


async def capture_task(
    source: AudioSource,
    ring: AudioRing,
    cfg: AudioConfig,
    on_lost: Callable[[str], Any],
    on_back: Callable[[], Any],
) -> None:
    """Run the source; reopen it when audio stops. Cancel to stop (the source is closed)."""
    flowing: bool | None = None  # None: not yet known
    failed = OpenFailures()
    calls = _DeviceCalls(cfg.device_call_timeout_s, getattr(source, "abandon", None))

    async def stop_source() -> None:
        try:
            await calls.call("stop", source.stop)
        except Exception as exc:
            log.warning("audio close failed: %s", exc)

    try:
        while True:
            try:
                await calls.call("start", lambda: source.start(ring))
            except Exception as exc:  # PortAudioError, device missing, a hung driver
                if flowing is not False:
                    flowing = False
                    await _maybe_await(on_lost(f"audio device unavailable: {exc}"))
                failed.log(exc)
                await asyncio.sleep(cfg.reopen_backoff_s)
                continue
            failed.opened()
            opened = time.monotonic()
            while True:
                await asyncio.sleep(min(0.1, cfg.stall_timeout_s / 4))
                last = ring.stats.last_write_host_s
                ref = opened if not np.isfinite(last) or last < opened else last
                stalled = time.monotonic() - ref > cfg.stall_timeout_s
                if not stalled and flowing is not True and np.isfinite(last) and last >= opened:
                    flowing = True
                    await _maybe_await(on_back())
                if stalled:
                    break
            if flowing is not False:  # the fault first: the STOP must not wait for the device
                flowing = False
                await _maybe_await(on_lost(f"no audio for {cfg.stall_timeout_s} s"))
            await stop_source()
            ring.mark_gap()
            await asyncio.sleep(cfg.reopen_backoff_s)
    finally:
        await stop_source()


async def _maybe_await(x: Any) -> None:
    if asyncio.iscoroutine(x):
        await x
