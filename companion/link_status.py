"""`rotorloc link-status`: connect to the flight controller and report what the link sees.

For bring-up on a real vehicle: the autopilot's HEARTBEAT, the measured rate of each
message, the TIMESYNC clock estimate (offset, drift, their σ, round trip), PX4's own TIMESYNC
side (how many of its requests were answered inside its round-trip gate, and whether that is
enough for it to stamp our estimates: `mavlink/fc_timesync.py`) and the link's error counters,
after listening for a few seconds.
"""

from __future__ import annotations

import asyncio
import math
from typing import Any

from rotorloc.companion.mavlink.fc_timesync import SYNCED_AFTER_ANSWERS
from rotorloc.companion.mavlink.link import FlightControllerLink, LinkConfig


async def link_status(cfg: LinkConfig, seconds: float, connect_timeout_s: float) -> dict[str, Any]:
    """Listen for `seconds` after the first FC heartbeat; return a JSON-able report."""
    async with FlightControllerLink(cfg) as link:
        await link.wait_connected(connect_timeout_s)
        hb = link.last_heartbeat
        before = dict(link.stats.by_type)
        t0 = link.now()
        await asyncio.sleep(seconds)
        span = link.now() - t0
        d = link.dialect
        rates = {name: round((n - before.get(name, 0)) / span, 2) for name, n in sorted(link.stats.by_type.items())}
        est = link.clock_map.estimate()
        clock = None
        if est is not None:
            clock = {
                "fc_minus_local_s": est.offset_s,
                "offset_sigma_us": est.offset_sigma_s * 1e6,
                "drift_ppm": est.drift_ppm,
                "drift_sigma_ppm": est.drift_sigma * 1e6 if math.isfinite(est.drift_sigma) else None,
                "rtt_median_us": est.rtt_median_s * 1e6,
                "samples": est.n_samples,
            }
        return {
            "url": cfg.url,
            "autopilot": d.enums["MAV_AUTOPILOT"][hb.autopilot].name,
            "vehicle_type": d.enums["MAV_TYPE"][hb.type].name,
            "system_status": d.enums["MAV_STATE"][hb.system_status].name,
            "rates_hz": rates,
            "clock": clock,
            "px4_timesync": {
                "answered_in_gate": link.fc_timesync.answered_in_gate,
                "needed": SYNCED_AFTER_ANSWERS,
                "synced": link.fc_synced,  # PX4 converts our vision usec (else: stamps on arrival)
            },
            "stats": {k: v for k, v in vars(link.stats).items() if k != "by_type"},
        }
