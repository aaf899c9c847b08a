"""`rotorloc demo`: the simulated flight loop — the README's first command.

The plan file, the checkpoint folder, the live view's ports and the estimator's name are
checked before the world starts (the plan before torch is imported): a mistake is one line.
"""

from __future__ import annotations

import argparse

from rotorloc.sim.cli_types import positive_float


def register(sub: argparse._SubParsersAction) -> None:
    from rotorloc.models.neural.shipped import SHIPPED_DIR, SHIPPED_DIR_3D, shown  # pathlib only: keeps --help fast
    from rotorloc.sim.demo import DEMO_ROOM, PAPER_ROOM

    p = sub.add_parser("demo", help="fly the simulated drone with the companion in the loop")
    p.add_argument("--duration", type=positive_float, default=60.0, help="seconds of flight (default %(default)s)")
    p.add_argument(
        "--audio",
        choices=["auto", "jack", "inprocess"],
        default="auto",
        help="auto (default): a JACK dummy server + PortAudio with the companion as its own "
        "process where jackd, PortAudio and JACK-Client are present, else the in-process "
        "source (said on stderr); jack: JACK or fail; inprocess: the last-resort source",
    )
    p.add_argument("--view", choices=["none", "spawn", "web", "save"], default="save", help="default %(default)s")
    p.add_argument("--view-file", default="out/demo.rrd", help=".rrd written with --view save (default %(default)s)")
    p.add_argument(
        "--estimator",
        default="physics",
        help="localizer.estimator: physics (maximum likelihood) or neural (unless --checkpoint, the shipped "
        f"checkpoint of the room's kind: {shown(SHIPPED_DIR_3D)} in a 3-D room, {shown(SHIPPED_DIR)} in "
        "the paper's 2-D one); default %(default)s",
    )
    p.add_argument(
        "--checkpoint",
        default=None,
        help=f"checkpoint directory for --estimator neural (default {shown(SHIPPED_DIR_3D)} in a 3-D room, "
        f"{shown(SHIPPED_DIR)} in a 2-D one)",
    )
    p.add_argument(
        "--plan",
        default=None,
        help="preset:NAME or a plan .json (default: slow_sine; with --estimator neural the checkpoint's own plan.json)",
    )
    p.add_argument("--script", default=None, help="flight script (sim.mock_fc.flight; default: the demo's)")
    p.add_argument(
        "--room",
        default=None,
        help=f"the simulated room, a sim/data/setups name or a setup .toml (default {DEMO_ROOM}: 5 m × 5 m × 3 m, "
        "floor and ceiling, the drone at 1.2 m, its height estimated and published; with --field "
        f"{PAPER_ROOM}, the paper's 2-D room, walls only)",
    )
    p.add_argument(
        "--record",
        default="out/demo.h5",
        help="HDF5 recording of what the companion received, with the truth (rotorloc localize reads it); "
        "'none' to skip",
    )
    world = p.add_mutually_exclusive_group()
    world.add_argument(
        "--nominal",
        dest="world",
        action="store_const",
        const="nominal",
        help="the world is the companion's own model (the paper's demo: no tolerances, no calibration)",
    )
    world.add_argument(
        "--airframe",
        dest="world",
        action="store_const",
        const="airframe",
        help="the airframe as built — microphone gains ±1 dB, phases ±5°, encoders ±5° — and a calibration flight "
        "first (hover at 2 spots, 3 azimuths each; fitted from the companion's recording, then loaded and, in a "
        "2-D room, its drift tracked; the default)",
    )
    world.add_argument(
        "--field",
        dest="world",
        action="store_const",
        const="field",
        help="--airframe with every field tolerance: also the source model, the walls' γ, microphone positions "
        "±3 mm and the room ±2 %% (the calibration then fits them all: less accurate after the demo's short flight)",
    )
    p.set_defaults(world="airframe")
    p.add_argument("--seed", type=int, default=0, help="the drawn airframe and room (default %(default)s)")
    p.set_defaults(handler=run)


def preflight(args: argparse.Namespace) -> None:
    """What can be checked without torch: the plan file, the checkpoint folder, the ports."""
    from pathlib import Path

    from rotorloc.companion.exit_codes import CliError
    from rotorloc.companion.preflight import check_tcp_port_free
    from rotorloc.sim.plan_format import check_plan_file

    if args.plan is not None and not args.plan.startswith("preset:"):
        if not args.plan.endswith(".json"):
            raise CliError(f"--plan {args.plan!r}: expected preset:NAME or a plan .json file")
        check_plan_file(args.plan)
    if args.checkpoint is not None and not Path(args.checkpoint).is_dir():
        raise CliError(f"--checkpoint {args.checkpoint}: no such checkpoint directory")
    if args.view == "web":
        from rotorloc.companion.config import ViewConfig

        port = ViewConfig().web_port
        for p in (port, port + 1):  # the web viewer and its gRPC proxy
            check_tcp_port_free("127.0.0.1", p, "--view web")


def check_estimator(name: str) -> None:
    """The estimator is registered (models.estimators; `physics` is `ml`)."""
    from rotorloc.companion.exit_codes import CliError
    from rotorloc.models.estimators import ESTIMATORS

    if ("ml" if name == "physics" else name) not in ESTIMATORS:
        known = ", ".join(["physics", *sorted(ESTIMATORS)])
        raise CliError(f"--estimator {name!r} is unknown (known: {known})")


def check_room(room: str | None, world: str) -> None:
    """The room is a shipped setup or a setup file that loads, and the world can be flown in it."""
    from rotorloc.companion.demo_field import demo_room, field_problem
    from rotorloc.companion.exit_codes import CliError
    from rotorloc.sim.config import load_scene

    name = demo_room(room, world)
    try:
        load_scene(name)
    except (FileNotFoundError, ValueError) as exc:  # (ConfigError is a ValueError)
        raise CliError(f"--room {name!r}: {exc}") from None
    problem = None if world == "nominal" else field_problem(name, world)
    if problem is not None:
        raise CliError(f"--room {name!r}: {problem}")


def run(args: argparse.Namespace) -> int:
    preflight(args)
    check_estimator(args.estimator)
    check_room(args.room, args.world)
    from rotorloc.companion.demo import DEMO_SCRIPT, DemoOptions, main
    from rotorloc.companion.estimator import EstimatorLoadError
    from rotorloc.companion.exit_codes import CliError, ExitCode

    opts = DemoOptions(
        duration_s=args.duration,
        flight_script=args.script or DEMO_SCRIPT,
        audio=args.audio,
        view=args.view,
        rrd=args.view_file,
        estimator=args.estimator,
        checkpoint=args.checkpoint,
        plan=args.plan,
        record=None if args.record == "none" else args.record,
        room=args.room,
        world=args.world,
        seed=args.seed,
    )
    if getattr(args, "log_level", None):
        opts.log_level = args.log_level
    try:
        return main(opts)
    except EstimatorLoadError as exc:
        raise CliError(str(exc), ExitCode.ESTIMATOR) from None
