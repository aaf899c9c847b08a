"""`rotorloc demo`'s real audio path: a JACK server with the dummy backend (sim.demo.jack_audio)
read through PortAudio's JACK host API by `rotorloc companion`, run as its own process with the
configuration written here; its live view merged with the world's truth at the end (companion.demo
runs it where `jack_or_why` finds JACK usable, else the in-process source)."""

from __future__ import annotations

import asyncio
import contextlib
import json
import signal
import sys
import time
import uuid
from pathlib import Path
from typing import Any

from rotorloc.companion.demo import record_truth, sink_summary, truth_track
from rotorloc.companion.demo_report import Progress, health_counts, say
from rotorloc.sim.demo.world import SimWorld

JACK_PERIOD = 4096  # frames per JACK cycle: long enough to ride out GIL stalls of the demo's process


async def fly_jack(world: SimWorld, opts: Any) -> tuple[dict[str, Any] | None, str | None]:
    """(the flight's summary, None) on the JACK path, or (None, why not) when its server or client
    did not come up (`--audio jack` raises instead)."""
    from rotorloc.sim.demo.jack_audio import JackWorldAudio

    jack = JackWorldAudio(world.render_host, world.mics.st.mics_body.shape[0], period_frames=JACK_PERIOD)
    try:
        jack.start()
    except Exception as exc:  # the server or its client did not come up
        if opts.audio == "jack":
            raise
        return None, f"{type(exc).__name__}: {exc}"
    try:
        summary = await run_companion_process(world, opts, jack.period_frames)
    finally:
        jack.stop()
    summary.update(
        {
            "jack_realtime": jack.realtime,
            "jack_xruns": jack.xruns,
            "world_underruns": jack.underruns,
            "world_restarts": jack.skips,
            "world_render_ms_median_p95": _median_p95_ms(jack.render_s),
        }
    )
    return summary, None


COMPANION_TOML = """# written by rotorloc demo: the companion process of the JACK path
[link]
url = "udpout://127.0.0.1:{port}"
[audio]
host_api = "JACK"
block_frames = {block}
[modulation]
plan = "{plan}"
max_speed_m_s = 0.05
[localizer]
estimator = "{estimator}"
scene = "{scene}"
{checkpoint}
{calibration}
[log]
level = "INFO"
[view]
mode = "{view}"
{view_path}
recording_id = "{recording_id}"
"""


async def run_companion_process(world: SimWorld, opts: Any, block: int) -> dict[str, Any]:
    """The unmodified daemon as its own process (`rotorloc companion --config`), on JACK."""
    out = Path("out")
    out.mkdir(exist_ok=True)
    cfg_path = out / "demo_companion.toml"
    recording_id = f"demo-{uuid.uuid4()}"
    companion_rrd = out / "demo_companion.rrd"  # merged with the truth into opts.rrd at the end
    cfg_path.write_text(
        COMPANION_TOML.format(
            port=world.fc.port,
            block=block,
            plan=opts.plan,
            estimator=opts.estimator,
            scene=opts.room,
            checkpoint=f'checkpoint = "{opts.checkpoint}"' if opts.checkpoint else "",
            calibration=f'calibration = "{Path(opts.calibration).resolve()}"' if opts.calibration else "",
            view=opts.view,
            view_path=f'path = "{companion_rrd.resolve()}"' if opts.view == "save" else "",
            recording_id=recording_id,
        )
    )
    record = ["--record", str(Path(opts.record).resolve())] if opts.record else []
    proc = await asyncio.create_subprocess_exec(
        sys.executable,
        "-m",
        "rotorloc.companion.cli",
        "companion",
        "--config",
        str(cfg_path),
        *record,
        stderr=asyncio.subprocess.PIPE,
    )
    health: dict[str, Any] = {}

    async def read_logs() -> None:
        assert proc.stderr is not None
        async for line in proc.stderr:
            with contextlib.suppress(ValueError):
                rec = json.loads(line)
                if rec.get("msg") == "health":
                    health.update(rec)

    reader = asyncio.create_task(read_logs())
    t0, world_t0 = time.monotonic(), world.clock.now()
    say(f"the companion runs as its own process (rotorloc companion --config {cfg_path}); its counts every 5 s")
    reporter = Progress(world, lambda: health_counts(health))
    try:
        while time.monotonic() - t0 < opts.duration_s and proc.returncode is None:
            await asyncio.sleep(0.2)
            reporter.maybe_print(time.monotonic() - t0)
    finally:
        if proc.returncode is None:
            proc.send_signal(signal.SIGTERM)
        try:
            await asyncio.wait_for(proc.wait(), 15.0)
        except TimeoutError:
            proc.kill()
            await proc.wait()
        reader.cancel()
    if opts.view == "save" and companion_rrd.exists():
        save_with_truth(world, companion_rrd, Path(opts.rrd), recording_id, world_t0, world.clock.now())
    record_truth(world, opts.record, t0)
    summary = sink_summary(world, time.monotonic() - t0, "jack-dummy+portaudio (companion process)")
    summary.update({k: health.get(k) for k in ("windows", "estimates", "tracked", "modes", "rejected", "audio_gaps")})
    summary["companion_exit_code"] = proc.returncode
    return summary


def save_with_truth(world: SimWorld, recorded: Path, out: Path, recording_id: str, t0: float, t1: float) -> None:
    """`out`: the companion process's recording (`recorded`, removed) with the flight's true
    position at 10 Hz on its `fc_time` timeline (`room/truth`), as the in-process view logs it."""
    import rerun as rr
    from rotorloc.companion.liveview import TruthLog

    rec = rr.RecordingStream("rotorloc", recording_id=recording_id)
    rec.save(str(out))
    rec.log_file_from_path(recorded)
    truth = TruthLog(rec)
    for fc_s, pose in truth_track(world, t0, t1):
        truth.log(fc_s, pose)
    rec.flush()
    rec.disconnect()
    recorded.unlink()


def _median_p95_ms(xs: Any) -> list[float]:
    v = sorted(xs)
    return [round(1e3 * v[len(v) // 2], 1), round(1e3 * v[int(0.95 * (len(v) - 1))], 1)] if v else []
