"""The localizer task: windows of one modulation period → estimator → aggregate → publish.

While the plan runs, each period t_w = t_start + n·T_p (FC time, n ≥ 1: the first period
lets the loop settle) becomes a window once its audio and telemetry have arrived. Checks,
each of which discards the window and counts why: audio held and gap-free, finite and not
silent; TIMESYNC known; yaw known and not turning too fast; rotor telemetry following the
plan (windows.window_phases). The estimator runs in a worker process (or thread:
companion.estimator_worker) so the link and the commander are never blocked; when it falls
behind the windows it tracks instead of searching (companion.estimator_mode). A failing
estimator or NaN audio is a fault: the commander stops the modulation.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections import Counter, deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from rotorloc.companion.aggregate import Aggregator, Fix
from rotorloc.companion.commander import ModulationCommander
from rotorloc.companion.config import CompanionConfig
from rotorloc.companion.estimator_mode import SEARCH, TRACK, EstimatorMode
from rotorloc.companion.height_prior import HeightPrior
from rotorloc.companion.publisher import Publisher, azimuth_from_yaw
from rotorloc.companion.resample import kernel_half_width_s, resample_at
from rotorloc.companion.ring import AudioRing
from rotorloc.companion.telemetry import Telemetry
from rotorloc.companion.windows import AudioFault, Window, WindowRejected, check_audio, check_capture, window_phases
from rotorloc.sim.constants import WINDOW_SAMPLES

log = logging.getLogger("rotorloc.localizer")
ARRIVAL_MARGIN_S = 0.03  # wait this long past a window's end for late blocks and telemetry
ALIGNMENT_WINDOWS = 9  # median over this many recent offset measurements
MAX_ALIGNMENT_S = 1e-3  # beyond this the mapping is broken, not misaligned
GIVE_UP_S = 2.0  # a window whose data has not come this long after its end is dropped
HISTORY = 4096  # samples kept of each statistic
IDLE_POLL_S = 0.05  # no plan running: look again this often
WAIT_POLL_S = 0.1  # waiting for a window's end: wake at least this often (the plan may change)
AUDIO_POLL_S = 0.02  # the window's time has passed but its last audio block has not come
READ_PAD_S = 0.005  # audio read past the resampling kernel on each side of the window
# the window's audio has arrived when the ring holds READ_PAD_S past its kernel, plus the
# largest alignment correction that can move the window later
ARRIVAL_PAD_S = READ_PAD_S + MAX_ALIGNMENT_S


@dataclass
class LocalizerStats:
    windows: int = 0
    estimates: int = 0
    published: int = 0
    tracked: int = 0  # estimates refined from the last one instead of a full search
    modes: Counter = field(default_factory=Counter)  # estimates by mode (companion.estimator_mode)
    rejected: Counter = field(default_factory=Counter)
    # Recent values only (bounded: a long flight must not grow the daemon's memory).
    latency_s: deque[float] = field(default_factory=lambda: deque(maxlen=HISTORY))  # audio end → sent
    estimate_s: deque[float] = field(default_factory=lambda: deque(maxlen=HISTORY))  # estimator time
    offsets_s: deque[float] = field(default_factory=lambda: deque(maxlen=HISTORY))  # δ̂ measured


class LocalizerTask:
    def __init__(
        self,
        cfg: CompanionConfig,
        link: Any,
        telem: Telemetry,
        commander: ModulationCommander,
        ring: AudioRing,
        estimator: Any,
        publisher: Publisher,
        model_rate_hz: float,
        view: Any = None,
        room_is_3d: bool = True,
    ):
        self.cfg = cfg
        self.room_is_3d = room_is_3d  # a 2-D room has no height to look for: no height prior
        self.link = link
        self.telem = telem
        self.commander = commander
        self.ring = ring
        self.estimator = estimator
        self.publisher = publisher
        self.rate = model_rate_hz
        self.view = view
        self.aggregator = Aggregator(cfg.localizer)
        self.stats = LocalizerStats()
        self.mode = EstimatorMode()
        self.last_fix: Fix | None = None
        self._last_estimate: tuple[float, np.ndarray] | None = None  # (FC time, position)
        self._plan_start: float | None = None
        self._next_n = 1
        self._half = kernel_half_width_s(model_rate_hz)
        # correction of the audio sampling times (companion.alignment): from the calibration's
        # measured capture latency where it has one, so that the first window is aligned too
        self.alignment_s = 0.0
        if cfg.localizer.calibration is not None:
            from rotorloc.models.physics.calibration import capture_delay_s

            delay = capture_delay_s(cfg.localizer.calibration)
            self.alignment_s = float(np.clip(delay, -MAX_ALIGNMENT_S, MAX_ALIGNMENT_S))
        c = cfg.localizer
        self.height = HeightPrior(c.height_gate_m, c.height_follow_s, c.height_prior_sigma_m, c.height_learnt_sigma_m)

    def _omega(self) -> float:
        return self.commander.limits.shaft_rate_rad_s

    def _reject(self, why: str, fc_s: float | None = None) -> None:
        self.stats.rejected[why.split(" (")[0]] += 1
        log.debug("window rejected: %s", why)
        if self.view is not None and fc_s is not None:
            self.view.refused(fc_s, why)

    async def run(self) -> None:
        while True:
            start = self.commander.start_fc_s if self.commander.is_active() else None
            if start != self._plan_start:
                self._plan_start, self._next_n = start, 1
                self.aggregator.clear()
                self._last_estimate = None
            if start is None or self.link.clock_map.estimate() is None:  # (reset: FC reboot, link loss)
                await asyncio.sleep(IDLE_POLL_S)
                continue
            period = self.commander.plan.period_s
            fc_w = start + self._next_n * period
            fc_end = fc_w + (WINDOW_SAMPLES - 1) / self.rate
            local_end = self.link.clock_map.fc_to_local(fc_end)[0]
            wait = local_end + self._half + ARRIVAL_MARGIN_S - time.monotonic()
            if wait > 0:
                await asyncio.sleep(min(wait, WAIT_POLL_S))
                continue
            if -wait > GIVE_UP_S or (-wait > period and self._newer_complete(fc_w, period)):
                # Behind (a stall, or the estimator is slower than the windows): skip to
                # the newest complete window rather than queueing stale ones.
                behind = int((-wait) / period)
                self._next_n += max(behind, 1)
                self._reject("late", fc_w)
                self.mode.skipped_late()
                continue
            if not self._audio_arrived(local_end):
                await asyncio.sleep(AUDIO_POLL_S)
                continue
            self._next_n += 1
            self.stats.windows += 1
            try:
                window = self.build_window(fc_w)
            except AudioFault as exc:
                self._reject(str(exc), fc_w)
                await self.commander.fault(str(exc))
                continue
            except WindowRejected as exc:
                self._reject(str(exc), fc_w)
                continue
            await self.localize(window, local_end)

    def _alignment(self, delta: float, w: Window) -> None:
        """Keep the median of recent total offsets (companion.alignment) as the correction."""
        if not math.isfinite(delta):
            return
        self.stats.offsets_s.append(w.alignment_s - delta)
        recent = list(self.stats.offsets_s)[-ALIGNMENT_WINDOWS:]
        self.alignment_s = float(np.clip(np.median(recent), -MAX_ALIGNMENT_S, MAX_ALIGNMENT_S))

    def _track_start(self, fc_w: float) -> np.ndarray | None:
        """The last single-window estimate if recent enough to refine from (the tracking mode),
        else None: a full search. Only while the published fix is healthy, so that one bad
        window cannot anchor the next ones."""
        max_age = self.cfg.localizer.track_max_age_s
        if max_age <= 0 or self._last_estimate is None or self.last_fix is None or not self.last_fix.healthy:
            return None
        t, pos = self._last_estimate
        return pos if 0 < fc_w - t <= max_age else None

    def _height_prior_m(self) -> float | None:
        """The barometer's height (companion.height_prior: a few dm off, never our own z fed
        back) as the full search's prior and the published heights' gate in a 3-D room
        (`localizer.height_prior`), else None."""
        pos = self.telem.position_ned
        if not self.cfg.localizer.height_prior or not self.room_is_3d:
            return None
        local = -float(pos[2]) if pos is not None else None
        return self.height.prior_m(self.telem.baro_altitude_m, local)

    def fc_height_m(self, fc_s: float) -> float:
        """The flight controller's height at FC time `fc_s` (m above the floor, the scene's z): the
        barometer's there plus the offset the height prior keeps (companion.height_prior, the same
        `HeightPrior` as the search's prior), or LOCAL_POSITION_NED's without ALTITUDE; nan without
        either, and in a 2-D room (what `rotorloc calibrate` gives a 3-D calibration as its windows' heights)."""
        if not self.room_is_3d:
            return math.nan
        h = self.height.prior_m(self.telem.baro_altitude_at(fc_s), self.telem.height_at(fc_s))
        return math.nan if h is None else float(h)

    def _newer_complete(self, fc_w: float, period: float) -> bool:
        nxt_end = self.link.clock_map.fc_to_local(fc_w + period + (WINDOW_SAMPLES - 1) / self.rate)[0]
        return self._audio_arrived(nxt_end)

    def _audio_arrived(self, local_end: float) -> bool:
        t_last = self.ring.time_of_frame(self.ring.end_frame)
        return t_last is not None and t_last >= local_end + self._half + ARRIVAL_PAD_S

    def build_window(self, fc_w: float) -> Window:
        cmap = self.link.clock_map
        if cmap.estimate() is None:
            raise WindowRejected("no TIMESYNC")
        local_w, sigma = cmap.fc_to_local(fc_w)
        if sigma > self.cfg.localizer.alignment_tolerance_s:
            raise WindowRejected(f"clock mapping uncertain (σ {sigma * 1e3:.2f} ms)")
        period = self.commander.plan.period_s
        samples = self.telem.rotor_window(fc_w, fc_w + period)
        phases, resid, d = window_phases(samples, fc_w, self.commander.realized, period, self._omega())
        # Rotor-angle domain: one sample per 2π/128 of base angle (windows.py).
        t_out = local_w + self.alignment_s + np.arange(WINDOW_SAMPLES) / (self.rate * (1 + d / self._omega()))
        f0 = self.ring.frame_of_time(t_out[0] - self._half - READ_PAD_S)
        if f0 is None:
            raise WindowRejected("no audio")
        f0 = int(math.floor(f0))
        n = int(math.ceil((t_out[-1] - t_out[0] + 2 * (self._half + READ_PAD_S)) * self.ring.rate_hz))
        got = self.ring.read(f0, n)
        if got is None:
            raise WindowRejected("audio not held")
        block, gap = got
        if gap:
            raise WindowRejected("audio gap")
        check_capture(block, self.cfg.audio)  # clipping, DC/saturation, a dead mic (raw samples)
        t_in0 = self.ring.time_of_frame(f0)
        signals = resample_at(block, self.ring.rate_hz, t_in0, t_out, self.rate)  # (M, T)
        check_audio(signals)
        yaw = self.telem.yaw_at(fc_w + period / 2)  # mid-window
        if yaw is None:
            raise WindowRejected("no attitude")
        if abs(math.degrees(yaw[1])) > self.cfg.localizer.max_yaw_rate_deg_s:
            raise WindowRejected("turning too fast")
        az = azimuth_from_yaw(yaw[0], self.cfg.publish.room_x_heading_deg)
        speed = self.telem.max_speed(fc_w, fc_w + period)
        speed_m_s = math.nan if speed is None else speed
        height_m = self.fc_height_m(fc_w + period / 2)
        return Window(fc_w, signals, phases, az, yaw[0], local_w, resid, self.alignment_s, yaw[1], speed_m_s, height_m)

    def _moved(self, fc_from: float, fc_to: float) -> np.ndarray | None:
        """The drone's displacement (x, y, z) m in the room frame from FC time `fc_from` to
        `fc_to`, from the flight controller's local position (companion.aggregate); None without."""
        d = self.telem.displacement_ned(fc_from, fc_to)
        if d is None:
            return None
        return np.append(self.publisher.rot @ d[:2], -d[2])  # the room ↔ NED map is its own inverse

    async def localize(self, w: Window, local_end: float | None) -> Fix | None:
        """Estimate one window; `local_end`: host time its audio ended (None: replayed, never late)."""
        t0 = time.perf_counter()
        tracking = self.mode.mode == TRACK and self.estimator.can_track
        start = self._track_start(w.fc_start_s) if tracking else None
        mode = SEARCH if start is None else TRACK
        prior = self._height_prior_m()
        try:
            height = prior if start is None else None
            std = None if height is None else self.height.std_m(w.fc_start_s)
            est = await self.estimator.estimate(w.signals, w.phases, w.azimuth_rad, start, height, std)
        except Exception as exc:  # a localizer error is a fault, never a crash
            log.error("estimator failed: %s", exc)
            self._reject("estimator error", w.fc_start_s)
            await self.commander.fault(f"localizer error: {exc}"[:80])
            return None
        self.stats.estimate_s.append(time.perf_counter() - t0)
        pos, ok, delta, why, cov = est
        self._alignment(delta, w)
        ok = ok and bool(np.all(np.isfinite(pos)))
        off_height = ok and len(pos) == 3 and not self.height.accept(float(pos[2]), prior, w.fc_start_s)
        ok = ok and not off_height
        lag_s = 0.0 if local_end is None else time.monotonic() - local_end
        self.mode.answered(mode, lag_s, self.commander.plan.period_s, ok)
        if off_height:  # the floor/ceiling twin basin: search again around the barometer
            self._reject(f"height off the barometer's ({pos[2]:.2f} m against {prior:.2f} m)", w.fc_start_s)
            self._last_estimate = None
            return None
        if not ok:
            self._reject(f"estimator not ok ({why or 'not finite'})", w.fc_start_s)  # counted without the detail
            return None
        self.stats.estimates += 1
        self.stats.tracked += int(mode == TRACK)
        self.stats.modes[mode] += 1
        self._last_estimate = (w.fc_start_s, np.asarray(pos, dtype=np.float64))
        fc_mid = w.fc_start_s + 0.5 * (WINDOW_SAMPLES - 1) / self.rate
        moved = self._moved if self.cfg.localizer.aggregate_odometry else None
        fix = self.aggregator.add(fc_mid, pos, w.azimuth_rad, cov, moved)
        self.last_fix = fix
        down = self.telem.position_ned[2] if self.telem.position_ned else 0.0
        sent = self.publisher.vision(fix, w.yaw_ned_rad, down)
        if sent:
            self.height.published |= len(pos) == 3
            self.stats.published += 1
            if local_end is not None:
                self.stats.latency_s.append(time.monotonic() - local_end)
        xy = [round(float(v), 4) for v in pos]
        fields = {"fc_s": round(w.fc_start_s, 4), "position_m": xy, "mode": mode, "sent": sent}
        log.debug("estimate", extra={"fields": {**fields, "estimator_s": round(self.stats.estimate_s[-1], 4)}})
        if self.view is not None:
            self.view.window(w, pos, fix, self.telem)
        return fix
