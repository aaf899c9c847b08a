"""Checks that fail in a second with one line instead of a traceback a minute later.

Run by the commands before they import torch or open anything: the link target (a serial
device that is there and ours to open, a host name that resolves) and the input files.
"""

from __future__ import annotations

import errno
import os
import socket
from pathlib import Path

from rotorloc.companion.exit_codes import CliError, ExitCode, Unavailable


def check_link_url(url: str, what: str = "link.url") -> None:
    """A link URL that parses and points at something that exists (CliError/Unavailable)."""
    from rotorloc.companion.mavlink.urls import parse_url

    try:
        target = parse_url(url)
    except ValueError as exc:
        raise CliError(f"{what}: {exc}") from None
    if target.kind == "serial":
        check_serial_device(target.device, what)
        return
    host, port = target.device.split(":")[1:]
    try:
        socket.getaddrinfo(host, int(port), type=socket.SOCK_DGRAM)
    except socket.gaierror as exc:
        raise Unavailable(f"{what} {url!r}: host name {host!r} does not resolve ({exc.strerror})") from None


def check_serial_device(path: str, what: str = "link.url") -> None:
    """The flight controller's serial port exists and this user may open it."""
    if not os.path.exists(path):
        present = sorted(str(p) for pattern in ("ttyACM*", "ttyUSB*") for p in Path("/dev").glob(pattern))
        seen = f"; present: {', '.join(present)}" if present else "; no /dev/ttyACM* or /dev/ttyUSB* is present"
        raise Unavailable(f"{what}: serial device {path} does not exist (is the flight controller connected?){seen}")
    if not os.access(path, os.R_OK | os.W_OK):
        raise CliError(
            f"{what}: no permission to open serial device {path} (add the user to the dialout group)",
            ExitCode.USAGE,
        )


def check_udp_port_free(host: str, port: int, what: str) -> None:
    """A UDP port we are about to bind is not taken by another process."""
    if port == 0:
        return
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind((host, port))
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                raise Unavailable(f"{what}: UDP port {host}:{port} is already in use (another mock-fc?)") from None
            raise CliError(f"{what}: cannot bind UDP {host}:{port}: {exc.strerror}") from None


def check_tcp_port_free(host: str, port: int, what: str) -> None:
    """A TCP port a server (the web viewer) is about to listen on is free."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as servers do: TIME_WAIT is free
        try:
            s.bind((host, port))
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                raise Unavailable(f"{what}: TCP port {port} is already in use (choose another)") from None
            raise CliError(f"{what}: cannot listen on TCP {host}:{port}: {exc.strerror}") from None
