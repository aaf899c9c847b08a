"""MAVLink link and mock-FC numbers on loopback: dialect build, TIMESYNC, vision latency, rates.

    .venv/bin/python benchmarks/bench_mavlink.py

Prints one JSON object; results with machine and date go to benchmarks/RESULTS_mavlink.md.
"""

from __future__ import annotations

import asyncio
import json
import platform
import tempfile
import time
from pathlib import Path

import numpy as np
from rotorloc.companion.mavlink.link import FlightControllerLink, LinkConfig
from rotorloc.sim.mavlink_dialect import DIALECT_XML
from rotorloc.sim.mavlink_dialect.build import build_dialect
from rotorloc.sim.mock_fc.server import DEFAULT_RATES_HZ, MockFcConfig, MockFlightController


def dialect_build_s() -> tuple[float, float]:
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        build_dialect(DIALECT_XML, cache_dir=Path(tmp))
        cold = time.perf_counter() - t0
        t0 = time.perf_counter()
        build_dialect(DIALECT_XML, cache_dir=Path(tmp))
        return cold, time.perf_counter() - t0


async def link_numbers(seconds: float = 5.0) -> dict[str, float]:
    rates = dict(DEFAULT_RATES_HZ, ROTORLOC_ROTOR_PHASE=200.0, ESC_STATUS=50.0)
    async with MockFlightController(MockFcConfig(rates_hz=rates, fc_drift_ppm=50.0)) as fc:
        cfg = LinkConfig(f"udpout://127.0.0.1:{fc.port}", timesync_rate_hz=10.0)
        async with FlightControllerLink(cfg) as link:
            await link.wait_connected(3.0)
            cpu0, wall0 = time.process_time(), time.perf_counter()
            n0 = link.stats.by_type.get("ROTORLOC_ROTOR_PHASE", 0)
            end = wall0 + seconds
            while time.perf_counter() < end:  # vision estimates at 20 Hz, stamped "now"
                fc_now, _ = link.clock_map.local_to_fc(link.now()) if link.clock_map.n_samples else (0, 0)
                link.send(link.mav.vision_position_estimate_encode(int(fc_now * 1e6), 2.5, 2.5, -1.2, 0, 0, 0))
                await asyncio.sleep(0.05)
            wall = time.perf_counter() - wall0
            est = link.clock_map.estimate()
            sink = fc.sink.summary()
            lat = np.array([s.latency_s for s in fc.sink.samples if s.stamp_valid])
            return {
                "rotor_phase_rate_hz_at_200": (link.stats.by_type["ROTORLOC_ROTOR_PHASE"] - n0) / wall,
                "timesync_rtt_median_us": est.rtt_median_s * 1e6,
                "clock_offset_sigma_us": est.offset_sigma_s * 1e6,
                "drift_ppm_est_vs_50": est.drift_ppm,
                "drift_sigma_ppm": est.drift_sigma * 1e6,
                "vision_latency_mean_us": float(lat.mean() * 1e6),
                "vision_latency_p95_us": float(np.percentile(lat, 95) * 1e6),
                "vision_rate_hz": sink["rate_hz"],
                "cpu_fraction_mock_plus_link": (time.process_time() - cpu0) / wall,
            }


def main() -> None:
    cold, warm = dialect_build_s()
    out = {
        "machine": platform.machine(),
        "python": platform.python_version(),
        "dialect_build_cold_s": cold,
        "dialect_build_cached_s": warm,
    }
    out.update(asyncio.run(link_numbers()))
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
