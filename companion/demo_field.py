"""`rotorloc demo --airframe` / `--field`: the airframe as built, and its calibration flight first.

The world (`WORLDS`): `--airframe` draws the airframe's microphones (complex gains) and encoders
within their build tolerances (`calibration_flight.AIRFRAME`, `--seed`); `--field` also the source
model, the walls, the microphones' positions and the room's size — while the companion starts from
the nominal model;
the flight begins with the calibration segment (`calibration_flight.calibration_script`), the
companion recording it, `rotorloc calibrate`'s fit of that recording (`fit_recording`), then a
hover while the fit runs and the companion restarts with the calibration loaded (and, in a 2-D
room, its drift tracked); the demo's own flight and its summary follow. `--airframe` is the
default; `--nominal` flies the paper's model world: the airframe and room exactly as the
companion's model has them.

The room: `--airframe` flies the demo's 3-D room (`DEMO_ROOM`): there the calibration flight
hovers at two heights and the fit takes each window's height from the barometer
(`calibration_flight`). Measured in the loop on the idle 2-core VM (benchmarks/RESULTS.md, "The
demo in the loop"): seeds 0 and 1 published 127–128 of 136–138 windows at 1.4–1.9 cm
horizontally. With every tolerance free (`--field`) the 3-D calibration does not converge yet
(benchmarks/RESULTS.md), so that world flies the paper's 2-D room (`FIELD_ROOM`) and
`field_problem` refuses it in a 3-D one.
"""

from __future__ import annotations

import asyncio
import dataclasses
import time
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

from rotorloc.companion import calibration_flight as cf
from rotorloc.companion.demo_report import say
from rotorloc.sim.demo import DEMO_ROOM, PAPER_ROOM

FIELD_ROOM = PAPER_ROOM  # where the field world's calibration converges (see the docstring)
# the world → the tolerances drawn (field_truth.TOLERANCES; None: all of them)
WORLDS: dict[str, tuple[str, ...] | None] = {"nominal": (), "airframe": cf.AIRFRAME, "field": None}
# The drone hovers at the last calibration spot this long after the segment: the fit (15 s on the
# quiet 2-core VM, 7 windows) and the companion's restart with the calibration (≈ 10 s) — the
# demo's own flight then starts about where the companion does (benchmarks/RESULTS.md).
FIT_HOVER_S = 30.0


def demo_room(room: str | None, world: str) -> str:
    """The room flown: as given, else `DEMO_ROOM`, or `FIELD_ROOM` for the field world."""
    if room is not None:
        return room
    return FIELD_ROOM if world == "field" else DEMO_ROOM


def describe(world: str) -> str:
    kinds = WORLDS[world]
    drawn = "every field tolerance" if kinds is None else ", ".join(kinds)
    return f"the airframe{' and room' if kinds is None else ''} as built ({drawn}), calibrated first"


def fitted_groups(world: str) -> tuple[str, ...] | None:
    """What the calibration fits (nuisance_bound.GROUPS; None: calibrate's default, all of them)."""
    return cf.AIRFRAME_GROUPS if world == "airframe" else None


def field_problem(room: str, world: str = "field") -> str | None:
    """Why `world` cannot be flown in `room` (the field world in a 3-D room), or None."""
    from rotorloc.sim.config import load_scene

    if world == "field" and load_scene(room).room.is_3d:
        return (
            f"the calibration with every field tolerance free does not converge in a 3-D room yet ({room}); "
            "fly --airframe there, or --field in a 2-D room (--room reference)"
        )
    return None


def field_script(flight_script: str, room: Any = None) -> str:
    """The whole flight of the field world in `room` (sim.room.Room): the calibration segment, a
    hover over the fit, the demo's."""
    return f"{cf.calibration_script(room)};hover:{FIT_HOVER_S:g};{flight_script}"


async def calibrate_first(
    world: Any, opts: Any, truth: Any, fly: Callable[..., Awaitable[dict[str, Any]]]
) -> tuple[dict[str, Any], Any]:
    """Fly the calibration segment with the companion recording (`fly(world, opts)`), fit it, and
    return (what the summary says of it, the options that load the calibration)."""
    record = str(Path(opts.record or "out/demo.h5").with_name("demo_calibration.h5"))
    Path(record).parent.mkdir(parents=True, exist_ok=True)
    flight_s = cf.script_duration_s(cf.calibration_script(world.scene.room))
    say(f"calibration flight: {flight_s:g} s, hovering at {len(cf.CALIBRATION_SPOTS)} spots at 3 azimuths each")
    t0 = time.monotonic()
    # until the world has flown the segment (it began when the world started, the companion since)
    left_s = max(flight_s - world.world_time(t0), 1.0) + 1.0
    cal_opts = dataclasses.replace(opts, duration_s=left_s, record=record, view="none", calibration=None)
    await fly(world, cal_opts)
    say("fitting the calibration from what the companion recorded (rotorloc calibrate)")
    out = str(Path(record).with_suffix(".json"))
    try:
        fit_args = (record, cf.CALIBRATION_MAX_WINDOWS, out, fitted_groups(opts.world))
        cal, fit = await asyncio.to_thread(cf.fit_recording, *fit_args)
    except ValueError as exc:  # (RecordingError is one): fly on with the nominal model, saying so
        say(f"the calibration failed ({exc}); flying on with the nominal model")
        return {"converged": False, "error": str(exc), "time_s": round(time.monotonic() - t0, 1)}, opts
    fit |= cf.calibration_error(truth, cal) | {"time_s": round(time.monotonic() - t0, 1)}
    state = "converged" if fit["converged"] else "NOT converged"
    say(f"calibration {state}, χ²/dof {fit['chi2_per_dof']:.2f}, in {fit['time_s']:g} s: {out}")
    world.fc.sink.samples.clear()  # the summary is of the calibrated flight
    world.fc.sink.refused.clear()
    return fit, dataclasses.replace(opts, calibration=out)
