"""`rotorloc mock-fc`: run the mock PX4 flight controller on UDP until stopped."""

from __future__ import annotations

import argparse

from rotorloc.sim.cli_types import port


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("mock-fc", help="SITL-style mock PX4 flight controller (MAVLink over UDP)")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default loopback only)")
    p.add_argument(
        "--port",
        type=port,
        default=14580,
        help="UDP port to listen on (PX4 SITL's onboard link uses 14580; 0 = ephemeral)",
    )
    p.add_argument(
        "--udpout",
        action="append",
        default=[],
        metavar="HOST:PORT",
        help="also send to this address, e.g. 127.0.0.1:14540 for MAVSDK udpin (repeatable)",
    )
    p.add_argument(
        "--rate",
        action="append",
        default=[],
        metavar="MESSAGE=HZ",
        help="stream rate, e.g. ROTORLOC_ROTOR_PHASE=100 or ESC_STATUS=50 (repeatable)",
    )
    p.add_argument(
        "--script",
        default=None,
        help="flight script (sim/mock_fc/flight.py), e.g. 'hover:2;yaw:360:12'",
    )
    p.add_argument("--drift-ppm", type=float, default=0.0, help="FC clock drift vs world time (ppm)")
    p.add_argument(
        "--phase-noise-rad",
        type=float,
        default=0.002,
        help="stationary std of the shaft-angle loop's phase noise",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the simulated noise")
    p.add_argument(
        "--angle-sensor",
        default="encoder",
        help="what ROTORLOC_ROTOR_PHASE's angle is measured with: 'encoder' (14 bit, absolute) or "
        "'erpm' (bidirectional DShot integrated: unknown, drifting constant; sim/mock_fc/angle_sensor.py)",
    )
    p.add_argument("--signing-key", default=None, help="MAVLink 2 signing key file (32 bytes or 64 hex)")
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    p.add_argument(
        "--report-every",
        type=float,
        default=5.0,
        help="print the vision-sink summary every N seconds (0: only at the end)",
    )
    p.set_defaults(handler=_run)


def _parse_host_port(text: str) -> tuple[str, int]:
    import socket

    host, sep, number = text.rpartition(":")
    if not sep or not host or not number.isdigit() or not 0 < int(number) <= 65535:
        raise ValueError(f"--udpout {text!r}: expected HOST:PORT, e.g. 127.0.0.1:14540")
    try:
        socket.getaddrinfo(host, int(number), type=socket.SOCK_DGRAM)
    except socket.gaierror as exc:
        raise ValueError(f"--udpout {text!r}: host name {host!r} does not resolve ({exc.strerror})") from None
    return host, int(number)


def _check_port_free(host: str, number: int) -> None:
    """Bind-test the listening port: `mock-fc` on a busy port is one line, not a traceback."""
    import errno
    import socket

    if number == 0:
        return
    try:
        addr = socket.getaddrinfo(host, number, type=socket.SOCK_DGRAM)[0]
    except socket.gaierror as exc:
        raise ValueError(f"--host {host!r} does not resolve ({exc.strerror})") from None
    with socket.socket(addr[0], socket.SOCK_DGRAM) as s:
        try:
            s.bind(addr[4])
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                taken = f"UDP port {number} on {host} is already in use (another mock-fc? choose --port)"
                raise OSError(errno.EADDRINUSE, taken) from None
            raise ValueError(f"--host {host} --port {number}: cannot bind ({exc.strerror})") from None


def _run(args: argparse.Namespace) -> int:
    import asyncio

    _check_port_free(args.host, args.port)  # before the imports of the simulation (seconds)
    udpout = [_parse_host_port(u) for u in args.udpout]
    from rotorloc.sim.mock_fc.angle_sensor import AngleSensorConfig
    from rotorloc.sim.mock_fc.server import DEFAULT_RATES_HZ, MockFcConfig

    rates = dict(DEFAULT_RATES_HZ)
    for item in args.rate:
        name, sep, hz = item.partition("=")
        if not sep or name not in DEFAULT_RATES_HZ:
            raise ValueError(f"--rate {item!r}: expected MESSAGE=HZ, MESSAGE one of {sorted(DEFAULT_RATES_HZ)}")
        try:
            rates[name] = float(hz)
        except ValueError:
            raise ValueError(f"--rate {item!r}: {hz!r} is not a number of Hz") from None
    try:
        sensor = AngleSensorConfig(kind=args.angle_sensor)
    except ValueError as exc:
        raise ValueError(f"--angle-sensor: {exc}") from None
    key = None
    if args.signing_key:
        from rotorloc.sim.mavlink_dialect.signing import read_signing_key

        key = read_signing_key(args.signing_key)
    cfg = MockFcConfig(
        host=args.host,
        port=args.port,
        udpout=udpout,
        rates_hz=rates,
        fc_drift_ppm=args.drift_ppm,
        phase_noise_std_rad=args.phase_noise_rad,
        seed=args.seed,
        signing_key=key,
        angle_sensor=sensor,
    )
    if args.script:
        cfg.flight_script = args.script
    try:
        asyncio.run(_serve(cfg, args.duration, args.report_every))
    except KeyboardInterrupt:
        pass
    return 0


async def _serve(cfg: object, duration: float | None, report_every: float) -> None:
    import asyncio
    import json

    from rotorloc.sim.mock_fc.server import MockFlightController

    async with MockFlightController(cfg) as fc:  # type: ignore[arg-type]
        print(
            f"mock-fc: PX4-like autopilot {fc.config.system_id}/{fc.config.component_id} on udp "
            f"{fc.config.host}:{fc.port}",
            flush=True,
        )
        loop = asyncio.get_running_loop()
        end = None if duration is None else loop.time() + duration
        try:
            while end is None or loop.time() < end:
                step = report_every if report_every > 0 else 1.0
                await asyncio.sleep(step if end is None else max(0.0, min(step, end - loop.time())))
                if report_every > 0 and fc.sink.samples:
                    print(
                        "vision sink:",
                        json.dumps(fc.sink.summary(window_s=report_every)),
                        flush=True,
                    )
        finally:
            print(
                "mock-fc: received",
                fc.stats.received,
                "bad frames",
                fc.stats.bad_frames,
                "| vision sink:",
                json.dumps(fc.sink.summary()),
                flush=True,
            )
