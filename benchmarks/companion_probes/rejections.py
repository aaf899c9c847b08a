"""When in the flight the daemon's windows are rejected: `rotorloc demo` on the in-process
source (60 s, the default flight and estimator, no view) with the localizer's debug log caught,
each rejection printed with its flight-world time (the world clock, 0 = the flight's start).

    .venv/bin/python benchmarks/companion_probes/rejections.py [SECONDS]

The default flight (`companion.demo.DEMO_SCRIPT`): hover 0–3 s, yaw 90° 3–23 s, hover 23–25 s,
move 25–29 s, hover 29–31 s, yaw −30° 31–51 s, hover.
"""

from __future__ import annotations

import asyncio
import json
import logging
import sys

from rotorloc.companion.demo import DemoOptions, run_demo


class _Rejections(logging.Handler):
    def __init__(self) -> None:
        super().__init__(logging.DEBUG)
        self.world = None
        self.rows: list[tuple[float, str]] = []

    def emit(self, record: logging.LogRecord) -> None:
        msg = record.getMessage()
        if msg.startswith("window rejected") and self.world is not None:
            self.rows.append((self.world.clock.now(), msg.removeprefix("window rejected: ")))


def main() -> None:
    seconds = float(sys.argv[1]) if len(sys.argv) > 1 else 60.0
    handler = _Rejections()
    log = logging.getLogger("rotorloc.localizer")
    log.addHandler(handler)
    log.setLevel(logging.DEBUG)

    import rotorloc.sim.demo.world as world_mod

    init = world_mod.SimWorld.__init__

    def keep(self, *a, **k):  # the demo builds its own world: remember it for the clock
        init(self, *a, **k)
        handler.world = self

    world_mod.SimWorld.__init__ = keep
    s = asyncio.run(run_demo(DemoOptions(duration_s=seconds, audio="inprocess", view="none")))
    print(json.dumps({k: s.get(k) for k in ("estimates_published", "rms_error_xy_m", "windows_rejected")}))
    for t, why in handler.rows:
        print(f"{t:6.1f} s  {why}")


if __name__ == "__main__":  # the estimator worker is a spawned process: it re-imports this module
    main()
