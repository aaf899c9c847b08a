"""The rerun live view: the room with the drone, its estimate against the truth, the audio, the
rotors against their plan and limits, and why windows were refused.

Entities (timeline `fc_time`, FC seconds; the layout and legend: `companion.liveview_layout`):
- `room/walls`; `room/drone/{arms,rotors,mics,heading}` the body as estimated;
  `room/fix` (label: windows, spread), `room/uncertainty` (2σ ellipse), `room/window` (this
  window's single estimate), `room/trail/fix`; `room/truth`, `room/trail/truth` (simulation);
  `room/refused` (at the truth when known, labelled with the reason)
- `audio/waveform` (one trace per microphone, ms), `audio/spectrogram/{image,ticks}` (mic 0)
- `rotors/phase/{planned,measured}/rN` rad; `rotors/accel/rN`, `rotors/accel/limit` rad/s²
- `accuracy/error_m`, `accuracy/spread_m`; `aggregate/windows`; `aggregate/healthy`; `log`;
  `legend`

The truth is logged at every window the localizer saw, refused ones included, and at close over
the whole flight (`truth_track`), so that a run without a single estimate still shows where the
drone flew.

`--view save FILE` writes an .rrd; `spawn` starts a native viewer; `web` serves the web
viewer on 127.0.0.1 only (the rerun CLI with `--bind 127.0.0.1`: the SDK's own servers bind
every interface).
"""

from __future__ import annotations

import logging
import math
import queue
import shutil
import subprocess
import sys
import tempfile
import time
from collections import deque
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np
from rotorloc.companion.config import ViewConfig
from rotorloc.companion.liveview_layout import (
    COLORS,
    LEGEND,
    accel_peaks,
    blueprint,
    body_outline,
    ellipse,
    spectrogram_db,
    spectrogram_image,
    waveform_strips,
)
from rotorloc.sim.limits import PhysicalLimits
from rotorloc.sim.modulation_plot import accel_limit
from rotorloc.sim.scene import Scene

__all__ = ["LiveView", "TruthLog", "ViewProcess", "ellipse", "spectrogram_db"]
log = logging.getLogger("rotorloc.view")
TRAIL_POINTS = 600  # newest positions kept in each trail (≈ 3.5 min of fixes at 2.9 Hz)
TruthAt = Callable[[float], Any]  # FC time (s) → a pose with x_m, y_m (sim.mock_fc.flight.Pose)


class TruthLog:
    """The true position and its trail on `fc_time` (the in-process view and the JACK merge share it)."""

    def __init__(self, rec: Any):
        import rerun as rr

        self.rr, self.rec = rr, rec
        self.trail: deque[tuple[float, float]] = deque(maxlen=TRAIL_POINTS)

    def log(self, fc_s: float, pose: Any) -> np.ndarray:
        rr, rec = self.rr, self.rec
        xy = np.array([pose.x_m, pose.y_m])
        rec.set_time("fc_time", duration=fc_s)
        rec.log("room/truth", rr.Points2D([xy], radii=0.05, colors=[COLORS["truth"]], labels=["truth"]))
        self.trail.append((float(xy[0]), float(xy[1])))
        if len(self.trail) > 1:
            rec.log("room/trail/truth", rr.LineStrips2D([np.array(self.trail)], colors=[COLORS["truth"]], radii=0.01))
        return xy


VIEWER_START_S = 15.0  # the rerun viewer's web and gRPC ports must accept connections by then


def _wait_for_viewer(server: subprocess.Popen, err: Any, ports: tuple[int, ...]) -> None:
    """Until the viewer's ports accept connections; a viewer that exits or never listens (a busy
    port, a bad flag) is an error that says why (its stderr's last line), now rather than later."""
    import socket

    deadline = time.monotonic() + VIEWER_START_S
    while True:
        if server.poll() is not None:
            err.seek(0)
            lines = err.read().decode(errors="replace").strip().splitlines() or ["(nothing on stderr)"]
            raise RuntimeError(f"view.mode = 'web': the rerun viewer exited ({server.returncode}): {lines[-1]}")
        up = []
        for port in ports:
            with socket.socket() as s:
                s.settimeout(0.2)
                up.append(s.connect_ex(("127.0.0.1", port)) == 0)
        if all(up):
            return
        if time.monotonic() > deadline:
            server.kill()
            raise RuntimeError(
                f"view.mode = 'web': the rerun viewer did not listen on 127.0.0.1 ports {ports} within "
                f"{VIEWER_START_S:.0f} s"
            )
        time.sleep(0.1)


class LiveView:
    def __init__(
        self,
        rec: Any,
        scene: Scene,
        truth: TruthAt | None = None,
        truth_track: Callable[[], Iterable[tuple[float, Any]]] | None = None,
        audio_every: int = 4,
        server: subprocess.Popen | None = None,
        limits: PhysicalLimits | None = None,
    ):
        import rerun as rr

        self.rr = rr
        self.rec = rec
        self.scene = scene
        self.truth = truth
        self.truth_track = truth_track
        self.audio_every = max(1, audio_every)
        self.server = server
        self.count = 0
        self.refused_count = 0
        self._truth = TruthLog(rec)
        self._fixes: deque[tuple[float, float]] = deque(maxlen=TRAIL_POINTS)
        self._accel_limit = accel_limit(limits or PhysicalLimits())
        walls = np.asarray(scene.room.vertices_m, dtype=np.float32)
        rec.log("room/walls", rr.LineStrips2D([np.vstack([walls, walls[:1]])], colors=[COLORS["walls"]]), static=True)
        rec.log("legend", rr.TextDocument(LEGEND, media_type=rr.MediaType.MARKDOWN), static=True)
        for r in range(len(scene.drone.spin)):
            series = {"phase/planned": "planned", "phase/measured": "measured", "accel": "peak |φ̈|"}
            for entity, name in series.items():
                rec.log(f"rotors/{entity}/r{r}", rr.SeriesLines(names=[f"rotor {r} {name}"]), static=True)
        rec.log("rotors/accel/limit", rr.SeriesLines(names=["limit"], colors=[COLORS["limit"]]), static=True)
        rec.log("accuracy/error_m", rr.SeriesLines(names=["fix − truth"], colors=[COLORS["truth"]]), static=True)
        rec.log("accuracy/spread_m", rr.SeriesLines(names=["aggregate spread"], colors=[COLORS["fix"]]), static=True)
        rec.send_blueprint(blueprint())

    @classmethod
    def from_config(
        cls,
        cfg: ViewConfig,
        scene: Scene,
        truth: TruthAt | None = None,
        truth_track: Callable[[], Iterable[tuple[float, Any]]] | None = None,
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
            err = tempfile.TemporaryFile()  # the viewer's stderr: read back if it fails to start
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
                stderr=err,
            )
            _wait_for_viewer(server, err, (cfg.web_port, grpc))
            rec.connect_grpc(f"rerun+http://127.0.0.1:{grpc}/proxy")
        return cls(rec, scene, truth, truth_track, cfg.audio_every, server)

    # --- per window ------------------------------------------------------------------------------

    def window(self, w: Any, position_m: np.ndarray, fix: Any, telem: Any) -> None:
        """An accepted window: its audio, the rotors, the single estimate and the published fix."""
        rr, rec = self.rr, self.rec
        rec.set_time("fc_time", duration=w.fc_start_s)
        if self.count % self.audio_every == 0:
            self._audio(w.signals)
        self.count += 1
        self._phases(w, telem)
        rec.set_time("fc_time", duration=w.fc_start_s)
        peaks = accel_peaks(np.asarray(w.phases), self.scene.period_s)
        for r, peak in enumerate(peaks):
            rec.log(f"rotors/accel/r{r}", rr.Scalars(float(peak)))
        rec.log("rotors/accel/limit", rr.Scalars(self._accel_limit))
        fix_xy = np.asarray(fix.position_m, dtype=np.float64)[:2]  # the plan view; a 3-D fix's z as a scalar
        if len(fix.position_m) == 3:
            rec.log("aggregate/height_m", rr.Scalars(float(fix.position_m[2])))
        rec.log("room/window", rr.Points2D([np.asarray(position_m)[:2]], radii=0.03, colors=[COLORS["window"]]))
        label = f"fix ({fix.n_windows} windows, spread {fix.spread_m * 100:.1f} cm)"
        rec.log("room/fix", rr.Points2D([fix_xy], radii=0.06, colors=[COLORS["fix"]], labels=[label]))
        cov_xy = np.asarray(fix.covariance_m2)[:2, :2]
        rec.log("room/uncertainty", rr.LineStrips2D([ellipse(fix_xy, cov_xy)], colors=[COLORS["fix"]]))
        self._fixes.append((float(fix_xy[0]), float(fix_xy[1])))
        if len(self._fixes) > 1:
            rec.log("room/trail/fix", rr.LineStrips2D([np.array(self._fixes)], colors=[COLORS["fix"]], radii=0.008))
        self._body(fix_xy, w.azimuth_rad)
        truth = self._log_truth(w.fc_start_s)
        rec.set_time("fc_time", duration=w.fc_start_s)
        if truth is not None:
            rec.log("accuracy/error_m", rr.Scalars(float(np.linalg.norm(fix_xy - truth))))
        rec.log("accuracy/spread_m", rr.Scalars(float(fix.spread_m)))
        rec.log("aggregate/windows", rr.Scalars(float(fix.n_windows)))
        rec.log("aggregate/healthy", rr.Scalars(float(fix.healthy)))
        if fix.reason:
            rec.log("log", rr.TextLog(f"fix not healthy: {fix.reason}", level=rr.TextLogLevel.WARN))

    def refused(self, fc_s: float, reason: str) -> None:
        """A window the localizer did not use: where it was (the truth, when known) and why."""
        rr, rec = self.rr, self.rec
        self.refused_count += 1
        truth = self._log_truth(fc_s)
        rec.set_time("fc_time", duration=fc_s)
        rec.log("log", rr.TextLog(f"window at FC {fc_s:.2f} s refused: {reason}", level=rr.TextLogLevel.INFO))
        if truth is not None:
            rec.log("room/refused", rr.Points2D([truth], radii=0.08, colors=[COLORS["refused"]], labels=[reason]))

    def _log_truth(self, fc_s: float) -> np.ndarray | None:
        if self.truth is None:
            return None
        return self._truth.log(fc_s, self.truth(fc_s))

    def _audio(self, signals: np.ndarray) -> None:
        rr, rec = self.rr, self.rec
        rate = self.scene.model_rate_hz
        labels = [f"mic {m}" for m in range(len(signals))]
        rec.log("audio/waveform", rr.LineStrips2D(waveform_strips(signals, rate), labels=labels, radii=0.3))
        img, ticks = spectrogram_image(signals[0], rate)
        rec.log("audio/spectrogram/image", rr.Image(img))
        pos = np.array([(x, y) for x, y, _ in ticks], dtype=np.float32)
        rec.log(
            "audio/spectrogram/ticks",
            rr.Points2D(pos, radii=0.2, labels=[t for _, _, t in ticks], show_labels=True),
        )

    def _body(self, position_m: np.ndarray, azimuth_rad: float) -> None:
        rr, rec = self.rr, self.rec
        b = body_outline(self.scene, position_m, azimuth_rad)
        rec.log("room/drone/arms", rr.LineStrips2D(list(b["arms"]), colors=[COLORS["body"]], radii=0.015))
        rec.log("room/drone/rotors", rr.LineStrips2D(list(b["rotors"]), colors=[COLORS["body"]], radii=0.008))
        rec.log("room/drone/mics", rr.Points2D(b["mics"], radii=0.04, colors=[COLORS["mics"]]))
        rec.log(
            "room/drone/heading",
            rr.Arrows2D(vectors=[b["heading"]], origins=[position_m], colors=[COLORS["body"]], labels=["heading"]),
        )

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
                rec.log(f"rotors/phase/measured/r{r}", rr.Scalars(meas))
                rec.log(f"rotors/phase/planned/r{r}", rr.Scalars(math.remainder(w.phases[r, j], 2 * math.pi)))

    def close(self) -> None:
        if self.truth_track is not None:
            track = TruthLog(self.rec)
            for fc_s, pose in self.truth_track():
                track.log(fc_s, pose)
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


def _view_main(cfg: ViewConfig, scene_name: str, items: Any) -> None:
    from rotorloc.sim.config import load_scene

    view = LiveView.from_config(cfg, load_scene(scene_name))
    try:
        while (item := items.get()) is not None:
            if item[0] == "refused":
                view.refused(item[1], item[2])
            else:
                _, w, position_m, fix, samples = item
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

    def _put(self, item: tuple) -> None:
        try:
            self._queue.put_nowait(item)
        except queue.Full:  # the view is behind: drop from the view, never from the localizer
            self.dropped += 1

    def window(self, w: Any, position_m: np.ndarray, fix: Any, telem: Any) -> None:
        samples = telem.rotor_window(w.fc_start_s, w.fc_start_s + self.period_s)
        self._put(("window", w, np.asarray(position_m), fix, list(samples)))

    def refused(self, fc_s: float, reason: str) -> None:
        self._put(("refused", fc_s, reason))

    def close(self) -> None:
        try:
            self._queue.put(None, timeout=2.0)
        except queue.Full:
            log.warning("the view process did not take the end of the recording within 2 s; stopping it")
        self._proc.join(10.0)  # the .rrd footer is written on close
        if self._proc.is_alive():
            self._proc.terminate()
