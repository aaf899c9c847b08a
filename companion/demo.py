"""`rotorloc demo`: the simulated flight loop around the unmodified companion.

The world (sim.demo.world: true flight, mock flight controller over UDP on 127.0.0.1, the
microphones from the forward model on the same clock) feeds the companion through a real
audio path where this machine has one: `--audio auto` (default) takes a JACK server with
the dummy backend (sim.demo.jack_audio) read through PortAudio's JACK host API by
`rotorloc companion` run as its own process, and falls back — saying why — to the
in-process source (same interface as a PortAudio device, the daemon in this process)
when jackd, PortAudio or JACK-Client is missing, the server does not start, or the
machine is loaded beyond JACK_MAX_LOAD_PER_CORE (measured: there the four real-time
processes of the JACK path fall behind and the in-process source, which delivers late
rather than dropping, still localizes).
`--audio jack` insists on JACK, `--audio inprocess` skips it. At the end the flight
controller's vision sink says what arrived: RMS horizontal error against the true pose at
each estimate's timestamp, rate, latency.

The world (`DemoOptions.world`): by default the airframe as built (`--airframe`): its microphones
and encoders drawn within their build tolerances, a calibration flight first, then the flight
calibrated; `--field` draws the room's and the source's tolerances too, `--nominal` flies the
companion's own model world (companion.demo_field says what each draws). The room: `--room`
(`DemoOptions.room`), a sim/data/setups name or TOML path, the world's and the companion's
(`localizer.scene`) alike; default the 3-D room (sim.demo.DEMO_ROOM, which says why: floor,
ceiling, order-2 images, microphones 0.1 m below the rotors, the drone at 1.2 m; the physics
estimator fits (x, y, z) and the companion publishes its height, companion.publisher), and for
`--field` the room its calibration converges in (demo_field.FIELD_ROOM).

torch runs on one thread in this process (and in the companion's): the world renders
small batches, and two intra-op threads on two shared cores stall each other (a 4096-frame
block took 10–900 ms with two threads, 8–70 ms with one, at load ≈ 7).
"""

from __future__ import annotations

import asyncio
import dataclasses
import functools
import json
import logging
import math
import os
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from rotorloc.companion.capture import InProcessSource
from rotorloc.companion.cleanup import logged_failure
from rotorloc.companion.commander import load_plan
from rotorloc.companion.config import (
    AudioConfig,
    CompanionConfig,
    LocalizerConfig,
    LogConfig,
    ModulationConfig,
    ViewConfig,
    validate,
)
from rotorloc.companion.daemon import Companion
from rotorloc.companion.demo_report import (
    Progress,
    explain,
    json_safe,
    print_summary,
    say,
    stats_counts,
)
from rotorloc.companion.mavlink.link import LinkConfig
from rotorloc.sim.config import load_scene
from rotorloc.sim.demo.world import SimWorld, WorldConfig

log = logging.getLogger("rotorloc.demo")

INPROCESS_BLOCK = 4096  # frames per rendered block (85 ms): the forward model's cost is per block
ESTIMATOR_READY_TIMEOUT_S = 120.0  # the worker loads and warms up before the flight (seconds on 2 cores)
# The JACK path is four processes that must keep real time (world, jackd, daemon, estimator);
# above this load per core it published 0–3 estimates a minute where the in-process source
# published 25 (benchmarks/RESULTS.md), so `auto` falls back, saying so.
JACK_MAX_LOAD_PER_CORE = 2.5
RRD_MIN_FREE_BYTES = 8 << 20  # less left beside the .rrd after the run: a write may have failed
DEMO_SCRIPT = "hover:3;yaw:90:20;hover:2;move:1.8,3.0,1.2:4;hover:2;yaw:-30:20;hover:2"


@dataclass
class DemoOptions:
    duration_s: float = 60.0
    flight_script: str = DEMO_SCRIPT
    audio: str = "auto"  # auto (jack where available) | jack | inprocess
    view: str = "save"  # none | spawn | web | save
    rrd: str = "out/demo.rrd"
    estimator: str = "physics"
    checkpoint: str | None = None
    plan: str | None = None  # None: the neural checkpoint's own plan.json, else preset:slow_sine
    noise_std: float = 0.05  # per 48 kHz sample: ≈ 20 dB SNR at the model rate
    log_level: str = "WARNING"
    record: str | None = "out/demo.h5"  # what the companion received (companion.recording), with the truth
    # the world's and the companion's scene (sim.config.load_scene); None: `demo_field.demo_room`
    # (DEMO_ROOM, the field world's FIELD_ROOM)
    room: str | None = None
    # airframe (default): the world's microphones and encoders drawn within their build tolerances
    # (seed), calibrated first; field: every field tolerance, the room's and the source's too;
    # nominal: the world is the companion's own model, no calibration (companion.demo_field: WORLDS)
    world: str = "airframe"
    seed: int = 0
    calibration: str | None = None  # the companion's localizer.calibration (the field world's demo writes it)


def demo_config(port: int, opts: DemoOptions, audio: AudioConfig) -> CompanionConfig:
    return validate(
        CompanionConfig(
            link=LinkConfig(url=f"udpout://127.0.0.1:{port}"),
            audio=audio,
            modulation=ModulationConfig(plan=opts.plan, max_speed_m_s=0.05),
            localizer=LocalizerConfig(
                estimator=opts.estimator, checkpoint=opts.checkpoint, scene=opts.room, calibration=opts.calibration
            ),
            log=LogConfig(level=opts.log_level),
            view=ViewConfig(mode=opts.view, path=opts.rrd if opts.view == "save" else None),
        )
    )


def summarize(world: SimWorld, comp: Companion, wall_s: float, audio_name: str) -> dict[str, Any]:
    s = comp.localizer.stats
    lat = sorted(s.latency_s)
    est = sorted(s.estimate_s)
    summary = sink_summary(world, wall_s, audio_name)
    summary.update(
        {
            "estimator": getattr(comp.estimator, "name", "?"),
            "latency_audio_end_to_sent_median_s": lat[len(lat) // 2] if lat else math.nan,
            "estimator_s_median": est[len(est) // 2] if est else math.nan,
            "windows": s.windows,
            "estimates_tracked": s.tracked,
            "estimator_modes": dict(s.modes),  # estimates by mode (companion.estimator_mode)
            "estimator_mode_switches": comp.localizer.mode.switches,
            "windows_rejected": dict(s.rejected),
            "audio_gaps": comp.ring.stats.gaps,
            "audio_alignment_us": round(comp.localizer.alignment_s * 1e6, 1),
            "plan_stops": comp.commander.stops_sent,
            "estimates_stale": comp.publisher.stale,  # refused at send time for their age
            "estimates_unsynced": comp.publisher.unsynced,  # held until PX4's TIMESYNC converged
        }
    )
    return summary


def sink_summary(world: SimWorld, wall_s: float, audio_name: str) -> dict[str, Any]:
    sink = world.fc.sink.summary()
    return {
        "audio_path": audio_name,
        "flight_s": round(wall_s, 1),
        "estimates_published": int(sink.get("count", 0)),
        "rms_error_xy_m": sink.get("rms_error_xy_m", math.nan),
        # a 2-D room has no acoustic height: the companion sends the FC's own back (companion.publisher)
        "rms_error_z_m": sink.get("rms_error_z_m", math.nan) if world.scene.room.is_3d else math.nan,
        "estimate_rate_hz": sink.get("rate_hz", math.nan),
        "latency_fc_mean_s": sink.get("latency_mean_s", math.nan),  # stamp → arrival at the FC
        "latency_fc_p95_s": sink.get("latency_p95_s", math.nan),
        "fc_plan_state_at_end": world.fc.contract.state(world.clock.now()),
    }


def _truth_at_fc(world: SimWorld, fc_s: float) -> Any:
    return world.fc.flight.pose(max(world.clock.world_time_of_fc(fc_s), 0.0))


def truth_track(world: SimWorld, t0: float = 0.0, t1: float | None = None, step_s: float = 0.1) -> list:
    """(FC time, true pose) every `step_s` of world time over [t0, t1) (default: the flight so far)."""
    t1 = world.clock.now() if t1 is None else t1
    times = np.arange(max(t0, 0.0), t1, step_s)
    return [(world.clock.fc_time_s(float(t)), world.fc.flight.pose(float(t))) for t in times]


def jack_or_why(audio: str) -> str | None:
    """None when the JACK path is to be used, else why not (`--audio jack` raises instead)."""
    if audio == "inprocess":
        return "--audio inprocess"
    from rotorloc.sim.demo.jack_audio import jack_unavailable

    why = jack_unavailable()
    if why is not None and audio == "jack":
        raise RuntimeError(f"--audio jack: {why}")
    load, cores = os.getloadavg()[0], os.cpu_count() or 1
    if why is None and audio == "auto" and load > JACK_MAX_LOAD_PER_CORE * cores:
        limit = JACK_MAX_LOAD_PER_CORE
        why = f"load average {load:.1f} on {cores} cores (> {limit:g} per core; --audio jack forces it)"
    return why


def _fallback(why: str) -> None:
    print(f"rotorloc demo: JACK audio path not used ({why}); using the in-process source", file=sys.stderr)


async def run_demo(opts: DemoOptions, view: Any = None) -> dict[str, Any]:
    from rotorloc.companion.logs import setup_logging

    setup_logging(opts.log_level)
    from rotorloc.companion.demo_field import demo_room

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    opts = dataclasses.replace(opts, plan=resolve_plan(opts), room=demo_room(opts.room, opts.world))
    try:
        summary = await _run_demo(opts, view)
    finally:
        torch.set_num_threads(threads)
    summary.update(
        {
            "estimator_config": opts.estimator,
            "plan": opts.plan,
            "duration_s": opts.duration_s,
            "room": opts.room,
            "world": opts.world if opts.world == "nominal" else f"{opts.world}, seed {opts.seed}",
        }
    )
    return summary


def resolve_plan(opts: DemoOptions) -> str:
    """The plan to fly: as given, else the one a neural checkpoint was trained with (the
    network only knows its own modulation), else the physics estimator's slow_sine."""
    if opts.plan is not None:
        return opts.plan
    if opts.estimator == "neural":
        from rotorloc.companion.demo_field import demo_room
        from rotorloc.models.neural.shipped import shipped_dir
        from rotorloc.sim.config import load_scene

        default = shipped_dir(load_scene(demo_room(opts.room, opts.world)).room.is_3d)  # as build_estimator's
        plan = Path(opts.checkpoint or default) / "plan.json"
        if plan.exists():
            return str(plan.resolve())
    return "preset:slow_sine"


async def _run_demo(opts: DemoOptions, view: Any) -> dict[str, Any]:
    from rotorloc.companion import calibration_flight as cf
    from rotorloc.companion import demo_field

    why = jack_or_why(opts.audio)
    script, extra, truth = opts.flight_script, {}, None
    scene = load_scene(opts.room)
    if opts.world != "nominal":  # the airframe as built; its calibration flight first
        problem = demo_field.field_problem(opts.room, opts.world)
        if problem is not None:
            raise ValueError(f"rotorloc demo: {problem}")
        truth, scene, extra = cf.field_airframe(opts.room, opts.seed, demo_field.WORLDS[opts.world])
        script = demo_field.field_script(opts.flight_script, scene.room)
        say(f"the world: {demo_field.describe(opts.world)} (seed {opts.seed})")
    world_cfg = WorldConfig(flight_script=script, noise_std=opts.noise_std, seed=opts.seed, **extra)
    world = SimWorld(world_cfg, scene)
    world.fc.sink.max_age_s = 5.0  # accept late stamps so that their latency is measured
    plan = load_plan(opts.plan)
    t_warm = time.monotonic()
    say(f"warming up the microphones' model for plan {plan.name} (before the clock runs)")
    world.mics.warm_up(np.asarray(plan.beta, dtype=np.float64), plan.period_s)  # before the clock runs
    say(f"warm-up done in {time.monotonic() - t_warm:.1f} s; flying {opts.duration_s:g} s: {script}")
    async with world:
        calibration = None
        if truth is not None:
            fly = functools.partial(_fly, why=why, view=None, wait_for_estimator=False)
            calibration, opts = await demo_field.calibrate_first(world, opts, truth, fly)
        summary = await _fly(world, opts, why, view)
    if calibration is not None:
        summary["calibration"] = calibration
    return summary


async def _fly(
    world: SimWorld, opts: DemoOptions, why: str | None, view: Any, wait_for_estimator: bool = True
) -> dict[str, Any]:
    """The companion for `opts.duration_s` on the JACK path where `why` is None, else in process."""
    if why is None:
        from rotorloc.companion.demo_process import fly_jack

        summary, why = await fly_jack(world, opts)
        if summary is not None:
            return summary
    if opts.audio != "inprocess":
        _fallback(why or "?")
    return await _run_inprocess(world, opts, view, wait_for_estimator)


async def _run_inprocess(world: SimWorld, opts: DemoOptions, view: Any, wait_for_estimator: bool) -> dict[str, Any]:
    audio = AudioConfig(source="inprocess", block_frames=INPROCESS_BLOCK)
    cfg = demo_config(world.fc.port, opts, audio)
    source = InProcessSource(world.render_host, audio.rate_hz, audio.block_frames)
    if view is None and opts.view != "none":
        from rotorloc.companion.liveview import LiveView

        view = LiveView.from_config(
            cfg.view,
            world.scene,
            truth=lambda fc_s: _truth_at_fc(world, fc_s),
            truth_track=lambda: truth_track(world),
        )
    t_load = time.monotonic()
    say(f"loading the estimator {opts.estimator}")
    comp = Companion(cfg, audio_source=source, view=view, record_path=opts.record)
    wait_ready = getattr(comp.estimator, "wait_ready", None)  # the worker process loads and warms up
    if wait_for_estimator and wait_ready is not None and not await wait_ready(ESTIMATOR_READY_TIMEOUT_S):
        say(f"the estimator is not ready after {ESTIMATOR_READY_TIMEOUT_S:g} s: flying anyway")
    say(f"estimator ready in {time.monotonic() - t_load:.1f} s; the companion starts (in this process)")
    t0 = time.monotonic()
    task = asyncio.create_task(comp.run(install_signals=False))
    reporter = Progress(world, lambda: stats_counts(comp))
    try:
        while time.monotonic() - t0 < opts.duration_s and not task.done():
            await asyncio.sleep(0.2)
            reporter.maybe_print(time.monotonic() - t0)
    finally:
        comp.stop_event.set()
        with logged_failure(log, "the companion's run"):
            await asyncio.wait_for(task, 10.0)
    await asyncio.sleep(0.1)
    record_truth(world, opts.record, t0)
    return summarize(world, comp, time.monotonic() - t0, "inprocess") | reporter.summary()


TRUTH_RATE_HZ = 50.0  # truth samples written into the recording (the flight is smooth at this rate)


def record_truth(world: SimWorld, record: str | None, host_t0: float) -> None:
    """The true flight from `host_t0` to now into the demo's recording (FC time, x, y, z, α)."""
    if record is None or not Path(record).exists():
        return
    from rotorloc.companion.recording import append_truth

    t0, t1 = max(world.world_time(host_t0), 0.0), world.world_time(time.monotonic())
    ts = np.arange(t0, t1, 1.0 / TRUTH_RATE_HZ)
    poses = [world.fc.flight.pose(float(t)) for t in ts]
    append_truth(
        record,
        np.array([world.clock.fc_time_s(float(t)) for t in ts]),
        np.array([[p.x_m, p.y_m, p.z_m, p.azimuth_rad] for p in poses]).reshape(-1, 4),
    )


def recording_problem(path: Path) -> str | None:
    """Why the .rrd at `path` cannot be announced as the recording, or None. rerun writes in
    the background and logs a failed write instead of raising, so a disk that filled up
    (a truncated .rrd was announced and the demo exited 0) is seen from the
    disk: no file, or less than `RRD_MIN_FREE_BYTES` left beside it."""
    if not path.is_file() or path.stat().st_size == 0:
        return f"no recording was written to {path}"
    free = shutil.disk_usage(path.parent).free
    if free < RRD_MIN_FREE_BYTES:
        return f"the disk holding {path} is full ({free / 1e6:.1f} MB left): the recording is likely truncated"
    return None


def report(summary: dict[str, Any], opts: DemoOptions) -> int:
    """Print the summary, keep it in out/demo_summary.json; 0 only when estimates were
    published and the recording (with --view save) is whole."""
    rrd = opts.rrd if opts.view == "save" else None
    problem = recording_problem(Path(rrd)) if rrd else None
    if problem:
        print(f"rotorloc demo: error: {problem}", file=sys.stderr)
        summary["recording_problem"] = problem
    summary = json_safe(summary) | {"why": explain(summary)}
    print_summary(summary, None if problem else rrd)
    try:
        Path("out").mkdir(exist_ok=True)
        Path("out/demo_summary.json").write_text(json.dumps(summary, indent=2, default=str, allow_nan=False))
    except OSError as exc:
        print(f"rotorloc demo: error: out/demo_summary.json not written ({exc.strerror or exc})", file=sys.stderr)
        return 1
    return 0 if summary["estimates_published"] > 0 and problem is None else 1


def main(opts: DemoOptions) -> int:
    if opts.view == "save":
        Path(opts.rrd).parent.mkdir(parents=True, exist_ok=True)
    summary = asyncio.run(run_demo(opts))
    return report(summary, opts)
