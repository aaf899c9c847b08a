"""`rotorloc companion --config companion.toml`: the daemon that runs on the drone.

Before anything heavy is imported, the config, the plan file, the link target (the serial
device, the host name) and the live view's ports are checked: a mistake ends in a second
with one line and an exit status from `rotorloc.companion.exit_codes` (what systemd reads).
"""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("companion", help="run the companion daemon (capture, localize, publish)")
    p.add_argument(
        "--config", required=True, help="companion TOML file (`rotorloc files copy companion/data/companion.toml`)"
    )
    p.add_argument(
        "--view",
        choices=["none", "spawn", "web", "save"],
        default=None,
        help="live view (default: the config's view.mode)",
    )
    p.add_argument("--view-file", default=None, help=".rrd file for --view save (default: view.path)")
    p.add_argument(
        "--record",
        metavar="FILE",
        default=None,
        help="write what the companion receives to FILE (HDF5, companion.recording) for rotorloc localize",
    )
    p.set_defaults(handler=run)


def preflight(cfg: object) -> None:
    """Everything that can be checked without torch: link target, plan file, view ports."""
    from rotorloc.companion.preflight import check_link_url, check_tcp_port_free
    from rotorloc.sim.plan_format import check_plan_file

    check_link_url(cfg.link.url)  # type: ignore[attr-defined]
    plan = cfg.modulation.plan  # type: ignore[attr-defined]
    if not plan.startswith("preset:"):
        check_plan_file(plan)
    view = cfg.view  # type: ignore[attr-defined]
    if view.mode == "web":
        for port in (view.web_port, view.web_port + 1):  # the web viewer and its gRPC proxy
            check_tcp_port_free("127.0.0.1", port, "view.web_port")


def run(args: argparse.Namespace) -> int:
    import asyncio
    import logging
    import time

    from rotorloc.companion.config import ConfigError, load_config, validate
    from rotorloc.companion.exit_codes import CliError, ExitCode
    from rotorloc.companion.logs import setup_logging

    try:
        cfg = load_config(args.config)
        if args.view is not None:
            cfg.view.mode = args.view
            cfg.view.path = args.view_file or cfg.view.path
            validate(cfg)
    except ConfigError as exc:
        raise CliError(f"config error: {exc}") from None
    preflight(cfg)
    setup_logging(getattr(args, "log_level", None) or cfg.log.level, cfg.log.json)
    log = logging.getLogger("rotorloc.companion")
    loc = cfg.localizer
    log.info(
        "starting: link %s, audio %s, plan %s, estimator %s (loading torch and the estimator)",
        cfg.link.url,
        cfg.audio.device if cfg.audio.device is not None else "default device",
        cfg.modulation.plan,
        loc.estimator,
    )
    t0 = time.monotonic()
    import torch
    from rotorloc.companion.estimator import EstimatorLoadError

    torch.set_num_threads(1)  # small ops only here (the estimator has its own process)

    async def main() -> int:
        from rotorloc.companion.daemon import Companion

        view = None
        if cfg.view.mode != "none":
            from rotorloc.companion.liveview import ViewProcess
            from rotorloc.sim.config import load_scene

            # Its own process: rerun must not hold this one's interpreter lock (capture).
            view = ViewProcess(cfg.view, cfg.localizer.scene, load_scene(cfg.localizer.scene).period_s)
        companion = Companion(cfg, view=view, record_path=args.record)
        took = time.monotonic() - t0
        log.info("estimator %s loaded in %.1f s; connecting to the flight controller", loc.estimator, took)
        return await companion.run()

    try:
        return asyncio.run(main())
    except EstimatorLoadError as exc:
        raise CliError(str(exc), ExitCode.ESTIMATOR) from None
