"""The companion daemon: one asyncio task per concern, cancellation to stop (STYLE.md).

Tasks: the link's own (heartbeat, TIMESYNC, supervision), telemetry, capture (with its
device supervision), the modulation commander, the localizer, and a health reporter
(STATUSTEXT on state changes). SIGTERM/SIGINT set the stop event; shutdown then runs in
a fixed order — the modulation is stopped first (the STOP reaches the flight controller
before anything else is torn down), then the tasks are cancelled, the live view and the
logs flushed — and `run` returns 0.

Any task's death (an exception in one of them, or in the link's own) is a failure, never a
quiet exit: the rotors are returned to nominal as on a stop, and `run` returns
`EXIT_TASK_DIED` (`ExitCode.FAILED`), so that systemd's `Restart=on-failure` starts a fresh
daemon. What every exit status means: `companion/exit_codes.py`, the one table.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import signal
import time
from pathlib import Path
from typing import Any

import numpy as np
from rotorloc.companion.alignment import ALIGNMENT_DTYPE
from rotorloc.companion.capture import AudioSource, InProcessSource, PortAudioSource, capture_task
from rotorloc.companion.cleanup import logged_failure
from rotorloc.companion.commander import ModulationCommander
from rotorloc.companion.config import CompanionConfig, config_to_toml
from rotorloc.companion.estimator import load_estimator
from rotorloc.companion.estimator_worker import ProcessEstimator, ThreadEstimator, WorkerSpec
from rotorloc.companion.exit_codes import ExitCode
from rotorloc.companion.localizer import LocalizerTask
from rotorloc.companion.logs import flush_logging
from rotorloc.companion.mavlink.link import FlightControllerLink
from rotorloc.companion.publisher import Publisher
from rotorloc.companion.recording import Recorder
from rotorloc.companion.ring import AudioRing
from rotorloc.companion.telemetry import Telemetry, telemetry_task
from rotorloc.sim.config import load_scene

log = logging.getLogger("rotorloc.daemon")
EXIT_TASK_DIED = ExitCode.FAILED  # a task died: a failure systemd restarts
KEEP_UP_WINDOWS = 5  # median estimator time over this many recent windows


def raise_priority(nice: int) -> bool:
    """Ask for `nice` for this process (its threads: link, capture, commander); False, said
    plainly, when not permitted."""
    if os.getpriority(os.PRIO_PROCESS, 0) <= nice:
        return True
    try:
        os.setpriority(os.PRIO_PROCESS, 0, nice)
    except PermissionError:
        log.warning(
            "cannot raise the daemon's priority to nice %d (needs CAP_SYS_NICE; systemd: Nice=%d): "
            "on a loaded machine heartbeats and windows may be late",
            nice,
            nice,
        )
        return False
    return True


def keep_up_problem(estimate_s: list[float], period_s: float, late: int) -> str | None:
    """Why this machine cannot keep up, or None: the estimator's recent median time per
    window against the plan period (a window per period), with the windows skipped as late."""
    if len(estimate_s) < KEEP_UP_WINDOWS:
        return None
    need = float(np.median(estimate_s[-KEEP_UP_WINDOWS:]))
    if need <= period_s:
        return None
    load, cores = os.getloadavg()[0], os.cpu_count() or 1
    return (
        f"this machine cannot keep up: the estimator needs {need:.2f} s a window, a window comes every "
        f"{period_s:.2f} s ({late} skipped as late; load average {load:.1f} on {cores} cores)"
    )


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
        raise_priority(cfg.sched.nice)
        self.scene = load_scene(cfg.localizer.scene)
        # Load the estimator first: a corrupt checkpoint must stop us before anything flies.
        loc = cfg.localizer
        if estimator is not None:
            self.estimator: Any = ThreadEstimator(estimator, self.scene.tensors(ALIGNMENT_DTYPE))
        else:
            spec = WorkerSpec(
                loc.estimator, loc.scene, loc.checkpoint, cfg.sched.estimator_nice, loc.calibration, loc.drift_tracking
            )
            load_estimator(spec.estimator, self.scene, spec.checkpoint, spec.calibration, spec.drift_tracking)
            self.estimator = ProcessEstimator(spec)  # (the load above raises EstimatorLoadError first)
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
            room_is_3d=self.scene.room.is_3d,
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

    async def _on_fc_reboot(self) -> None:
        await self.commander.fault("flight controller rebooted")
        self._event("flight controller rebooted (clock map reset)")
        self.publisher.status("WARNING", "rotorloc: FC rebooted")

    async def _health_task(self) -> None:
        """Link state changes → fault + STATUSTEXT; periodic structured health log."""
        was_connected = False
        last_log = 0.0
        behind: str | None = None
        while True:
            up = self.link.connected
            if up != was_connected:
                if up:
                    self._event("flight controller link up")
                    self.publisher.status("INFO", "rotorloc companion online")
                else:
                    # What comes back may be another boot: no answer of this one may be fitted.
                    self.link.clock_map.reset("flight controller link lost")
                    await self.commander.fault("flight controller link lost")
                    self._event("flight controller link lost")
                was_connected = up
            now = time.monotonic()
            if now - last_log > 5.0:
                last_log = now
                s = self.localizer.stats
                problem = keep_up_problem(list(s.estimate_s), self.commander.plan.period_s, s.rejected["late"])
                if (problem is None) != (behind is None):
                    if problem:
                        log.warning("%s", problem)
                        self.publisher.status("WARNING", "rotorloc: CPU cannot keep up")
                    else:
                        log.info("the estimator keeps up again")
                behind = problem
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
                            "mode": self.localizer.mode.mode,  # companion.estimator_mode
                            "modes": dict(s.modes),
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
                telemetry_task(
                    self.link, self.telem, self.cfg.modulation.telemetry_timeout_s, on_reboot=self._on_fc_reboot
                ),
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
        code = 0
        try:
            watched = [stopper, *tasks, *self.link._tasks]
            done, _ = await asyncio.wait(watched, return_when=asyncio.FIRST_COMPLETED)
            for t in done:
                if t is stopper:
                    continue
                code = EXIT_TASK_DIED  # no task ends on its own: even a clean return is a death
                exc = None if t.cancelled() else t.exception()
                log.error("task %s died: %r; exiting with %d", t.get_name(), exc, code)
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
            self._event("companion stopped" if code == 0 else f"companion stopped: a task died (exit {code})")
            flush_logging()
        return code


def make_inprocess_source(render: Any, cfg: CompanionConfig) -> InProcessSource:
    return InProcessSource(render, cfg.audio.rate_hz, cfg.audio.block_frames)
