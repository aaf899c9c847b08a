"""Training: loss decreases, aggregation stage, CLI, DDP over 2 gloo CPU processes."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from rotorloc.models.neural.config import load_train_config
from rotorloc.models.neural.schedule import paper_schedule
from rotorloc.models.neural.train import _step, build

TINY = load_train_config("configs/train/tiny.toml")
ROOT = Path(__file__).resolve().parent.parent


def test_a_few_steps_on_one_batch_reduce_the_loss():
    from rotorloc.models.harness import simulate_windows

    cfg, joint, _, splits = build(TINY)
    pos = torch.as_tensor(splits["train"][:4], dtype=torch.float32)
    az = torch.tensor([0.0, 1.0, 2.0, 3.0])
    with torch.no_grad():  # one batch, simulated once: the network must fit it
        sig, ph = simulate_windows(joint.st, pos, az, joint.plan.samples(1024))
    target = joint.localizer.to_relative(pos)
    opt = torch.optim.Adam(joint.localizer.parameters(), lr=1e-2)
    losses = []
    for _ in range(15):
        loss = (joint.localizer(sig, ph, az) - target).square().sum(-1).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert min(losses[-3:]) < 0.3 * losses[0], losses


def test_training_step_reaches_the_phase_plan():
    cfg, joint, opt, splits = build(TINY)
    stage = paper_schedule(cfg)[4]  # joint: every rotor's phases learn
    gen = torch.Generator().manual_seed(5)
    loss, terms = _step(joint, joint, stage, cfg, 2, splits["train"], gen, None)
    loss.backward()
    assert "penalty" in terms
    assert (joint.plan.beta.grad.abs().sum(1) > 0).all()


def test_training_positions_are_disjoint_from_validation_and_test():
    _, _, _, splits = build(TINY)
    keys = [{tuple(p) for p in splits[k].round(6).tolist()} for k in ("train", "val", "test")]
    assert not (keys[0] & keys[1]) and not (keys[0] & keys[2]) and not (keys[1] & keys[2])
    assert len(keys[0]) == round(0.8 * 63 * 63)


def test_cli_trains_and_writes_metrics_and_a_feasible_plan(tmp_path):
    from rotorloc.companion.cli import main

    out = tmp_path / "run"
    assert main(["train", "--config", str(ROOT / "configs/train/tiny.toml"), "--out", str(out), "--quiet"]) == 0
    lines = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert [x["stage"] for x in lines] == ["rotor0", "rotor1", "rotor2", "rotor3", "joint", "frozen", "aggregate"]
    assert all(x["val_rms_m"] > 0 for x in lines)
    from rotorloc.sim.limits import check_plan
    from rotorloc.sim.phase_plan import PhasePlan

    assert check_plan(PhasePlan.load(out / "plan.json")) == []
    assert main(["train", "--config", str(tmp_path / "missing.toml"), "--out", str(out)]) == 2


DDP_WORKER = """
import sys, torch
from safetensors.torch import save_file
from rotorloc.models.neural.config import load_train_config
from rotorloc.models.neural import train as T
built = {}
orig = T.build
def build(cfg, device="cpu"):
    built["v"] = orig(cfg, device)
    return built["v"]
T.build = build
T.train(load_train_config("configs/train/tiny.toml"), sys.argv[1], progress=False, max_epochs=2)
import torch.distributed as dist
joint = built["v"][1]
# Parameters only: DDP broadcasts rank 0's buffers (running input statistics) at each
# forward, so after the last step each rank holds its own last update of them.
state = {k: v.detach().contiguous() for k, v in joint.localizer.named_parameters()}
state["beta"] = joint.plan.beta.detach().clone()
save_file(state, f"{sys.argv[1]}/rank{dist.get_rank()}.safetensors")
"""


def test_ddp_two_gloo_processes_stay_in_sync(tmp_path):
    from safetensors.torch import load_file

    script = tmp_path / "worker.py"
    script.write_text(DDP_WORKER)
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--nproc_per_node",
        "2",
        "--master_port",
        "29517",
        str(script),
        str(tmp_path / "run"),
    ]
    res = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr[-3000:]
    r0 = load_file(str(tmp_path / "run" / "rank0.safetensors"))
    r1 = load_file(str(tmp_path / "run" / "rank1.safetensors"))
    for k in r0:
        torch.testing.assert_close(r0[k], r1[k], msg=k)
    assert (tmp_path / "run" / "checkpoint.json").exists()
    meta = json.loads((tmp_path / "run" / "checkpoint.json").read_text())
    assert meta["epoch"] == 2


def test_network_trains_from_an_hdf5_dataset_at_training_positions_only(tmp_path):
    import numpy as np
    from rotorloc.models.neural.data import HDF5Windows
    from rotorloc.models.neural.train import train
    from rotorloc.sim.config import load_scene
    from rotorloc.sim.dataset import merge_shards, write_shards

    _, _, _, splits = build(TINY)
    poses = np.array([[*splits["train"][0], 0.0], [*splits["train"][1], 1.0], [*splits["test"][0], 2.0]])
    path = tmp_path / "d.h5"
    write_shards(load_scene("reference"), poses, path, shard_size=8, progress=False)
    merge_shards(path, 1)
    windows = HDF5Windows(str(path), splits["train"])
    assert windows.index.tolist() == [0, 1]  # the test position's window is never drawn
    cfg = dataclasses.replace(
        TINY, source="hdf5", dataset_path=str(path), rotor_cycle_epochs=0, joint_epochs=0, aggregate_epochs=0
    )
    metrics = train(cfg, tmp_path / "run", progress=False)
    assert metrics["stage"] == "frozen" and metrics["mse_rel2"] > 0
    bad = dataclasses.replace(cfg, joint_epochs=1)
    with pytest.raises(ValueError, match="phases cannot learn from stored windows"):
        train(bad, tmp_path / "run2", progress=False)
