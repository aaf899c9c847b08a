"""MAVProxy (PyPI) as a real MAVLink router between the mock FC and the companion link.

mock FC ⇄ MAVProxy (--master udpout) ⇄ MAVProxy --out udpout ⇄ companion link (udpin).
MAVProxy parses with its own dialect and forwards the project messages it does not know.
"""

from __future__ import annotations

import asyncio
import os
import shutil
import signal
import socket
import sys
from pathlib import Path

import pytest
from _mavlink_harness import run
from rotorloc.companion.mavlink.link import FlightControllerLink, LinkConfig
from rotorloc.companion.mavlink.plan_client import PlanClient
from rotorloc.sim.mock_fc.server import MockFcConfig, MockFlightController
from rotorloc.sim.presets import slow_sine

MAVPROXY = shutil.which(
    "mavproxy.py", path=f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}"
)
pytestmark = pytest.mark.skipif(
    MAVPROXY is None,
    reason="MAVProxy not installed (make setup installs it: pip install --no-deps mavproxy)",
)


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


async def _stop(proc: asyncio.subprocess.Process) -> None:
    # MAVProxy may ignore SIGTERM while its threads run (ECOSYSTEM.md): SIGKILL after 3 s.
    if proc.returncode is not None:
        return
    os.killpg(proc.pid, signal.SIGTERM)
    try:
        await asyncio.wait_for(proc.wait(), 3.0)
    except TimeoutError:
        os.killpg(proc.pid, signal.SIGKILL)
        await proc.wait()


def test_companion_flies_a_plan_through_mavproxy(tmp_path: Path) -> None:
    async def scenario() -> None:
        async with MockFlightController(MockFcConfig()) as fc:
            out_port = _free_udp_port()
            proc = await asyncio.create_subprocess_exec(
                str(MAVPROXY),
                f"--master=udpout:127.0.0.1:{fc.port}",
                f"--out=udpout:127.0.0.1:{out_port}",
                "--daemon",
                "--non-interactive",
                "--mav20",
                "--nowait",
                "--default-modules=",
                f"--state-basedir={tmp_path}",
                f"--logfile={tmp_path / 'mav.tlog'}",
                stdout=asyncio.subprocess.DEVNULL,
                stderr=asyncio.subprocess.DEVNULL,
                cwd=tmp_path,
                start_new_session=True,
            )
            try:
                async with FlightControllerLink(
                    LinkConfig(f"udpin://127.0.0.1:{out_port}")
                ) as link:
                    await link.wait_connected(20.0)
                    phase = await link.recv(
                        "ROTORLOC_ROTOR_PHASE", 3.0
                    )  # unknown to MAVProxy, forwarded
                    assert phase.valid == 0b1111
                    ack = await PlanClient(link, ack_timeout_s=1.0).fly(slow_sine(), plan_id=3)
                    assert ack.accepted, ack
                    assert fc.contract.active_plan_id == 3
                    # The FC saw the companion's own ids through the router.
                    assert fc.contract.owner == (link.config.system_id, link.config.component_id)
                    assert link.stats.bad_frames == 0 and fc.stats.bad_frames == 0
            finally:
                await _stop(proc)

    run(scenario(), 45)
