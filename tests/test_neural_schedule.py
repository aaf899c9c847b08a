"""The paper's joint schedule: stage order and lengths, phase lr halving, rotor freezing."""

from __future__ import annotations

import pytest

from models.neural.config import TrainConfig
from models.neural.schedule import paper_schedule, phase_lr, stage_at

PAPER = TrainConfig()


def test_paper_schedule_is_four_rotor_cycles_joint_then_frozen():
    stages = paper_schedule(PAPER)
    assert [(s.name, s.epochs, s.trainable_rotors) for s in stages] == [
        ("rotor0", 25, (0,)), ("rotor1", 25, (1,)), ("rotor2", 25, (2,)), ("rotor3", 25, (3,)),
        ("joint", 25, (0, 1, 2, 3)), ("frozen", 35, ()),
    ]
    assert sum(s.epochs for s in stages) == 160
    assert stage_at(stages, 99)[0].name == "rotor3"
    assert stage_at(stages, 100) == (stages[4], 100)
    with pytest.raises(ValueError, match="past the end"):
        stage_at(stages, 160)


def test_phase_lr_halves_every_20_epochs_from_the_joint_stage():
    stages = paper_schedule(PAPER)
    assert phase_lr(PAPER, stages, 0) == phase_lr(PAPER, stages, 99) == 1e-3
    assert phase_lr(PAPER, stages, 100) == 1e-3
    assert phase_lr(PAPER, stages, 120) == 5e-4
    assert phase_lr(PAPER, stages, 159) == 1e-3 / 4  # (159 − 100) // 20 = 2 halvings
