"""MAVProxy (PyPI) as a real MAVLink router in front of the mock FC, for tests and benchmarks.

    mock FC ⇄ MAVProxy (--master udpout) ⇄ MAVProxy --out udpout ⇄ companion link (udpin)

One home for how it is found, started (no modules, no console, its state and log in a folder
of the caller's) and stopped.
"""

from __future__ import annotations

import asyncio
import os
import shutil
import signal
import socket
import sys
from pathlib import Path

STOP_GRACE_S = 3.0  # MAVProxy may ignore SIGTERM while its threads run (ECOSYSTEM.md)


def find_mavproxy() -> str | None:
    """`mavproxy.py` beside this interpreter (a venv's bin/) or on PATH; None if neither."""
    return shutil.which("mavproxy.py", path=f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}")


def free_udp_port() -> int:
    """A loopback UDP port free at the time of asking."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


async def start_mavproxy(mavproxy: str, fc_port: int, out_port: int, state_dir: Path) -> asyncio.subprocess.Process:
    """MAVProxy routing the FC at 127.0.0.1:`fc_port` to a companion listening on `out_port`,
    in its own process group (`stop_mavproxy`), quiet, writing only under `state_dir`."""
    return await asyncio.create_subprocess_exec(
        mavproxy,
        f"--master=udpout:127.0.0.1:{fc_port}",
        f"--out=udpout:127.0.0.1:{out_port}",
        "--daemon",
        "--non-interactive",
        "--mav20",
        "--nowait",
        "--default-modules=",
        f"--state-basedir={state_dir}",
        f"--logfile={state_dir / 'mav.tlog'}",
        stdout=asyncio.subprocess.DEVNULL,
        stderr=asyncio.subprocess.DEVNULL,
        cwd=state_dir,
        start_new_session=True,
    )


async def stop_mavproxy(proc: asyncio.subprocess.Process) -> None:
    """SIGTERM to its process group, SIGKILL after STOP_GRACE_S."""
    if proc.returncode is not None:
        return
    os.killpg(proc.pid, signal.SIGTERM)
    try:
        await asyncio.wait_for(proc.wait(), STOP_GRACE_S)
    except TimeoutError:
        os.killpg(proc.pid, signal.SIGKILL)
        await proc.wait()
