"""`rotorloc demo`: the simulated flight loop — the README's first command.

The plan file, the checkpoint folder, the live view's ports and the estimator's name are
checked before the world starts (the plan before torch is imported): a mistake is one line.
"""

from __future__ import annotations

import argparse

from rotorloc.sim.cli_types import positive_float


def register(sub: argparse._SubParsersAction) -> None:
    from rotorloc.models.neural.shipped import SHIPPED_DIR, shown  # pathlib only: keeps --help fast
    from rotorloc.sim.demo import DEMO_ROOM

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
        help="localizer.estimator: physics (maximum likelihood) or neural (the shipped "
        f"checkpoint {shown(SHIPPED_DIR)} unless --checkpoint); default %(default)s",
    )
    p.add_argument(
        "--checkpoint", default=None, help=f"checkpoint directory for --estimator neural (default {shown(SHIPPED_DIR)})"
    )
    p.add_argument(
        "--plan",
        default=None,
        help="preset:NAME or a plan .json (default: slow_sine; with --estimator neural the checkpoint's own plan.json)",
    )
    p.add_argument("--script", default=None, help="flight script (sim.mock_fc.flight; default: the demo's)")
    p.add_argument(
        "--room",
        default=DEMO_ROOM,
        help="the simulated room, a sim/data/setups name or a setup .toml (default %(default)s: 5 m × 5 m × 3 m, "
        "floor and ceiling, the drone at 1.2 m, its height estimated and published; reference: the paper's 2-D "
        "room, walls only)",
    )
    p.add_argument(
        "--record",
        default="out/demo.h5",
        help="HDF5 recording of what the companion received, with the truth (rotorloc localize reads it); "
        "'none' to skip",
    )
    p.add_argument(
        "--field",
        action="store_true",
        help="the airframe and room drawn within field tolerances (microphone gains ±1 dB, phases ±5°, "
        "positions ±3 mm, encoders ±5°, source model, walls' γ, room ±2 %%) and a calibration flight first "
        "(hover at 2 spots, 3 azimuths each; fitted from the companion's recording, then loaded); default: "
        "the world is the companion's own model",
    )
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


def check_room(room: str) -> None:
    """The room is a shipped setup or a setup file that loads."""
    from rotorloc.companion.exit_codes import CliError
    from rotorloc.sim.config import load_scene

    try:
        load_scene(room)
    except (FileNotFoundError, ValueError) as exc:  # (ConfigError is a ValueError)
        raise CliError(f"--room {room!r}: {exc}") from None


def run(args: argparse.Namespace) -> int:
    preflight(args)
    check_estimator(args.estimator)
    check_room(args.room)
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
        field=args.field,
        seed=args.seed,
    )
    if getattr(args, "log_level", None):
        opts.log_level = args.log_level
    try:
        return main(opts)
    except EstimatorLoadError as exc:
        raise CliError(str(exc), ExitCode.ESTIMATOR) from None
