"""Joint training of the localizer and the phase plan (paper §VI-C) — one explicit loop.

Each step draws fresh poses at training positions, simulates their windows through the
differentiable forward model from the current plan (so ∂loss/∂β reaches the phases),
injects phase and sensor noise, and updates the network (always) and the phase rows the
schedule leaves trainable. Single process or DistributedDataParallel under `torchrun`
(gloo on CPU, nccl on GPU); the global batch is split across ranks.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from rotorloc.models.aggregation import geometric_median
from rotorloc.models.harness import simulate_windows
from rotorloc.models.neural import checkpoint as ckpt
from rotorloc.models.neural.config import TrainConfig, train_config_from_dict
from rotorloc.models.neural.data import (
    HDF5Windows,
    allowed_heights,
    epoch_generator,
    rotor_offsets,
    sample_heights,
    sample_poses,
    sample_snr,
    simulate_offset_windows,
    split_grid,
)
from rotorloc.models.neural.network import Localizer
from rotorloc.models.neural.plan_param import PlanParameter, equalize_rates_, initial_plan
from rotorloc.models.neural.schedule import Stage, paper_schedule, phase_lr, stage_at
from rotorloc.sim.config import load_scene
from rotorloc.sim.penalties import physical_penalty
from rotorloc.sim.scene import Scene, SceneTensors
from torch import nn


class JointModel(nn.Module):
    """Phase plan → forward model → localizer, as one module (so DDP syncs β too)."""

    def __init__(
        self,
        localizer: Localizer,
        plan: PlanParameter,
        st: SceneTensors,
        random_offsets: bool = False,
        offset_spread: float = math.pi,
    ) -> None:
        super().__init__()
        self.localizer, self.plan, self.st = localizer, plan, st
        self.random_offsets = random_offsets  # per-window rotor constants (companion)
        self.offset_spread = offset_spread

    def forward(
        self,
        positions: torch.Tensor,
        azimuths: torch.Tensor,
        sensor_snr: Any,
        phase_snr: Any,
        generator: torch.Generator,
        train_phases: bool,
        signals: torch.Tensor | None = None,
        dataset_phases: torch.Tensor | None = None,
        height_in: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """→ predicted positions (B, 2) in relative units; 3-D: positions (B, 3) in metres
        with heights, `height_in` (B, 2) the barometer input, (B, 3) out."""
        if signals is None:
            cmd = self.plan.samples(self.st.scene.period_samples)  # (R, N)
            cmd = cmd if train_phases else cmd.detach()
            if self.random_offsets:  # the shafts' constants are arbitrary: (B, R, 1) added
                off = rotor_offsets(len(positions), cmd.shape[0], generator, cmd.dtype, self.offset_spread)
                signals, realized = simulate_offset_windows(
                    self.st, positions, azimuths, cmd, off, sensor_snr, phase_snr, generator
                )
            else:
                signals, realized = simulate_windows(
                    self.st, positions, azimuths, cmd, sensor_snr, phase_snr, generator
                )  # (B, M, T), (B, R, N)
        else:  # HDF5 windows: the modulation is the dataset's
            from rotorloc.sim.noise import add_sensor_noise
            from rotorloc.sim.phase_loop import realize_phase

            cmd = dataset_phases.expand(len(signals), *dataset_phases.shape)
            realized = realize_phase(cmd, phase_snr, self.st.scene.period_s, generator=generator)
            if isinstance(sensor_snr, torch.Tensor) or math.isfinite(sensor_snr):
                signals = add_sensor_noise(signals, sensor_snr, generator)
        ref = None
        if self.localizer.cfg.align_common_offset:  # the plan as flown, without noise or constants
            ref = realize_phase_ref(self.plan.samples(self.st.scene.period_samples).detach(), self.st.scene.period_s)
        return self.localizer(signals, realized.to(signals.dtype), azimuths, ref, height_in)


def realize_phase_ref(commanded: torch.Tensor, period_s: float) -> torch.Tensor:
    """The shaft-angle loop's noise-free steady state of a commanded plan (R, N)."""
    from rotorloc.sim.phase_loop import realize_phase

    return realize_phase(commanded, math.inf, period_s)


def resolve_config(cfg: TrainConfig, scene: Scene) -> TrainConfig:
    """Fix the relative-unit frame (origin, span) of the network from the scene's grid; in a
    3-D room also the height output's (from `height_m`, by default the allowed heights)."""
    grid = split_grid(scene, cfg.n_side, cfg.margin_m, cfg.split_fractions, cfg.split_seed)
    allpos = np.concatenate(list(grid.values()))
    lo, span = allpos.min(0), float((allpos.max(0) - allpos.min(0)).max())
    net = dataclasses.replace(
        cfg.net,
        origin_m=(float(lo[0]), float(lo[1])),
        span_m=span,
        n_rotors=scene.drone.n_rotors,
        phase_samples=scene.period_samples,
    )
    if not scene.room.is_3d:
        if cfg.height_m is not None:
            raise ValueError(f"height_m {cfg.height_m}: scene {cfg.scene!r} is a 2-D room (no heights)")
        return dataclasses.replace(cfg, net=net)
    heights = cfg.height_m or allowed_heights(scene)
    floor, ceiling = scene.room.floor_m, scene.room.ceiling_m
    if not floor < heights[0] < heights[1] < ceiling:
        raise ValueError(f"height_m {heights}: must lie between the floor {floor} m and the ceiling {ceiling} m")
    span = round(heights[1] - heights[0], 9)  # 2.7 − 0.3 is 2.4000000000000004 in binary
    net = dataclasses.replace(net, height_output=True, z_origin_m=heights[0], z_span_m=span)
    return dataclasses.replace(cfg, net=net, height_m=heights)


def _dist() -> tuple[int, int]:
    if int(os.environ.get("WORLD_SIZE", "1")) > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    if dist.is_initialized():
        return dist.get_rank(), dist.get_world_size()
    return 0, 1


@torch.no_grad()
def validate(model: JointModel, positions: np.ndarray, cfg: TrainConfig) -> dict[str, float]:
    """RMS error (m, relative) on fixed poses of the val positions (noise: range midpoint)."""
    gen = torch.Generator().manual_seed(cfg.seed + 99)
    n = min(cfg.val_windows, 4 * len(positions))
    mid = [None if r is None else torch.full((n,), 0.5 * (r[0] + r[1])) for r in (cfg.sensor_snr_db, cfg.phase_snr_db)]
    pos, az = sample_poses(positions, n, 1, gen)
    h = None
    if cfg.net.height_output:  # drawn after the 2-D draws: 2-D validation is as before
        pos, h = sample_heights(cfg, pos, 1, gen)
    was_training = model.training
    model.eval()  # frozen input statistics: validation windows must not move them
    err = []
    for i in range(0, n, 32):
        s = [math.inf if m is None else m[i : i + 32] for m in mid]
        hi = None if h is None else h[i : i + 32]
        pred = model(pos[i : i + 32], az[i : i + 32], s[0], s[1], gen, False, height_in=hi)
        err.append(model.localizer.to_metres(pred) - pos[i : i + 32])
    model.train(was_training)
    e = torch.cat(err)
    rms = float(e[:, :2].square().sum(-1).mean().sqrt())  # horizontal
    out = {"val_rms_m": rms, "val_rms_rel": rms / cfg.net.span_m}
    if cfg.net.height_output:
        out["val_rms_z_m"] = float(e[:, 2].square().mean().sqrt())
    return out


def _tensors(model: JointModel, opt: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], dict]:
    tensors = {f"model/{k}": v for k, v in model.localizer.state_dict().items()}
    tensors["plan/beta"] = model.plan.beta.detach()
    tensors["plan/offset_rad"] = model.plan.offset_rad
    opt_tensors, opt_meta = ckpt.optimizer_tensors(opt)
    return {**tensors, **opt_tensors}, opt_meta


def build(cfg: TrainConfig, device: str = "cpu") -> tuple[TrainConfig, JointModel, torch.optim.Optimizer, dict]:
    """Resolved config, model (plan initialised from the preset), Adam with the two paper lrs."""
    scene = load_scene(cfg.scene)
    cfg = resolve_config(cfg, scene)
    torch.manual_seed(cfg.seed)
    beta, offset = initial_plan(cfg.init_modulation, cfg.net.n_rotors, cfg.n_harmonics)
    model = JointModel(
        Localizer(cfg.net),
        PlanParameter(beta, offset, scene.period_s),
        scene.tensors(torch.float32, device),
        cfg.random_rotor_offsets,
        cfg.rotor_offset_spread_rad,
    ).to(device)
    opt = torch.optim.Adam(
        [
            {"params": list(model.localizer.parameters()), "lr": cfg.network_lr},
            {"params": [model.plan.beta], "lr": cfg.phase_lr},
        ]
    )
    splits = split_grid(scene, cfg.n_side, cfg.margin_m, cfg.split_fractions, cfg.split_seed)
    return cfg, model, opt, splits


def stored_config(meta: dict, directory: Path) -> dict:
    """A checkpoint's training config, fields added since it was written at their defaults."""
    return train_config_from_dict(meta.get("config", {}), str(Path(directory) / ckpt.META)).to_dict()


def restore(directory: Path, cfg: TrainConfig, model: JointModel, opt: torch.optim.Optimizer) -> dict:
    """Load a training checkpoint into model and optimizer; its config must equal cfg."""
    tensors, meta = ckpt.read_checkpoint(directory)
    ckpt.check_config(stored_config(meta, directory), cfg.to_dict(), "training config", str(directory))
    ckpt.load_module_state(model.localizer, tensors, "model/", str(directory))
    with torch.no_grad():
        model.plan.beta.copy_(tensors["plan/beta"])
        model.plan.offset_rad.copy_(tensors["plan/offset_rad"])
    ckpt.load_optimizer(opt, tensors, meta["optim"])
    return meta


def initialize_from(directory: Path, cfg: TrainConfig, model: JointModel) -> None:
    """Network weights (input statistics included) and plan of another run; its network
    config must equal cfg.net (the optimizer starts afresh)."""
    tensors, meta = ckpt.read_checkpoint(directory)
    stored = stored_config(meta, directory)["net"]
    ckpt.check_config(stored, cfg.to_dict()["net"], "network config", str(directory))
    ckpt.load_module_state(model.localizer, tensors, "model/", str(directory))
    with torch.no_grad():
        model.plan.beta.copy_(tensors["plan/beta"])
        model.plan.offset_rad.copy_(tensors["plan/offset_rad"])


def sensor_snr_range(cfg: TrainConfig, epoch: int) -> tuple[float, float] | None:
    """The sensor-SNR range (dB) of `epoch` (0-based): `cfg.sensor_snr_db` raised by
    `sensor_snr_ramp_db` at epoch 0, linearly less each epoch, reached at `sensor_snr_ramp_epochs`."""
    if cfg.sensor_snr_db is None or cfg.sensor_snr_ramp_epochs <= 0:
        return cfg.sensor_snr_db
    shift = cfg.sensor_snr_ramp_db * max(0.0, 1.0 - epoch / cfg.sensor_snr_ramp_epochs)
    return (cfg.sensor_snr_db[0] + shift, cfg.sensor_snr_db[1] + shift)


def _step(
    model: nn.Module,
    joint: JointModel,
    stage: Stage,
    cfg: TrainConfig,
    local_batch: int,
    train_pos: np.ndarray,
    gen: torch.Generator,
    hdf5: HDF5Windows | None,
    epoch: int = 0,
) -> tuple[torch.Tensor, dict]:
    j = cfg.aggregate_azimuths if stage.aggregate else 1
    n_pos = max(1, local_batch // j)
    sensor = sample_snr(sensor_snr_range(cfg, epoch), n_pos * j, gen)
    phase = sample_snr(cfg.phase_snr_db, n_pos * j, gen)
    if hdf5 is None:
        pos, az = sample_poses(train_pos, n_pos, j, gen)
        h = None
        if cfg.net.height_output:  # 3-D: a height per position, the barometer per window
            pos, h = sample_heights(cfg, pos, j, gen)
        pred = model(pos, az, sensor, phase, gen, bool(stage.trainable_rotors), height_in=h)
    else:
        sig, pos, az = hdf5.batch(n_pos * j, gen)
        pred = model(pos, az, sensor, phase, gen, False, sig, hdf5.phases)
    target = joint.localizer.to_relative(pos)  # (B, 2), 3-D (B, 3): the loss is over x, y, z
    if stage.aggregate:  # train through the geometric median (paper §VII)
        d = target.shape[-1]
        pred, target = (
            geometric_median(pred.reshape(n_pos, j, d)),
            target.reshape(n_pos, j, d)[:, 0],
        )
    mse = (pred - target).square().sum(-1).mean()
    loss, terms = mse, {"mse_rel2": float(mse.detach())}
    if stage.trainable_rotors:
        pen = physical_penalty(joint.plan.beta.double()).total.float()
        loss = loss + cfg.penalty_scale * pen
        terms["penalty"] = float(pen.detach())
    return loss, terms


def train(
    cfg: TrainConfig,
    out_dir: str | Path,
    resume: bool = False,
    progress: bool = True,
    device: str = "cpu",
    max_epochs: int | None = None,
) -> dict[str, Any]:
    """Run (or resume) the schedule of `cfg` into out_dir; returns the last epoch's metrics.

    `max_epochs` stops early after that many epochs in total (for tests and budgets); the
    run can then be resumed with `resume=True` and the same config.
    """
    from tqdm import tqdm

    rank, world = _dist()
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    out = Path(out_dir)
    cfg, joint, opt, splits = build(cfg, device)
    if cfg.batch_size % world:
        raise ValueError(f"batch_size {cfg.batch_size} is not divisible by the {world} ranks")
    stages = paper_schedule(cfg)
    if cfg.source == "hdf5" and any(s.trainable_rotors for s in stages):
        raise ValueError(
            "source = 'hdf5' has a fixed modulation: set rotor_cycle_epochs = "
            "joint_epochs = 0 (phases cannot learn from stored windows)"
        )
    if cfg.source == "hdf5" and cfg.net.height_output:
        raise ValueError(f"source = 'hdf5' holds no heights: scene {cfg.scene!r} is 3-D, use 'simulate'")
    if cfg.source == "hdf5" and cfg.random_rotor_offsets:
        raise ValueError("source = 'hdf5' holds fixed rotor constants: random_rotor_offsets needs 'simulate'")
    hdf5 = HDF5Windows(cfg.dataset_path, splits["train"]) if cfg.source == "hdf5" else None
    start_epoch, step = 0, 0
    if resume and (out / ckpt.META).exists():
        meta = restore(out, cfg, joint, opt)
        start_epoch, step = meta["epoch"], meta["step"]
    elif not resume and (out / ckpt.META).exists():
        raise ValueError(f"{out} already holds a checkpoint: pass --resume, or another --out")
    elif cfg.init_from:
        initialize_from(Path(cfg.init_from), cfg, joint)
    if rank == 0:  # a full disk is found now, not at the first checkpoint an epoch later
        tensors, _ = _tensors(joint, opt)
        moments = 2 * sum(p.numel() * p.element_size() for g in opt.param_groups for p in g["params"])  # Adam
        ckpt.ensure_free_space(out, ckpt.checkpoint_bytes(tensors) + (0 if opt.state else moments))
    model: nn.Module = joint
    if world > 1:
        model = nn.parallel.DistributedDataParallel(joint, find_unused_parameters=True)
    end_epoch = cfg.total_epochs if max_epochs is None else min(cfg.total_epochs, max_epochs)
    log = out / "metrics.jsonl"
    if rank == 0:
        out.mkdir(parents=True, exist_ok=True)
    metrics: dict[str, Any] = {}
    for epoch in range(start_epoch, end_epoch):
        stage, _ = stage_at(stages, epoch)
        opt.param_groups[1]["lr"] = phase_lr(cfg, stages, epoch)
        frozen = [r for r in range(cfg.net.n_rotors) if r not in stage.trainable_rotors]
        joint.train()
        # Aggregation batches hold few positions: their input statistics are not the data's.
        joint.localizer.signal_branch.standardize.train(not stage.aggregate)
        if joint.localizer.phase_branch is not None:
            joint.localizer.phase_branch.standardize.train(not stage.aggregate)
        if cfg.equal_rotor_rates:
            equalize_rates_(joint.plan.beta)
        gen = epoch_generator(cfg.seed, rank, epoch)
        sensor_range = sensor_snr_range(cfg, epoch)  # logged; _step draws from it
        t0, sums = time.perf_counter(), {}
        bar = tqdm(
            range(cfg.steps_per_epoch),
            disable=not progress or rank != 0,
            desc=f"epoch {epoch + 1}/{cfg.total_epochs} {stage.name}",
            leave=False,
        )
        for _ in bar:
            loss, terms = _step(model, joint, stage, cfg, cfg.batch_size // world, splits["train"], gen, hdf5, epoch)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            beta = joint.plan.beta
            keep = beta.detach().clone()
            if beta.grad is not None:
                beta.grad[frozen] = 0.0
            opt.step()
            with torch.no_grad():  # frozen rotors stay exactly put (Adam momentum would move them)
                beta[frozen] = keep[frozen]
            if cfg.equal_rotor_rates and stage.trainable_rotors:
                equalize_rates_(beta)
            step += 1
            for k, v in terms.items():
                sums[k] = sums.get(k, 0.0) + v
            bar.set_postfix(mse=f"{terms['mse_rel2']:.4f}")
        seconds = time.perf_counter() - t0
        metrics = {
            "epoch": epoch + 1,
            "step": step,
            "stage": stage.name,
            "seconds": seconds,
            "network_lr": opt.param_groups[0]["lr"],
            "phase_lr": opt.param_groups[1]["lr"],
            **({"sensor_snr_db": list(sensor_range)} if sensor_range is not None else {}),
            **{k: v / cfg.steps_per_epoch for k, v in sums.items()},
        }
        if (epoch + 1) % cfg.val_every_epochs == 0 or epoch + 1 == end_epoch:
            metrics.update(validate(joint, splits["val"], cfg))
        if rank == 0:
            with log.open("a") as f:
                f.write(json.dumps(metrics) + "\n")
            if progress:
                print(json.dumps(metrics), flush=True)
            if (epoch + 1) % cfg.checkpoint_every_epochs == 0 or epoch + 1 == end_epoch:
                tensors, opt_meta = _tensors(joint, opt)
                ckpt.save_checkpoint(
                    out,
                    tensors,
                    {
                        "config": cfg.to_dict(),
                        "epoch": epoch + 1,
                        "step": step,
                        "stage": stage.name,
                        "optim": opt_meta,
                        "metrics": metrics,
                    },
                )
                export_plan(joint, cfg, out)  # the plan the checkpoint's network was trained with
        if dist.is_initialized():
            dist.barrier()
    return metrics


def export_plan(joint: JointModel, cfg: TrainConfig, out: Path) -> Path:
    """Learned plan → governed (hard limits, `sim.governor`) → out/plan.json + governor report."""
    from rotorloc.sim.governor import govern

    plan = joint.plan.to_plan(f"learned-{cfg.name}", {"trained_by": "rotorloc train", "config": cfg.name})
    governed, report = govern(plan)
    (out / "governor.txt").write_text(report.summary() + "\n")
    return governed.save(out / "plan.json")
