"""The simulated microphones as a sound card: a JACK server with the dummy backend, and a
JACK client that plays the world's microphone signals into PortAudio's input ports.

`jackd -d dummy` paces the graph like a real interface (ECOSYSTEM.md); the companion
opens it through PortAudio's JACK host API like any device. Frame f of the graph is
captured at host time t₀ + f/rate (t₀ tracked from JACK's frame clock against the host's
monotonic clock), so a producer thread renders the world at exactly that time, a fixed
lead ahead, and the process callback only copies. Ports of any new capturing client
(PortAudio's, also after the companion reopens its device) are connected to the world's
outputs by a watcher thread. PortAudio must be terminated before the server stops
(`stop` takes care of the order only for the server it started; see ECOSYSTEM.md).

What made it hold on the loaded 2-core VM (each measured, benchmarks/RESULTS.md):
- a server of our own: the name carries this process id (a server left by a crashed run
  once took every later run's clients, under its own settings);
- the producer follows the graph's own cycle frame, not only JACK's estimated frame
  clock (after an xrun that estimate ran 30 s ahead and the producer rendered frames that
  were never played: silence for the rest of the run); its rendered span restarts at the
  graph's cycle when the graph jumped past it, or when it lies further ahead than any lead
  (its first frame comes from that estimate before the first cycle: once, every cycle of
  a CI run played silence);
- the world's frame → host mapping is read where PortAudio reads it (at a cycle's start)
  and shifted by the point in the cycle where our callback hands over, since PortAudio
  stamps a buffer from the frame clock when *its* callback starts (−0.5 ms → −0.07 ms);
- blocks the forward model renders in ≈ 10–30 ms (sim.demo.world's time table), so
  the producer keeps its lead;
- `-R` (SCHED_FIFO) where this process may use it, `--no-realtime` otherwise; sync mode
  (`-S`): the driver waits for both clients every cycle. xruns, silence played and
  render times are counted and reported.
"""

from __future__ import annotations

import ctypes.util
import logging
import os
import shutil
import subprocess
import threading
import time
from collections import deque
from collections.abc import Callable

import numpy as np

log = logging.getLogger(__name__)

SERVER_NAME = "rotorloc-demo"  # + this process id: never a stale server of an earlier run
# Render this far ahead of the graph: a few chunks plus their render time, and less than
# the commander's plan start lead (0.3 s) plus the one period the localizer skips.
LEAD_S = 0.4
# Frames per rendered block. Each block holds the rotors' phase constant at its middle, so
# the plan's hover-rate correction (−0.07 rad/s on slow_sine) is a phase error of up to
# half a block: 16384-frame blocks (cheaper per frame) left nearly every window failing
# the estimator, 4096 matched the in-process path (benchmarks/RESULTS.md).
CHUNK = 4096
OFFSETS_KEPT = 64  # clock readings in the median of frame 0's host time


def jack_unavailable() -> str | None:
    """None when the JACK path can run here, else why not."""
    if shutil.which("jackd") is None:
        return "jackd not installed (Debian jackd2)"
    if ctypes.util.find_library("portaudio") is None:
        return "PortAudio not installed (Debian libportaudio2)"
    try:
        import jack  # noqa: F401
    except (ImportError, OSError) as exc:
        return f"JACK-Client not usable: {exc}"
    return None


def realtime_permitted() -> bool:
    """Whether this process may use SCHED_FIFO (tried on a throwaway thread)."""
    ok: list[bool] = []

    def probe() -> None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))  # this thread only
            ok.append(True)
        except (OSError, AttributeError):
            ok.append(False)

    t = threading.Thread(target=probe)
    t.start()
    t.join()
    return ok[0]


class JackWorldAudio:
    def __init__(
        self,
        render_host: Callable[[float, int], np.ndarray],
        channels: int,
        rate_hz: int = 48000,
        period_frames: int = 1024,
        server: str | None = None,
        realtime: bool | None = None,
    ):
        self.render_host = render_host
        self.channels = channels
        self.rate_hz = rate_hz
        self.period_frames = period_frames
        self.server = server or f"{SERVER_NAME}-{os.getpid()}"
        self.realtime = realtime_permitted() if realtime is None else realtime
        self.underruns = 0  # cycles played as silence (the producer was behind)
        self.xruns = 0  # reported by the server
        self.skips = 0  # rendered span restarted at the graph (it jumped past it, or it lay far ahead)
        self.render_s: deque[float] = deque(maxlen=1024)  # wall time per rendered chunk
        self._cycle_frame: int | None = None  # first frame of the last cycle played
        self._handoff: deque[int] = deque(maxlen=64)  # frames into the cycle when we return
        self._buf = np.zeros((4 * rate_hz, channels), dtype=np.float32)
        self._valid_from = 0
        self._valid_to = 0  # frames [valid_from, valid_to) are rendered
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._jackd: subprocess.Popen | None = None
        self._env_server: str | None = None
        self.client = None
        self._offsets: deque[float] = deque(maxlen=OFFSETS_KEPT)  # host time of frame 0, recent readings
        self._t0 = 0.0

    def start(self, timeout_s: float = 10.0) -> None:
        import jack

        self._env_server = os.environ.get("JACK_DEFAULT_SERVER")
        os.environ["JACK_DEFAULT_SERVER"] = self.server  # PortAudio connects here too (until stop)
        self._jackd = subprocess.Popen(
            [
                "jackd",
                "-n",
                self.server,
                "-R" if self.realtime else "--no-realtime",
                "-S",
                "-t",
                "5000",
                "-d",
                "dummy",
                "-r",
                str(self.rate_hz),
                "-p",
                str(self.period_frames),
                "-C",
                str(self.channels),
                "-P",
                str(self.channels),
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        # libjack prints every refused connection while the server starts: to the debug log
        jack.set_error_function(lambda msg: log.debug("libjack: %s", msg))
        jack.set_info_function(lambda msg: log.debug("libjack: %s", msg))
        deadline = time.monotonic() + timeout_s
        while True:
            if self._jackd.poll() is not None or time.monotonic() > deadline:
                self.stop()
                raise RuntimeError(f"jackd (dummy backend, server {self.server!r}) did not start")
            try:
                self.client = jack.Client("rotorloc-world", no_start_server=True, servername=self.server)
                break
            except jack.JackOpenError:
                time.sleep(0.1)
        jack.set_error_function(lambda msg: log.warning("libjack: %s", msg))  # connected: errors count again
        self.outports = [self.client.outports.register(f"mic_{m}") for m in range(self.channels)]
        self.client.set_process_callback(self._process)
        self.client.set_xrun_callback(self._xrun)
        for _ in range(16):
            self._sync_clock()
        start = self.client.frame_time + int(LEAD_S * self.rate_hz)
        self._valid_from = self._valid_to = start
        self._render_until(start + CHUNK)
        self.client.activate()
        for target in (self._producer, self._watcher):
            t = threading.Thread(target=target, daemon=True, name=f"jack-{target.__name__}")
            t.start()
            self._threads.append(t)

    def _sync_clock(self, in_cycle: bool = False) -> None:
        """Host time of frame 0: JACK's frame clock against time.monotonic (the wrapper has
        no jack_frames_to_time). Read where PortAudio reads it — at the start of a cycle,
        in the process callback — so that whatever bias JACK's clock estimate has there is
        the companion's too (read from another thread the two disagreed by ≈ 0.4 ms); the
        median of recent readings rejects preempted ones."""
        reading = time.monotonic() - self.client.frame_time / self.rate_hz
        if in_cycle and self._cycle_frame is None:
            # From now on, readings at cycle starts only. One assignment, never clear() then
            # append(): the producer reading the median in between took that of nothing (NaN),
            # rendered at a NaN time and died on it.
            self._offsets = deque([reading], maxlen=OFFSETS_KEPT)
        else:
            self._offsets.append(reading)
        if not in_cycle:
            self._update_t0()

    def _update_t0(self) -> None:
        offsets = list(self._offsets)  # one copy: the process callback appends from JACK's thread
        if offsets:
            self._t0 = float(np.median(offsets))

    def _host_time(self, frame: int) -> float:
        """Host capture time of a frame as the companion will stamp it. As with a real
        interface, the buffer a cycle delivers was recorded during the period before it;
        PortAudio's JACK host API stamps it inputBufferAdcTime = (frame clock when *its*
        callback starts) − period, and its callback starts when ours returns (sync mode,
        our ports feed it) — so the stamp is later than the cycle start by the median
        hand-off point measured in our callback (≈ 0.3 ms under load; left out, every
        window was misaligned by that)."""
        handoff = float(np.median(self._handoff)) if self._handoff else 0.0
        return self._t0 + (frame - self.period_frames + handoff) / self.rate_hz

    def _render_until(self, frame: int) -> None:
        while self._valid_to < frame and not self._stop.is_set():
            f0 = self._valid_to
            host = self._host_time(f0)
            t_r = time.perf_counter()
            block = np.asarray(self.render_host(host, CHUNK), dtype=np.float32)  # (n, M)
            self.render_s.append(time.perf_counter() - t_r)
            idx = (f0 + np.arange(CHUNK)) % len(self._buf)
            with self._lock:
                self._buf[idx] = block
                self._valid_to = f0 + CHUNK
                self._valid_from = max(self._valid_from, self._valid_to - len(self._buf) + CHUNK)

    def _producer(self) -> None:
        lead = int(LEAD_S * self.rate_hz)
        while not self._stop.is_set():
            if self._cycle_frame is not None:
                self._update_t0()
            now = self.client.frame_time
            cycle = self._cycle_frame
            if cycle is not None:
                now = min(now, cycle + 2 * self.period_frames)  # the estimate can run away
                self._follow_graph(cycle)
            self._render_until(now + lead)
            self._stop.wait(0.01)

    def _follow_graph(self, cycle: int) -> None:
        """Restart the rendered span at the graph's next cycle when it no longer lies where the
        graph plays: the graph jumped past it, or it lies further ahead than the producer ever
        renders (its first frame came from JACK's frame-clock estimate before the first cycle,
        and that estimate can be seconds off: once every cycle of a CI run played silence)."""
        ahead = self._valid_from - cycle
        if cycle >= self._valid_to or ahead > int(LEAD_S * self.rate_hz) + 2 * self.period_frames:
            with self._lock:
                self._valid_from = self._valid_to = cycle + self.period_frames
            self.skips += 1

    def _xrun(self, delay_usecs: float) -> None:
        self.xruns += 1

    def _process(self, frames: int) -> None:
        f0 = self.client.last_frame_time
        self._sync_clock(in_cycle=True)
        self._cycle_frame = f0
        with self._lock:
            ok = self._valid_from <= f0 and f0 + frames <= self._valid_to
            if ok:
                data = self._buf[(f0 + np.arange(frames)) % len(self._buf)]
        if not ok:
            self.underruns += 1
            for p in self.outports:
                p.get_array()[:] = 0.0
            self._handoff.append(self.client.frames_since_cycle_start)
            return
        for m, p in enumerate(self.outports):
            p.get_array()[:] = data[:, m]
        self._handoff.append(self.client.frames_since_cycle_start)

    def _watcher(self) -> None:
        ours = {p.name for p in self.outports}
        while not self._stop.is_set():
            try:
                inputs = [
                    p
                    for p in self.client.get_ports(is_audio=True, is_input=True)
                    if not p.name.startswith(("system:", "rotorloc-world:"))
                ]
                by_client: dict[str, list] = {}
                for p in inputs:
                    by_client.setdefault(p.name.split(":")[0], []).append(p)
                for ports in by_client.values():
                    for m, port in enumerate(sorted(ports, key=lambda p: p.name)[: self.channels]):
                        src = self.outports[m].name
                        conns = {c.name for c in self.client.get_all_connections(port)}
                        for c in conns - ours:
                            self.client.disconnect(c, port)
                        if src not in conns:
                            self.client.connect(src, port)
            except Exception as exc:  # a port vanished while we looked: try again
                log.debug("JACK port wiring retried: %s: %s", type(exc).__name__, exc)
            self._stop.wait(0.1)

    def stop(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2.0)
        if self.client is not None:
            try:
                self.client.deactivate()
                self.client.close()
            except Exception as exc:  # the server may be gone already; the world stops regardless
                log.warning("closing the JACK client failed during shutdown: %s: %s", type(exc).__name__, exc)
            self.client = None
        if self._jackd is not None:
            self._jackd.terminate()
            try:
                self._jackd.wait(5)
            except subprocess.TimeoutExpired:
                self._jackd.kill()
            self._jackd = None
            if os.environ.get("JACK_DEFAULT_SERVER") == self.server:  # as it was before start
                if self._env_server is None:
                    os.environ.pop("JACK_DEFAULT_SERVER", None)
                else:
                    os.environ["JACK_DEFAULT_SERVER"] = self._env_server
