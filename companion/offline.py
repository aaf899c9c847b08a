"""`rotorloc localize RECORDING`: the companion's localizer run again on a recording.

The recording (companion.recording) is replayed in arrival order into the daemon's own
objects — the audio ring, the telemetry parser and checks, the TIMESYNC clock map — and
each plan period becomes a window through the same `LocalizerTask.build_window` and
`LocalizerTask.localize` (the same checks, the same estimator adapter, the same
aggregation and the same VISION_POSITION_ESTIMATE encoding) the daemon runs in flight.
What replay replaces is only the clock: a window is built as soon as the replayed arrival
time has passed its end, however long the estimator takes, so nothing is ever late.

Output: one JSON line per window (`windows.jsonl`: FC time, status, reason, the window's
estimate, the aggregated fix and its covariance, the truth where the recording has it),
`summary.json` (counts, refusals by reason, errors against the truth), and with
`--view save` an .rrd of the companion's live view.
"""

from __future__ import annotations

import json
import math
import tomllib
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from rotorloc.companion.commander import realized_phases
from rotorloc.companion.config import CompanionConfig, ConfigError, config_from_dict
from rotorloc.companion.localizer import ARRIVAL_MARGIN_S, LocalizerTask
from rotorloc.companion.mavlink.timesync import ClockMapper
from rotorloc.companion.publisher import Publisher
from rotorloc.companion.recording import Recording, RecordingError
from rotorloc.companion.ring import AudioRing
from rotorloc.companion.telemetry import Telemetry
from rotorloc.companion.windows import WindowRejected
from rotorloc.sim.constants import WINDOW_SAMPLES
from rotorloc.sim.limits import PhysicalLimits
from rotorloc.sim.phase_plan import PhasePlan


class ReplayLink:
    """What the localizer and the publisher use of the link: the clock map and an encoder.
    Messages the publisher would send are kept instead (`sent`)."""

    def __init__(self, mav: Any, dialect: Any, clock_map: ClockMapper) -> None:
        self.mav, self.dialect, self.clock_map = mav, dialect, clock_map
        self.sent: list[Any] = []
        self.host_s = -math.inf  # the replay's clock: the arrival time of the last event replayed
        self.fc_synced = True  # the replay judges the localizer, not PX4's clock: none is held

    def now(self) -> float:
        return self.host_s

    def send(self, msg: Any) -> bool:
        self.sent.append(msg)
        return True


@dataclass
class ReplayPlan:
    """What the localizer uses of the commander: the running plan, its realized phases, its start."""

    plan: PhasePlan
    realized: np.ndarray
    start_fc_s: float | None
    limits: PhysicalLimits = field(default_factory=PhysicalLimits)
    faults: list[str] = field(default_factory=list)

    def is_active(self) -> bool:
        return self.start_fc_s is not None

    async def fault(self, reason: str) -> None:
        self.faults.append(reason)


def config_of(rec: Recording) -> CompanionConfig:
    """The companion configuration the recording was made with."""
    try:
        return config_from_dict(tomllib.loads(rec.config_toml))
    except (tomllib.TOMLDecodeError, ConfigError) as exc:
        raise RecordingError(f"recording {rec.path}: its configuration does not load ({exc})") from None


def _events(rec: Recording) -> list[tuple[float, int, int]]:
    """(host time, kind, index) in arrival order; kind 0 audio block, 1 frame, 2 TIMESYNC."""
    ev = [(float(b[3]), 0, i) for i, b in enumerate(rec.blocks)]
    ev += [(float(t), 1, i) for i, t in enumerate(rec.frame_host_s)]
    ev += [(float(x[2]), 2, i) for i, x in enumerate(rec.timesync)]
    ev.sort()
    return ev


def _truth_at(rec: Recording, fc_s: float) -> list[float] | None:
    t = rec.truth_fc_s
    if t.size < 2 or not t[0] <= fc_s <= t[-1]:
        return None
    return [float(np.interp(fc_s, t, rec.truth_pose[:, k])) for k in range(3)]


def _segments(rec: Recording) -> list[tuple[float, float, PhasePlan]]:
    """(start FC s, end FC s, plan) of each activation: until the next one or a stop."""
    out = []
    order = np.argsort(rec.plan_start[:, 0]) if len(rec.plans) else []
    starts = [float(rec.plan_start[i, 0]) for i in order]
    for k, i in enumerate(order):
        start = starts[k]
        ends = [s for s in rec.plan_stop_fc_s if s > start] + starts[k + 1 :] + [math.inf]
        try:
            plan = PhasePlan.from_dict(json.loads(rec.plans[i]), source=f"recording plan {i}")
        except (ValueError, KeyError, TypeError) as exc:
            raise RecordingError(f"recording {rec.path}: plan {i} does not load ({exc})") from None
        out.append((start, min(ends), plan))
    return out


async def replay(
    rec: Recording, estimator: Any, view: Any = None, windows: list | None = None, calibration: str | None = None
) -> tuple[list[dict], dict]:
    """Every window of the recording through the companion's localizer; (rows, summary).
    With `windows` (a list), every window that passes the checks is also appended to it
    (companion.windows.Window: what `rotorloc calibrate` fits). `calibration`: the file the
    estimator applies (the localizer starts its alignment at its capture latency), not the one
    the recorded configuration names, which may not exist here; None: no calibration."""
    from rotorloc.sim.config import load_scene
    from rotorloc.sim.mavlink_dialect.build import load_dialect

    cfg = config_of(rec)
    cfg.localizer.calibration = calibration
    if rec.channels != len(cfg.audio.channel_map):
        raise RecordingError(
            f"recording {rec.path}: {rec.channels} audio channels, its configuration maps "
            f"{len(cfg.audio.channel_map)} microphones"
        )
    scene = load_scene(cfg.localizer.scene)
    dialect = load_dialect()
    mav = dialect.MAVLink(None, srcSystem=cfg.link.system_id, srcComponent=cfg.link.component_id)
    parser = dialect.MAVLink(None)
    clock = ClockMapper()
    link = ReplayLink(mav, dialect, clock)
    telem = Telemetry()
    ring = AudioRing(rec.channels, rec.rate_hz, max(rec.samples.shape[0], 1), cfg.audio.gap_tolerance_frames)
    rows: list[dict] = []
    events = _events(rec)
    k_ev = 0
    bad_frames = 0

    def advance(until_host_s: float) -> None:
        nonlocal k_ev, bad_frames
        while k_ev < len(events) and events[k_ev][0] <= until_host_s:
            t, kind, i = events[k_ev]
            k_ev += 1
            link.host_s = max(link.host_s, t)
            if kind == 0:
                f0, n, adc, _, flags = rec.blocks[i]
                block = rec.samples[int(f0) : int(f0 + n)]
                ring.write(block, float(adc), bool(int(flags) & 1), t, settling=bool(int(flags) & 2))
            elif kind == 2:
                clock.add_exchange(*map(float, rec.timesync[i]))
            else:
                try:
                    msgs = parser.parse_buffer(rec.frames[i]) or []
                except Exception:  # pymavlink raises its own MAVError for a bad frame
                    bad_frames += 1
                    continue
                for msg in msgs:
                    telem.ingest(msg, t, dialect, cfg.modulation.telemetry_timeout_s)  # as the daemon

    modes: Counter = Counter()  # estimates by the estimator's mode (companion.estimator_mode)
    for start, end, plan in _segments(rec):
        cmd = ReplayPlan(plan, realized_phases(plan), start)
        task = LocalizerTask(
            cfg,
            link,
            telem,
            cmd,
            ring,
            estimator,
            Publisher(link, cfg.publish),
            scene.model_rate_hz,
            view,
            room_is_3d=scene.room.is_3d,
        )
        n = 1
        while True:
            fc_w = start + n * plan.period_s
            fc_end = fc_w + (WINDOW_SAMPLES - 1) / task.rate
            if fc_end > end:
                break
            local_end = _host_of(clock, fc_end, events, k_ev)
            advance(local_end + task._half + ARRIVAL_MARGIN_S)
            while k_ev < len(events) and not task._audio_arrived(_host_of(clock, fc_end, events, k_ev)):
                advance(events[k_ev][0])  # the block holding the window's end has not come yet
            if k_ev >= len(events) and not task._audio_arrived(_host_of(clock, fc_end, events, k_ev)):
                break  # the recording ends inside this window
            n += 1
            row: dict[str, Any] = {"fc_s": fc_w, "plan": plan.name}
            before = Counter(task.stats.rejected)
            try:
                window = task.build_window(fc_w)
            except WindowRejected as exc:
                rows.append(row | {"status": "refused", "reason": str(exc), "truth_m": _truth_at(rec, fc_w)})
                continue
            if windows is not None:
                windows.append(window)
            if estimator is None:
                rows.append(row | {"status": "collected", "reason": "", "truth_m": _truth_at(rec, fc_w)})
                continue
            sent = len(link.sent)
            fix = await task.localize(window, None)  # the replay's answers are never late
            new = task.stats.rejected - before
            mid = fc_w + 0.5 * (WINDOW_SAMPLES - 1) / task.rate
            row["truth_m"] = _truth_at(rec, mid)
            if fix is None:
                row |= {"status": "refused", "reason": next(iter(new), "estimator")}
            else:
                row |= {
                    "status": "published" if len(link.sent) > sent else "not published",
                    "reason": fix.reason,
                    "window_m": [float(v) for v in task._last_estimate[1]] if task._last_estimate else None,
                    "fix_m": [float(v) for v in fix.position_m],
                    "fix_cov_m2": np.asarray(fix.covariance_m2).tolist(),
                    "windows_aggregated": int(fix.n_windows),
                }
            rows.append(row)
        modes += task.stats.modes
    return rows, _summary(rec, rows, bad_frames) | {"estimates_by_mode": dict(modes)}


def _host_of(clock: ClockMapper, fc_s: float, events: list, k_ev: int) -> float:
    """Host time of an FC time from the clock map so far; before any TIMESYNC, the next event."""
    if clock.estimate() is None:
        return events[min(k_ev, len(events) - 1)][0] if events else math.inf
    return clock.fc_to_local(fc_s)[0]


def _summary(rec: Recording, rows: list[dict], bad_frames: int) -> dict:
    status = Counter(r["status"] for r in rows)
    reasons = Counter(r["reason"].split(" (")[0] for r in rows if r["status"] == "refused")
    out: dict[str, Any] = {
        "recording": str(rec.path),
        "duration_s": rec.duration_s,
        "windows": len(rows),
        "published": status.get("published", 0),
        "refused": status.get("refused", 0),
        "refused_by_reason": dict(reasons),
        "bad_mavlink_frames": bad_frames,
    }
    for key, name in (("window_m", "single_window"), ("fix_m", "aggregated")):
        err = [np.subtract(r[key][:2], r["truth_m"][:2]) for r in rows if r.get(key) and r.get("truth_m")]
        if err:
            e = np.array(err)
            out[f"{name}_rms_xy_m"] = float(np.sqrt(np.mean(np.sum(e**2, axis=1))))
            out[f"{name}_n"] = len(err)
        else:
            out[f"{name}_rms_xy_m"] = None  # JSON null: no estimate to score (see refused_by_reason)
    return out


def write_outputs(out_dir: Path, rows: list[dict], summary: dict) -> None:
    out_dir.mkdir(parents=True, exist_ok=True)
    with open(out_dir / "windows.jsonl", "w") as f:
        for r in rows:
            f.write(json.dumps(r, allow_nan=False) + "\n")
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2, allow_nan=False) + "\n")
