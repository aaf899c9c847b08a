"""The companion daemon: one asyncio task per concern, cancellation to stop (STYLE.md).

Tasks: the link's own (heartbeat, TIMESYNC, supervision), telemetry, capture (with its
device supervision), the modulation commander, the localizer, and a health reporter
(STATUSTEXT on state changes). SIGTERM/SIGINT set the stop event; shutdown then runs in
a fixed order — the modulation is stopped first (the STOP reaches the flight controller
before anything else is torn down), then the tasks are cancelled, the live view and the
logs flushed — and `run` returns 0.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import signal
import time
from pathlib import Path
from typing import Any

import torch
from rotorloc.companion.capture import AudioSource, InProcessSource, PortAudioSource, capture_task
from rotorloc.companion.cleanup import logged_failure
from rotorloc.companion.commander import ModulationCommander
from rotorloc.companion.config import CompanionConfig, config_to_toml
from rotorloc.companion.estimator import load_estimator
from rotorloc.companion.estimator_worker import ProcessEstimator, ThreadEstimator
from rotorloc.companion.localizer import LocalizerTask
from rotorloc.companion.logs import flush_logging
from rotorloc.companion.mavlink.link import FlightControllerLink
from rotorloc.companion.publisher import Publisher
from rotorloc.companion.recording import Recorder
from rotorloc.companion.ring import AudioRing
from rotorloc.companion.telemetry import Telemetry, telemetry_task
from rotorloc.sim.config import load_scene

log = logging.getLogger("rotorloc.daemon")


class Companion:
    """Everything that runs on the drone. `audio_source` overrides the configured device
    (the simulation's in-process source); `view` is a live view (companion.liveview)."""

    def __init__(
        self,
        cfg: CompanionConfig,
        audio_source: AudioSource | None = None,
        view: Any = None,
        estimator: Any = None,
        record_path: str | Path | None = None,
    ):
        self.cfg = cfg
        self.scene = load_scene(cfg.localizer.scene)
        # Load the estimator first: a corrupt checkpoint must stop us before anything flies.
        loc = cfg.localizer
        if estimator is not None:
            self.estimator: Any = ThreadEstimator(estimator, self.scene.tensors(torch.float64))
        else:
            load_estimator(loc.estimator, self.scene, loc.checkpoint)  # raises EstimatorLoadError
            self.estimator = ProcessEstimator(loc.estimator, loc.scene, loc.checkpoint)
        self.link = FlightControllerLink(cfg.link)
        self.telem = Telemetry()
        a = cfg.audio
        self.ring = AudioRing(len(a.channel_map), a.rate_hz, int(a.ring_seconds * a.rate_hz), a.gap_tolerance_frames)
        if audio_source is not None:
            self.source = audio_source
        elif a.source == "inprocess":
            raise ValueError("audio.source = 'inprocess' needs a simulation (rotorloc demo)")
        else:
            self.source = PortAudioSource(a)
        self.publisher = Publisher(self.link, cfg.publish)
        self.commander = ModulationCommander(
            self.link,
            self.telem,
            cfg.modulation,
            notify=self.publisher.status,
            audio_ok=lambda: self.audio_ok,
        )
        self.view = view
        self.localizer = LocalizerTask(
            cfg,
            self.link,
            self.telem,
            self.commander,
            self.ring,
            self.estimator,
            self.publisher,
            self.scene.model_rate_hz,
            view,
        )
        self.recorder: Recorder | None = None
        if record_path is not None:  # last: nothing above may fail after the file exists
            self.recorder = Recorder(
                record_path, len(a.channel_map), a.rate_hz, config_to_toml(cfg), cfg.localizer.scene
            )
            self.ring.recorder = self.link.recorder = self.commander.recorder = self.recorder
        self.stop_event = asyncio.Event()
        self.audio_ok = False
        self.events: list[tuple[float, str]] = []

    def _event(self, text: str) -> None:
        self.events.append((time.monotonic(), text))
        log.info(text)

    async def _on_audio_lost(self, why: str) -> None:
        self.audio_ok = False
        await self.commander.fault(f"audio lost: {why}")
        self._event(f"audio lost: {why}")
        self.publisher.status("WARNING", "rotorloc: audio lost")

    def _on_audio_back(self) -> None:
        self.audio_ok = True
        self._event("audio back")
        self.publisher.status("INFO", "rotorloc: audio back")

    async def _health_task(self) -> None:
        """Link state changes → fault + STATUSTEXT; periodic structured health log."""
        was_connected = False
        last_log = 0.0
        while True:
            up = self.link.connected
            if up != was_connected:
                if up:
                    self._event("flight controller link up")
                    self.publisher.status("INFO", "rotorloc companion online")
                else:
                    await self.commander.fault("flight controller link lost")
                    self._event("flight controller link lost")
                was_connected = up
            now = time.monotonic()
            if now - last_log > 5.0:
                last_log = now
                s = self.localizer.stats
                log.info(
                    "health",
                    extra={
                        "fields": {
                            "link": up,
                            "modulation": self.commander.state,
                            "windows": s.windows,
                            "estimates": s.estimates,
                            "published": s.published,
                            "tracked": s.tracked,
                            "rejected": dict(s.rejected),
                            "audio_gaps": self.ring.stats.gaps,
                            "garbled": self.telem.stats.garbled,
                        }
                    },
                )
            await asyncio.sleep(0.1)

    async def run(self, install_signals: bool = True) -> int:
        loop = asyncio.get_running_loop()
        if install_signals:
            for sig in (signal.SIGTERM, signal.SIGINT):
                loop.add_signal_handler(sig, self.stop_event.set)
        await self.link.start()
        tasks = [
            asyncio.create_task(
                telemetry_task(self.link, self.telem, self.cfg.modulation.telemetry_timeout_s),
                name="telemetry",
            ),
            asyncio.create_task(
                capture_task(self.source, self.ring, self.cfg.audio, self._on_audio_lost, self._on_audio_back),
                name="capture",
            ),
            asyncio.create_task(self.commander.run(), name="commander"),
            asyncio.create_task(self.localizer.run(), name="localizer"),
            asyncio.create_task(self._health_task(), name="health"),
        ]
        self._event("companion started")
        stopper = asyncio.create_task(self.stop_event.wait())
        try:
            done, _ = await asyncio.wait([stopper, *tasks], return_when=asyncio.FIRST_COMPLETED)
            for t in done:
                if t is not stopper and t.exception() is not None:
                    log.error("task %s died: %r", t.get_name(), t.exception())
        finally:
            # Rotors to nominal before anything else goes away.
            await self.commander.shutdown()
            for t in [*tasks, stopper]:
                t.cancel()
            for t in tasks:
                with contextlib.suppress(asyncio.CancelledError), logged_failure(log, f"task {t.get_name()}"):
                    await t
            await self.link.close()
            self.estimator.close()
            if self.recorder is not None:
                self.ring.recorder = self.link.recorder = self.commander.recorder = None
                await asyncio.to_thread(self.recorder.close)
                if self.recorder.error:
                    log.error("the recording %s is incomplete: %s", self.recorder.path, self.recorder.error)
                else:
                    self._event(f"recording written: {self.recorder.path}")
            if self.view is not None:
                self.view.close()
            if install_signals:
                for sig in (signal.SIGTERM, signal.SIGINT):
                    loop.remove_signal_handler(sig)
            self._event("companion stopped")
            flush_logging()
        return 0


def make_inprocess_source(render: Any, cfg: CompanionConfig) -> InProcessSource:
    return InProcessSource(render, cfg.audio.rate_hz, cfg.audio.block_frames)
