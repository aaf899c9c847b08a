"""The rerun live view: microphones, rotor phases, the room map with the estimate, health.

Entities (timeline `fc_time`, FC seconds of each window's start):
- `audio/waveform`      the window's microphone signals at the model rate (line strips)
- `audio/spectrogram`   |STFT| of microphone 0 in dB (image, frequency × time)
- `rotors/planned/rN`, `rotors/measured/rN`   the window's planned phase (estimator input)
  and the measured one from telemetry (shaft angle − Ω τ), rad, at each telemetry sample
- `room/walls`, `room/window`, `room/fix`, `room/uncertainty` (2σ ellipse), `room/truth`
  (simulation only)
- `health/healthy`, `health/spread_m`, `health/windows`, `health/log`

`--view save FILE` writes an .rrd; `spawn` starts a native viewer; `web` serves the web
viewer on 127.0.0.1 only (the rerun CLI with `--bind 127.0.0.1`: the SDK's own servers bind
every interface).
"""

from __future__ import annotations

import math
import shutil
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from rotorloc.companion.config import ViewConfig
from rotorloc.sim.scene import Scene

ELLIPSE_POINTS = 64
SPECTROGRAM_FFT = 128


def ellipse(centre: np.ndarray, cov: np.ndarray, n_sigma: float = 2.0) -> np.ndarray:
    """(K, 2) points of the n-σ ellipse of a 2-D Gaussian."""
    vals, vecs = np.linalg.eigh(cov)
    a = np.linspace(0, 2 * math.pi, ELLIPSE_POINTS)
    circle = np.stack([np.cos(a), np.sin(a)], 1) * n_sigma * np.sqrt(np.maximum(vals, 0))
    return centre + circle @ vecs.T


def spectrogram_db(x: np.ndarray, n_fft: int = SPECTROGRAM_FFT) -> np.ndarray:
    """(F, T) magnitude in dB, Hann window, hop n_fft/4."""
    hop = n_fft // 4
    frames = np.stack([x[i : i + n_fft] for i in range(0, len(x) - n_fft + 1, hop)], 1)
    mag = np.abs(np.fft.rfft(frames * np.hanning(n_fft)[:, None], axis=0))
    return 20 * np.log10(mag + 1e-9)


def blueprint() -> Any:
    """One view per kind of data. Without it the viewer's heuristics put the waveforms
    (sample index × channel) and the room (metres) in one 2-D view at the root, where the
    room was a speck (seen in headless Chromium, benchmarks/RESULTS.md)."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial2DView(origin="/room", name="room: estimate, 2σ ellipse, truth"),
            rrb.Vertical(
                rrb.Spatial2DView(origin="/audio/waveform", name="microphones"),
                rrb.Spatial2DView(origin="/audio/spectrogram", name="spectrogram (mic 0)"),
            ),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="/rotors", name="rotor phases: planned vs measured"),
                rrb.TimeSeriesView(origin="/health", name="health"),
                rrb.TextLogView(origin="/health/log", name="log"),
            ),
        ),
        collapse_panels=True,
    )


class LiveView:
    def __init__(
        self,
        rec: Any,
        scene: Scene,
        truth: Callable[[float], Any] | None = None,
        world_time: Callable[[float], float] | None = None,
        audio_every: int = 4,
        server: subprocess.Popen | None = None,
    ):
        import rerun as rr

        self.rr = rr
        self.rec = rec
        self.scene = scene
        self.truth = truth
        self.world_time = world_time
        self.audio_every = max(1, audio_every)
        self.server = server
        self.count = 0
        walls = np.asarray(scene.room.vertices_m, dtype=np.float32)
        rec.log("room/walls", rr.LineStrips2D([np.vstack([walls, walls[:1]])]), static=True)
        rec.send_blueprint(blueprint())

    @classmethod
    def from_config(
        cls,
        cfg: ViewConfig,
        scene: Scene,
        truth: Callable[[float], Any] | None = None,
        world_time: Callable[[float], float] | None = None,
    ) -> LiveView:
        import rerun as rr

        rec = rr.RecordingStream("rotorloc", recording_id=cfg.recording_id)
        server = None
        if cfg.mode == "save":
            rec.save(cfg.path)
        elif cfg.mode == "spawn":
            rec.spawn()
        elif cfg.mode == "web":
            beside = Path(sys.executable).parent / "rerun"  # the venv's CLI, PATH or not
            exe = str(beside) if beside.exists() else shutil.which("rerun")
            if exe is None:
                raise RuntimeError("view.mode = 'web' needs the rerun CLI (pip install rerun-sdk)")
            grpc = cfg.web_port + 1
            server = subprocess.Popen(
                [
                    exe,
                    "--serve-web",
                    "--bind",
                    "127.0.0.1",
                    "--web-viewer-port",
                    str(cfg.web_port),
                    "--port",
                    str(grpc),
                ],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
            time.sleep(1.0)
            rec.connect_grpc(f"rerun+http://127.0.0.1:{grpc}/proxy")
        return cls(rec, scene, truth, world_time, cfg.audio_every, server)

    def window(self, w: Any, position_m: np.ndarray, fix: Any, telem: Any) -> None:
        rr, rec = self.rr, self.rec
        rec.set_time("fc_time", duration=w.fc_start_s)
        if self.count % self.audio_every == 0:
            m, t = w.signals.shape
            scale = 0.5 / max(float(np.abs(w.signals).max()), 1e-12)
            k = np.arange(t, dtype=np.float32)
            strips = [np.stack([k, i + scale * w.signals[i]], 1).astype(np.float32) for i in range(m)]
            rec.log("audio/waveform", rr.LineStrips2D(strips))
            spec = spectrogram_db(w.signals[0])
            img = np.clip((spec - spec.max() + 80) / 80 * 255, 0, 255).astype(np.uint8)[::-1]
            rec.log("audio/spectrogram", rr.Image(img))
        self.count += 1
        self._phases(w, telem)
        rec.log("room/window", rr.Points2D([position_m], radii=0.03))
        rec.log("room/fix", rr.Points2D([fix.position_m], radii=0.06))
        rec.log("room/uncertainty", rr.LineStrips2D([ellipse(fix.position_m, fix.covariance_m2)]))
        if self.truth is not None and self.world_time is not None:
            p = self.truth(max(self.world_time(w.local_start_s), 0.0))
            rec.log("room/truth", rr.Points2D([[p.x_m, p.y_m]], radii=0.04))
        rec.log("health/healthy", rr.Scalars(float(fix.healthy)))
        rec.log("health/spread_m", rr.Scalars(fix.spread_m))
        rec.log("health/windows", rr.Scalars(float(fix.n_windows)))
        if fix.reason:
            rec.log("health/log", rr.TextLog(fix.reason))

    def _phases(self, w: Any, telem: Any) -> None:
        rr, rec = self.rr, self.rec
        n_grid = w.phases.shape[1]
        period = self.scene.period_s
        omega = self.scene.drone.shaft_rate_rad_s
        samples = telem.rotor_window(w.fc_start_s, w.fc_start_s + period)
        for s in samples:
            tau = s.fc_s - w.fc_start_s
            rec.set_time("fc_time", duration=s.fc_s)
            j = min(int(tau / period * n_grid), n_grid - 1)
            for r in range(w.phases.shape[0]):
                meas = math.remainder(s.angle_rad[r] - omega * tau, 2 * math.pi)
                rec.log(f"rotors/measured/r{r}", rr.Scalars(meas))
                rec.log(f"rotors/planned/r{r}", rr.Scalars(math.remainder(w.phases[r, j], 2 * math.pi)))
        rec.set_time("fc_time", duration=w.fc_start_s)

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()  # finishes the .rrd (footer) for `save`
        if self.server is not None:
            self.server.terminate()
            try:
                self.server.wait(5)
            except subprocess.TimeoutExpired:
                self.server.kill()


class _WindowTelemetry:
    """The rotor samples of one window, standing in for Telemetry in the view process."""

    def __init__(self, samples: list):
        self.samples = samples

    def rotor_window(self, t0: float, t1: float) -> list:
        return self.samples


def _view_main(cfg: ViewConfig, scene_name: str, queue: Any) -> None:
    from rotorloc.sim.config import load_scene

    view = LiveView.from_config(cfg, load_scene(scene_name))
    try:
        while (item := queue.get()) is not None:
            w, position_m, fix, samples = item
            view.window(w, position_m, fix, _WindowTelemetry(samples))
    finally:
        view.close()


class ViewProcess:
    """The live view in a process of its own, same interface as LiveView for the daemon.

    Logging a window into rerun holds the interpreter lock for long stretches (the SDK's
    calls); in the daemon's process that delayed the capture callback past a JACK cycle
    (an xrun, then every window across it discarded as a gap, measured). Here the daemon
    only puts the window's arrays on a bounded queue and never waits: when the view falls
    behind, windows are dropped from the view (counted), never from the localizer."""

    def __init__(self, cfg: ViewConfig, scene_name: str, period_s: float, max_queued: int = 8):
        import multiprocessing

        self.period_s = period_s
        ctx = multiprocessing.get_context("spawn")
        self._queue = ctx.Queue(max_queued)
        self._proc = ctx.Process(target=_view_main, args=(cfg, scene_name, self._queue), name="rotorloc-view")
        self._proc.start()
        self.dropped = 0

    def window(self, w: Any, position_m: np.ndarray, fix: Any, telem: Any) -> None:
        samples = telem.rotor_window(w.fc_start_s, w.fc_start_s + self.period_s)
        try:
            self._queue.put_nowait((w, np.asarray(position_m), fix, list(samples)))
        except Exception:  # queue.Full: the view is behind
            self.dropped += 1

    def close(self) -> None:
        try:
            self._queue.put(None, timeout=2.0)
        except Exception:
            pass
        self._proc.join(10.0)  # the .rrd footer is written on close
        if self._proc.is_alive():
            self._proc.terminate()
