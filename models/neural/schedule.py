"""The paper's joint training schedule (§VI-C, §VIII-A) as a list of stages.

An optional warm-up (not in the paper: the network alone on the initial plan), four
single-rotor cycles (only rotor r's phases learn, the others are frozen), a joint stage
(all phases learn), then the phases are frozen and only the network trains; an optional
last stage trains through the geometric-median aggregation (§VII). The network always
learns. The phase learning rate halves every `phase_lr_halving_epochs` from the joint
("fine-tuning") stage on.
"""

from __future__ import annotations

from dataclasses import dataclass

from rotorloc.models.neural.config import TrainConfig


@dataclass(frozen=True)
class Stage:
    name: str
    epochs: int
    trainable_rotors: tuple[int, ...]  # rotors whose phases learn; () = phases frozen
    aggregate: bool = False  # loss on the geometric median of J azimuths per position


def paper_schedule(cfg: TrainConfig) -> list[Stage]:
    """The stages of `cfg` in order; stages of 0 epochs are dropped."""
    n_rot = cfg.net.n_rotors
    stages = [Stage("warmup", cfg.warmup_epochs, ())]  # network only, on the initial plan
    stages += [Stage(f"rotor{r}", cfg.rotor_cycle_epochs, (r,)) for r in range(n_rot)]
    stages += [
        Stage("joint", cfg.joint_epochs, tuple(range(n_rot))),
        Stage("frozen", cfg.frozen_epochs, ()),
        Stage("aggregate", cfg.aggregate_epochs, (), aggregate=True),
    ]
    return [s for s in stages if s.epochs > 0]


def stage_at(stages: list[Stage], epoch: int) -> tuple[Stage, int]:
    """(stage, index of its first epoch) for a 0-based epoch; ValueError past the end."""
    start = 0
    for stage in stages:
        if epoch < start + stage.epochs:
            return stage, start
        start += stage.epochs
    raise ValueError(f"epoch {epoch} is past the end of the schedule ({start} epochs)")


def phase_lr(cfg: TrainConfig, stages: list[Stage], epoch: int) -> float:
    """Phase learning rate at `epoch`: constant in the single-rotor cycles, then halved every
    `phase_lr_halving_epochs` from the first epoch of the joint stage (paper)."""
    joint_start = 0
    for stage in stages:
        if stage.name == "joint":
            break
        joint_start += stage.epochs
    if epoch < joint_start or cfg.phase_lr_halving_epochs <= 0:
        return cfg.phase_lr
    return cfg.phase_lr * 0.5 ** ((epoch - joint_start) // cfg.phase_lr_halving_epochs)
