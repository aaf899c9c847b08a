"""Speed of the neural localizer: batch-1 inference latency and one training step.

    .venv/bin/python benchmarks/bench_neural.py [--sizes small,paper] [--threads 1] [--shipped]

Train step = forward + backward + Adam. "network" times it on windows simulated once;
"joint" includes simulating fresh windows from the phase plan and back-propagating into
it (what `rotorloc train` does in the single-rotor and joint stages). Prints one JSON line
per measurement. Goal: ≤ 20 ms per window at batch 1 for `small`.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time

import torch
from rotorloc.models.harness import simulate_windows
from rotorloc.models.neural.config import NET_PRESETS, TrainConfig
from rotorloc.models.neural.schedule import paper_schedule
from rotorloc.models.neural.train import _step, build
from rotorloc.sim.constants import PERIOD_SAMPLES


def _median_ms(fn, repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(1000 * (time.perf_counter() - t0))
    return statistics.median(times)


def bench(size: str, batch: int, repeats: int) -> list[dict]:
    cfg, joint, opt, splits = build(TrainConfig(name=size, net=NET_PRESETS[size]))
    net = joint.localizer
    pos = torch.as_tensor(splits["train"][:batch], dtype=torch.float32)
    az = torch.linspace(0, 6, batch)
    with torch.no_grad():
        sig, ph = simulate_windows(joint.st, pos, az, joint.plan.samples(PERIOD_SAMPLES))
    rows = []
    net.eval()
    with torch.no_grad():
        ms = _median_ms(lambda: net(sig[:1], ph[:1], az[:1]), repeats)
    rows.append({"size": size, "what": "inference batch 1", "ms": ms})
    net.train()
    target = net.to_relative(pos)

    def network_step() -> None:
        loss = (net(sig, ph, az) - target).square().sum(-1).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()

    rows.append(
        {
            "size": size,
            "what": f"network train step batch {batch}",
            "ms": _median_ms(network_step, repeats),
        }
    )
    stage = paper_schedule(cfg)[4]  # joint: every rotor's phases learn
    gen = torch.Generator().manual_seed(0)

    def joint_step() -> None:
        loss, _ = _step(joint, joint, stage, cfg, batch, splits["train"], gen, None)
        opt.zero_grad()
        loss.backward()
        opt.step()

    rows.append(
        {
            "size": size,
            "what": f"joint train step batch {batch} (simulation included)",
            "ms": _median_ms(joint_step, max(2, repeats // 4)),
        }
    )
    return rows


def bench_shipped(repeats: int) -> dict:
    """The shipped estimator at batch 1, as the companion calls it (alignment included)."""
    from rotorloc.models.neural.estimator import NeuralEstimator
    from rotorloc.sim.scene import Scene

    est = NeuralEstimator.load()
    st = Scene().tensors(torch.float32)
    pos, az = torch.tensor([[2.0, 2.5]]), torch.tensor([0.7])
    with torch.no_grad():
        sig, ph = simulate_windows(st, pos, az, est.commanded_phases(PERIOD_SAMPLES))
    ms = _median_ms(lambda: est.estimate(sig, ph, az), repeats)
    return {"size": "shipped " + est.name, "what": "estimate batch 1", "ms": ms}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", default="small,paper")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--repeats", type=int, default=20)
    p.add_argument("--shipped", action="store_true", help="only the shipped estimator's batch-1 latency")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    env = {
        "machine": platform.processor() or platform.machine(),
        "cpus": os.cpu_count(),
        "threads": args.threads,
        "torch": torch.__version__,
        "load_avg_1min": os.getloadavg()[0],
    }
    if args.shipped:
        print(json.dumps({**bench_shipped(args.repeats), **env}), flush=True)
        return
    for size in args.sizes.split(","):
        batch = args.batch if size != "paper" else min(args.batch, 4)
        repeats = args.repeats if size != "paper" else 3
        for row in bench(size, batch, repeats):
            print(json.dumps({**row, **env}), flush=True)


if __name__ == "__main__":
    main()
