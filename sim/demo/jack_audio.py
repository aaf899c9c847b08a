"""The simulated microphones as a sound card: a JACK server with the dummy backend, and a
JACK client that plays the world's microphone signals into PortAudio's input ports.

`jackd --no-realtime -d dummy` paces the graph like a real interface (ECOSYSTEM.md); the
companion opens it through PortAudio's JACK host API like any device. Frame f of the
graph is captured at host time t₀ + f/rate (t₀ tracked from JACK's frame clock against the
host's monotonic clock), so a producer thread renders the world at exactly that time, a
fixed lead ahead, and the process callback only copies. Ports of any new capturing client (PortAudio's, also after the
companion reopens its device) are connected to the world's outputs by a watcher thread.
PortAudio must be terminated before the server stops (`stop` takes care of the order only
for the server it started; see ECOSYSTEM.md).
"""

from __future__ import annotations

import ctypes.util
import os
import shutil
import subprocess
import threading
import time
from collections.abc import Callable

import numpy as np

SERVER_NAME = "rotorloc-demo"
LEAD_S = 0.25  # render this far ahead of the graph
CHUNK = 4096  # frames per rendered block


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


class JackWorldAudio:
    def __init__(
        self,
        render_host: Callable[[float, int], np.ndarray],
        channels: int,
        rate_hz: int = 48000,
        period_frames: int = 1024,
        server: str = SERVER_NAME,
    ):
        self.render_host = render_host
        self.channels = channels
        self.rate_hz = rate_hz
        self.period_frames = period_frames
        self.server = server
        self.underruns = 0
        self._buf = np.zeros((4 * rate_hz, channels), dtype=np.float32)
        self._valid_from = 0
        self._valid_to = 0  # frames [valid_from, valid_to) are rendered
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._jackd: subprocess.Popen | None = None
        self.client = None
        self._offsets: list[float] = []
        self._t0 = 0.0

    def start(self, timeout_s: float = 10.0) -> None:
        import jack

        os.environ["JACK_DEFAULT_SERVER"] = self.server  # PortAudio connects here too
        self._jackd = subprocess.Popen(
            [
                "jackd",
                "-n",
                self.server,
                "--no-realtime",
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
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                self.client = jack.Client("rotorloc-world", no_start_server=True, servername=self.server)
                break
            except jack.JackOpenError:
                if time.monotonic() > deadline or self._jackd.poll() is not None:
                    self.stop()
                    raise RuntimeError("jackd (dummy backend) did not start") from None
                time.sleep(0.1)
        self.outports = [self.client.outports.register(f"mic_{m}") for m in range(self.channels)]
        self.client.set_process_callback(self._process)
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

    def _sync_clock(self) -> None:
        """Host time of frame 0: JACK's frame clock against time.monotonic (the wrapper has
        no jack_frames_to_time); the median of recent readings rejects preempted ones."""
        self._offsets.append(time.monotonic() - self.client.frame_time / self.rate_hz)
        self._offsets = self._offsets[-64:]
        self._t0 = float(np.median(self._offsets))

    def _host_time(self, frame: int) -> float:
        # As with a real interface, the buffer a cycle delivers was recorded during the
        # period before it (PortAudio stamps it inputBufferAdcTime = cycle time − period).
        return self._t0 + (frame - self.period_frames) / self.rate_hz

    def _render_until(self, frame: int) -> None:
        while self._valid_to < frame and not self._stop.is_set():
            f0 = self._valid_to
            host = self._host_time(f0)
            block = np.asarray(self.render_host(host, CHUNK), dtype=np.float32)  # (n, M)
            idx = (f0 + np.arange(CHUNK)) % len(self._buf)
            with self._lock:
                self._buf[idx] = block
                self._valid_to = f0 + CHUNK
                self._valid_from = max(self._valid_from, self._valid_to - len(self._buf) + CHUNK)

    def _producer(self) -> None:
        while not self._stop.is_set():
            self._sync_clock()
            self._render_until(self.client.frame_time + int(LEAD_S * self.rate_hz))
            self._stop.wait(0.01)

    def _process(self, frames: int) -> None:
        f0 = self.client.last_frame_time
        with self._lock:
            ok = self._valid_from <= f0 and f0 + frames <= self._valid_to
            if ok:
                data = self._buf[(f0 + np.arange(frames)) % len(self._buf)]
        if not ok:
            self.underruns += 1
            for p in self.outports:
                p.get_array()[:] = 0.0
            return
        for m, p in enumerate(self.outports):
            p.get_array()[:] = data[:, m]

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
            except Exception:  # a port vanished while we looked: try again
                pass
            self._stop.wait(0.1)

    def stop(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2.0)
        if self.client is not None:
            try:
                self.client.deactivate()
                self.client.close()
            except Exception:
                pass
            self.client = None
        if self._jackd is not None:
            self._jackd.terminate()
            try:
                self._jackd.wait(5)
            except subprocess.TimeoutExpired:
                self._jackd.kill()
            self._jackd = None
