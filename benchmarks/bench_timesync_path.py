"""Can PX4 sync to the companion over this path? TIMESYNC round trips seen by the mock's PX4
Timesync model, direct and through MAVProxy (issue 15).

    PATH=/work/main/.venv/bin:$PATH .venv/bin/python benchmarks/bench_timesync_path.py

For each path: how many of PX4's TIMESYNC requests came back answered within `--seconds`,
how many its filter accepted (round trip < 10 ms, Timesync.hpp MAX_RTT_SAMPLE), the round-trip
deciles, and whether it converged (500 accepted). Prints one JSON object; results with
machine, date and load go to benchmarks/RESULTS_mavlink.md.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import shutil
import signal
import socket
import statistics
import sys
import tempfile
from pathlib import Path

from rotorloc.companion.mavlink.link import FlightControllerLink, LinkConfig
from rotorloc.sim.mock_fc.server import MockFcConfig, MockFlightController


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


async def measure(via_mavproxy: bool, seconds: float) -> dict[str, object]:
    async with MockFlightController(MockFcConfig()) as fc:
        rtts_us: list[int] = []
        update = fc.timesync.update

        def recording_update(now_us: int, remote_ns: int, originate_ns: int) -> None:
            rtts_us.append(now_us - originate_ns // 1000)
            update(now_us, remote_ns, originate_ns)

        fc.timesync.update = recording_update  # type: ignore[method-assign]
        proc = None
        url = f"udpout://127.0.0.1:{fc.port}"
        if via_mavproxy:
            search = f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"
            mavproxy = shutil.which("mavproxy.py", path=search)
            if mavproxy is None:
                return {"skipped": "mavproxy.py not found"}
            out = _free_udp_port()
            tmp = tempfile.mkdtemp()
            proc = await asyncio.create_subprocess_exec(
                mavproxy,
                f"--master=udpout:127.0.0.1:{fc.port}",
                f"--out=udpout:127.0.0.1:{out}",
                "--daemon",
                "--non-interactive",
                "--mav20",
                "--nowait",
                "--default-modules=",
                f"--state-basedir={tmp}",
                f"--logfile={tmp}/mav.tlog",
                stdout=asyncio.subprocess.DEVNULL,
                stderr=asyncio.subprocess.DEVNULL,
                cwd=tmp,
                start_new_session=True,
            )
            url = f"udpin://127.0.0.1:{out}"
        try:
            async with FlightControllerLink(LinkConfig(url)) as link:
                await link.wait_connected(20.0)
                await asyncio.sleep(seconds)
        finally:
            if proc is not None:
                os.killpg(proc.pid, signal.SIGKILL)
                await proc.wait()
        st = fc.timesync.stats
        deciles = statistics.quantiles(rtts_us, n=10) if len(rtts_us) >= 2 else []
        return {
            "answers": len(rtts_us),
            "accepted": st.accepted,
            "refused_rtt": st.high_rtt,
            "converged": fc.timesync.converged,
            "rtt_deciles_ms": [round(x / 1000, 2) for x in deciles],
        }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=6.0)
    args = ap.parse_args()
    out = {
        "load_average": os.getloadavg(),
        "direct": asyncio.run(measure(False, args.seconds)),
        "mavproxy": asyncio.run(measure(True, args.seconds)),
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
