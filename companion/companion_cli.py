"""`rotorloc companion --config companion.toml`: the daemon that runs on the drone."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("companion", help="run the companion daemon (capture, localize, publish)")
    p.add_argument("--config", required=True, help="companion TOML file (see companion/data/companion.toml)")
    p.add_argument(
        "--view",
        choices=["none", "spawn", "web", "save"],
        default=None,
        help="live view (overrides view.mode)",
    )
    p.add_argument("--view-file", default=None, help=".rrd file for --view save")
    p.add_argument(
        "--record",
        metavar="FILE",
        default=None,
        help="write what the companion receives to FILE (HDF5, companion.recording) for rotorloc localize",
    )
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    import asyncio
    import sys

    from rotorloc.companion.config import ConfigError, load_config, validate
    from rotorloc.companion.estimator import EstimatorLoadError
    from rotorloc.companion.logs import setup_logging

    try:
        cfg = load_config(args.config)
        if args.view is not None:
            cfg.view.mode = args.view
            cfg.view.path = args.view_file or cfg.view.path
            validate(cfg)
    except ConfigError as exc:
        print(f"rotorloc companion: config error: {exc}", file=sys.stderr)
        return 2
    setup_logging(cfg.log.level, cfg.log.json)
    import torch

    torch.set_num_threads(1)  # small ops only here (the estimator has its own process)

    async def main() -> int:
        from rotorloc.companion.daemon import Companion

        view = None
        if cfg.view.mode != "none":
            from rotorloc.companion.liveview import ViewProcess
            from rotorloc.sim.config import load_scene

            # Its own process: rerun must not hold this one's interpreter lock (capture).
            view = ViewProcess(cfg.view, cfg.localizer.scene, load_scene(cfg.localizer.scene).period_s)
        return await Companion(cfg, view=view, record_path=args.record).run()

    try:
        return asyncio.run(main())
    except EstimatorLoadError as exc:
        print(f"rotorloc companion: {exc}", file=sys.stderr)
        return 3
