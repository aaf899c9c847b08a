"""`rotorloc demo`: the simulated flight loop — the README's first command."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="fly the simulated drone with the companion in the loop")
    p.add_argument("--duration", type=float, default=60.0, help="seconds of flight (default 60)")
    p.add_argument(
        "--audio",
        choices=["auto", "jack", "inprocess"],
        default="auto",
        help="auto (default): a JACK dummy server + PortAudio with the companion as its own "
        "process where jackd, PortAudio and JACK-Client are present, else the in-process "
        "source (said on stderr); jack: JACK or fail; inprocess: the last-resort source",
    )
    p.add_argument("--view", choices=["none", "spawn", "web", "save"], default="save")
    p.add_argument("--view-file", default="out/demo.rrd", help=".rrd written with --view save")
    p.add_argument(
        "--estimator",
        default="physics",
        help="localizer.estimator: physics (maximum likelihood, default) or neural (the shipped "
        "checkpoint models/data/neural_small unless --checkpoint)",
    )
    p.add_argument("--checkpoint", default=None, help="checkpoint directory for --estimator neural")
    p.add_argument(
        "--plan",
        default=None,
        help="preset:NAME or a plan .json (default: slow_sine; with --estimator neural the "
        "checkpoint's own plan.json)",
    )
    p.add_argument("--script", default=None, help="flight script (sim.mock_fc.flight)")
    p.add_argument(
        "--record",
        default="out/demo.h5",
        help="HDF5 recording of what the companion received, with the truth (rotorloc localize reads it); "
        "'none' to skip",
    )
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    from rotorloc.companion.demo import DEMO_SCRIPT, DemoOptions, main

    return main(
        DemoOptions(
            duration_s=args.duration,
            flight_script=args.script or DEMO_SCRIPT,
            audio=args.audio,
            view=args.view,
            rrd=args.view_file,
            estimator=args.estimator,
            checkpoint=args.checkpoint,
            plan=args.plan,
            record=None if args.record == "none" else args.record,
        )
    )
