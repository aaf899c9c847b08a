"""Talking to the flight controller from the command line.

`rotorloc params apply|verify FILE`: PX4 parameters from a QGC .params file over MAVLink.
`rotorloc link-status`: what the companion's link sees (rates, clock estimate, errors).
"""

from __future__ import annotations

import argparse

from pymavlink.dialects.v20.common import MAV_COMP_ID_AUTOPILOT1


def register(sub: argparse._SubParsersAction) -> None:
    params = sub.add_parser("params", help="apply or verify PX4 parameters (QGC .params) over MAVLink")
    ps = params.add_subparsers(dest="params_command", metavar="PARAMS_COMMAND")
    ps.required = True
    for name, help_ in (
        ("apply", "set every parameter in FILE and check the echoed values"),
        ("verify", "read every parameter in FILE and report differences"),
    ):
        p = ps.add_parser(name, help=help_)
        p.add_argument(
            "file",
            help="QGroundControl .params file, or a packaged one by name (`rotorloc files list`: "
            "firmware_params/ekf2_vision.params or ekf2_vision.params)",
        )
        p.add_argument(
            "--url",
            default="udpout://127.0.0.1:14580",
            help="link URL: udpout://HOST:PORT, udpin://HOST:PORT, serial:///dev/ttyX:BAUD",
        )
        p.add_argument(
            "--fc-sysid",
            type=int,
            default=None,
            help="flight controller system id (default: the file's Vehicle-Id)",
        )
        p.add_argument("--fc-compid", type=int, default=MAV_COMP_ID_AUTOPILOT1, help="flight controller component id")
        p.add_argument("--signing-key", default=None, help="MAVLink 2 signing key file")
        p.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for the FC heartbeat")
        p.set_defaults(handler=_run, params_mode=name)

    st = sub.add_parser("link-status", help="listen to the flight controller: rates, TIMESYNC clock, errors")
    st.add_argument(
        "--url",
        default="udpout://127.0.0.1:14580",
        help="link URL: udpout://HOST:PORT, udpin://HOST:PORT, serial:///dev/ttyX:BAUD",
    )
    st.add_argument("--fc-sysid", type=int, default=1, help="flight controller system id")
    st.add_argument("--fc-compid", type=int, default=MAV_COMP_ID_AUTOPILOT1, help="flight controller component id")
    st.add_argument("--signing-key", default=None, help="MAVLink 2 signing key file")
    st.add_argument("--seconds", type=float, default=3.0, help="how long to listen after connecting")
    st.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for the FC heartbeat")
    st.set_defaults(handler=_status)


def params_file(name: str) -> str:
    """A path as given when it exists, else the packaged file of that name (a wheel user's
    `firmware_params/ekf2_vision.params`), else FileNotFoundError naming both."""
    from pathlib import Path

    from rotorloc.companion.package_files import packaged_path

    if Path(name).exists():
        return name
    packaged = packaged_path(name)
    if packaged is not None:
        return str(packaged)
    raise FileNotFoundError(f"parameter file {name} not found (nor packaged: `rotorloc files list`)")


def _status(args: argparse.Namespace) -> int:
    import asyncio
    import json

    from rotorloc.companion.exit_codes import Unavailable
    from rotorloc.companion.link_status import link_status
    from rotorloc.companion.mavlink.link import LinkConfig
    from rotorloc.companion.preflight import check_link_url

    check_link_url(args.url, "--url")

    cfg = LinkConfig(
        args.url,
        fc_system_id=args.fc_sysid,
        fc_component_id=args.fc_compid,
        signing_key_file=args.signing_key,
        timesync_rate_hz=5.0,
    )
    try:
        report = asyncio.run(link_status(cfg, args.seconds, args.timeout))
    except TimeoutError as exc:
        raise Unavailable(str(exc)) from None
    print(json.dumps(report, indent=1))
    return 0


def _run(args: argparse.Namespace) -> int:
    import asyncio

    from rotorloc.companion.exit_codes import Unavailable
    from rotorloc.companion.preflight import check_link_url

    args.file = params_file(args.file)
    check_link_url(args.url, "--url")
    try:
        return asyncio.run(_run_async(args))
    except TimeoutError as exc:  # no flight controller on the link
        raise Unavailable(str(exc)) from None


async def _run_async(args: argparse.Namespace) -> int:
    from rotorloc.companion.mavlink.link import FlightControllerLink, LinkConfig
    from rotorloc.companion.mavlink.params import ParamClient, read_params_file
    from rotorloc.sim.mavlink_dialect.params_wire import PARAM_TYPE_NAMES

    entries = read_params_file(args.file)
    sysid = args.fc_sysid if args.fc_sysid is not None else entries[0].vehicle_id
    cfg = LinkConfig(
        args.url,
        fc_system_id=sysid,
        fc_component_id=args.fc_compid,
        signing_key_file=args.signing_key,
    )
    async with FlightControllerLink(cfg) as link:
        await link.wait_connected(args.timeout)
        client = ParamClient(link)
        results = await (client.apply(entries) if args.params_mode == "apply" else client.verify(entries))
    bad = 0
    for e, r in zip(entries, results, strict=True):
        bad += not r.ok
        actual = "—" if r.actual is None else r.actual
        print(
            f"{r.status:8s} {r.name:16s} want {r.wanted!s:>10} ({PARAM_TYPE_NAMES[e.param_type]}) have {actual!s:>10}"
        )
    print(f"{args.params_mode}: {len(results) - bad}/{len(results)} parameters as in {args.file}")
    return 0 if bad == 0 else 1
