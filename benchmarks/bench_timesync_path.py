"""Can PX4 sync to the companion over this path? TIMESYNC round trips seen by the mock's PX4
Timesync model, direct and through MAVProxy.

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
import statistics
import tempfile
from pathlib import Path

from rotorloc.companion.mavlink.link import FlightControllerLink, LinkConfig
from rotorloc.sim.mock_fc.mavproxy import find_mavproxy, free_udp_port, start_mavproxy, stop_mavproxy
from rotorloc.sim.mock_fc.server import MockFcConfig, MockFlightController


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
            mavproxy = find_mavproxy()
            if mavproxy is None:
                return {"skipped": "mavproxy.py not found"}
            out = free_udp_port()
            proc = await start_mavproxy(mavproxy, fc.port, out, Path(tempfile.mkdtemp()))
            url = f"udpin://127.0.0.1:{out}"
        try:
            async with FlightControllerLink(LinkConfig(url)) as link:
                await link.wait_connected(20.0)
                await asyncio.sleep(seconds)
        finally:
            if proc is not None:
                await stop_mavproxy(proc)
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
