"""`rotorloc demo` (in-process audio) with a logging wrapper around the neural estimator:
per window the rotors' constants relative to the estimator's plan, the estimate, the truth.

    .venv/bin/python reports/neural/demo_probe.py CHECKPOINT PLAN.json OUT.json SECONDS [NOISE_STD]

The estimator runs in a thread of the demo process (not the companion's worker process),
so on a loaded machine more windows are late than in `rotorloc demo`. NOISE_STD: white
noise per 48 kHz microphone sample (the demo's default 0.05 ≈ 20 dB; 0 = none).
"""

import asyncio
import contextlib
import json
import math
import sys
import time

import torch

from rotorloc.companion.capture import InProcessSource
from rotorloc.companion.config import AudioConfig
from rotorloc.companion.daemon import Companion
from rotorloc.companion.demo import DEMO_SCRIPT, INPROCESS_BLOCK, DemoOptions, demo_config, summarize
from rotorloc.models.neural.estimator import NeuralEstimator
from rotorloc.sim.demo.world import SimWorld, WorldConfig

ckpt, plan, out, dur = sys.argv[1], sys.argv[2], sys.argv[3], float(sys.argv[4])
noise = float(sys.argv[5]) if len(sys.argv) > 5 else 0.05
rows = []


class Probe:
    def __init__(self, est, world):
        self.est, self.world, self.name = est, world, est.name

    def estimate(self, signals, phases, az):
        r = self.est.estimate(signals, phases, az)
        ref = self.est.reference_phases() if hasattr(self.est, "reference_phases") else None
        if ref is None or ref.shape[-1] != phases.shape[-1]:
            from rotorloc.sim.phase_loop import realize_phase

            ref = realize_phase(self.est.plan.phase_samples(phases.shape[-1]), math.inf, self.est.plan.period_s).float()
        d = phases[0].double() - ref.double()
        c = torch.atan2(torch.sin(d).mean(-1), torch.cos(d).mean(-1))
        _, pose, _ = self.world.fc.world_snapshot()
        rows.append(
            {
                "t": time.monotonic(),
                "c": c.tolist(),
                "az": float(az[0]),
                "est": r.position_m[0].tolist(),
                "truth": [pose.x_m, pose.y_m, pose.azimuth_rad],
            }
        )
        return r


async def main():
    opts = DemoOptions(duration_s=dur, estimator="neural", checkpoint=ckpt, plan=plan, view="none")
    world = SimWorld(WorldConfig(flight_script=DEMO_SCRIPT, noise_std=noise))
    world.fc.sink.max_age_s = 5.0
    async with world:
        audio = AudioConfig(source="inprocess", block_frames=INPROCESS_BLOCK)
        cfg = demo_config(world.fc.port, opts, audio)
        source = InProcessSource(world.render_host, audio.rate_hz, audio.block_frames)
        torch.set_num_threads(1)
        comp = Companion(cfg, audio_source=source, estimator=Probe(NeuralEstimator.load(ckpt), world))
        t0 = time.monotonic()
        task = asyncio.create_task(comp.run(install_signals=False))
        while time.monotonic() - t0 < dur and not task.done():
            await asyncio.sleep(0.2)
        comp.stop_event.set()
        with contextlib.suppress(Exception):
            await asyncio.wait_for(task, 10.0)
        await asyncio.sleep(0.1)
        s = summarize(world, comp, time.monotonic() - t0, "inprocess")
    json.dump({"summary": s, "windows": rows}, open(out, "w"), indent=0, default=str)
    print(json.dumps(s, indent=1, default=str))


asyncio.run(main())
