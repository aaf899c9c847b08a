"""What `rotorloc demo` says while it runs and at the end.

Progress goes to stderr every PROGRESS_EVERY_S (flight phase, modulation state, windows
formed, published and refused with their reasons); the summary goes to stdout and to
out/demo_summary.json, where a missing number is null (never NaN) and `why` explains a bad
result in words.
"""

from __future__ import annotations

import math
import sys
import time
from collections import Counter
from collections.abc import Callable
from typing import Any

PROGRESS_EVERY_S = 5.0


def say(text: str) -> None:
    """A progress line on stderr (the summary goes to stdout)."""
    print(f"rotorloc demo: {text}", file=sys.stderr, flush=True)


def flight_phase(script: Any, t: float) -> str:
    """What the flight script is doing at world time t: 'yaw (2/7)'."""
    tau = t % script.period_s if script.period_s > 0 else 0.0
    for i, seg in enumerate(script.segments):
        if tau <= seg.duration_s:
            return f"{seg.kind} ({i + 1}/{len(script.segments)})"
        tau -= seg.duration_s
    return f"{script.segments[-1].kind} ({len(script.segments)}/{len(script.segments)})"


def stats_counts(comp: Any) -> dict[str, Any]:
    s = comp.localizer.stats
    ok, why = comp.commander.conditions(time.monotonic())
    return {
        "modulation": comp.commander.state,
        "waiting_for": "" if ok or comp.commander.state != "nominal" else why,
        "windows": s.windows,
        "estimates": s.estimates,
        "published": s.published,
        "rejected": dict(s.rejected),
    }


def health_counts(health: dict[str, Any]) -> dict[str, Any]:
    return {k: health.get(k) for k in ("modulation", "windows", "estimates", "published", "rejected")}


class Progress:
    """Every PROGRESS_EVERY_S: flight phase, modulation state, windows published/refused."""

    def __init__(self, world: Any, counts: Callable[[], dict[str, Any]]):
        self.world, self.counts, self.next_s = world, counts, PROGRESS_EVERY_S
        self.waits: Counter[str] = Counter()  # why the modulation did not start, per sample

    def maybe_print(self, elapsed_s: float) -> None:
        c = self.counts()
        if c.get("waiting_for"):
            self.waits[c["waiting_for"].split(" (")[0]] += 1
        if elapsed_s < self.next_s:
            return
        self.next_s = elapsed_s + PROGRESS_EVERY_S
        refused = ", ".join(f"{k} {v}" for k, v in (c.get("rejected") or {}).items()) or "none"
        phase = flight_phase(self.world.fc.flight, self.world.clock.now())
        waiting = f" ({c['waiting_for']})" if c.get("waiting_for") else ""
        say(
            f"t={elapsed_s:4.0f} s  flight {phase}  modulation {c.get('modulation') or '?'}{waiting}  "
            f"windows {c.get('windows') or 0}  estimates {c.get('estimates') or 0}  "
            f"published {c.get('published') or 0}  refused: {refused}"
        )

    def summary(self) -> dict[str, Any]:
        """How often each reason kept the modulation off (samples every 0.2 s)."""
        return {"modulation_waited_for": dict(self.waits.most_common())} if self.waits else {}


def json_safe(summary: dict[str, Any]) -> dict[str, Any]:
    """NaN and ±inf (no estimate to average) become null: the file stays valid JSON."""
    return {k: None if isinstance(v, float) and not math.isfinite(v) else v for k, v in summary.items()}


def explain(summary: dict[str, Any]) -> list[str]:
    """Why a run published nothing or little: the reasons a person would look for first."""
    why: list[str] = []
    published = summary.get("estimates_published") or 0
    windows = summary.get("windows") or 0
    rejected = summary.get("windows_rejected") or summary.get("rejected") or {}
    if summary.get("companion_exit_code") not in (None, 0):
        why.append(f"the companion process exited with {summary['companion_exit_code']} (its stderr says why)")
    if published == 0:
        waited = summary.get("modulation_waited_for") or {}
        if windows == 0 and rejected.get("late"):
            why.append(
                f"all {rejected['late']} windows came late: the world's audio or the estimator fell behind real "
                "time (benchmarks/demo_room_budget.py measures both per room; --room reference is the 2-D room)"
            )
        elif windows == 0 and waited:
            top = max(waited, key=waited.get)
            why.append(
                f"no analysis window was formed: the modulation never ran; it waited for '{top}' "
                f"in {waited[top]} of {sum(waited.values())} checks"
            )
        elif windows == 0:
            why.append(
                "no analysis window was formed: the modulation never became active long enough "
                "(it needs the drone hovering in the altitude band) or the audio never aligned; "
                "try a longer --duration"
            )
        elif summary.get("estimates_unsynced") and not summary.get("estimates_stale"):
            why.append(
                f"{summary['estimates_unsynced']} estimates were held: PX4's TIMESYNC filter never converged "
                "(it needs 500 answers with round trips under 10 ms), so PX4 would have stamped them on arrival"
            )
        elif summary.get("estimates_stale"):
            est_s = summary.get("estimator_s_median")
            took = f" (the estimator took {est_s:.2f} s a window)" if est_s else ""
            why.append(
                f"{summary['estimates_stale']} estimates were older than publish.max_estimate_age_s "
                f"when ready{took}: EKF2 would drop them (EKF2_DELAY_MAX)"
            )
        elif rejected:
            top, n = max(rejected.items(), key=lambda kv: kv[1])
            why.append(f"{windows} windows, none published: most were refused as '{top}' ({n})")
        else:
            why.append(f"{windows} windows, no estimate passed the aggregation's health checks yet")
        why.append("RMS error, rate and latency are null: there was no estimate to measure")
    elif rejected:
        total = sum(rejected.values())
        why.append(f"{published} estimates published; {total} windows refused: {dict(rejected)}")
    flight_s, asked_s = summary.get("flight_s"), summary.get("duration_s")
    if flight_s and asked_s and flight_s > 1.5 * asked_s:
        why.append(
            f"{asked_s:g} s of flight took {flight_s:g} s of wall time: the machine is loaded "
            "(os.getloadavg) and the simulation fell behind"
        )
    if summary.get("audio_gaps"):
        why.append(f"{summary['audio_gaps']} audio gaps: the machine could not keep up in real time")
    return why


def print_summary(summary: dict[str, Any], rrd: str | None) -> None:
    room = summary.get("room", "?")
    print(f"rotorloc demo: simulated flight in the room {room}, companion in the loop")
    for k, v in summary.items():
        if k == "why":
            continue
        shown = "—" if v is None or (isinstance(v, float) and not math.isfinite(v)) else v
        print(f"  {k:36s} {shown:.4g}" if isinstance(shown, float) else f"  {k:36s} {shown}")
    if rrd:
        print(f"  live view recording                  {rrd}  (rerun {rrd})")
    for line in summary.get("why", []):
        print(f"  why: {line}")
