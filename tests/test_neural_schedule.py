"""The paper's joint schedule: stage order and lengths, phase lr halving, rotor freezing."""

from __future__ import annotations

import pytest
from rotorloc.models.neural.config import TrainConfig
from rotorloc.models.neural.schedule import paper_schedule, phase_lr, stage_at

PAPER = TrainConfig()


def test_paper_schedule_is_four_rotor_cycles_joint_then_frozen():
    stages = paper_schedule(PAPER)
    assert [(s.name, s.epochs, s.trainable_rotors) for s in stages] == [
        ("rotor0", 25, (0,)),
        ("rotor1", 25, (1,)),
        ("rotor2", 25, (2,)),
        ("rotor3", 25, (3,)),
        ("joint", 25, (0, 1, 2, 3)),
        ("frozen", 35, ()),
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


def test_warmup_stage_comes_first_with_the_phases_frozen_and_delays_the_lr_halving():
    cfg = TrainConfig(warmup_epochs=4, rotor_cycle_epochs=0, joint_epochs=4, frozen_epochs=4, phase_lr_halving_epochs=2)
    stages = paper_schedule(cfg)
    assert [(s.name, s.epochs, s.trainable_rotors) for s in stages] == [
        ("warmup", 4, ()),
        ("joint", 4, (0, 1, 2, 3)),
        ("frozen", 4, ()),
    ]
    assert cfg.total_epochs == 12
    assert phase_lr(cfg, stages, 4) == cfg.phase_lr  # the joint stage's first epoch
    assert phase_lr(cfg, stages, 6) == cfg.phase_lr / 2


def test_sensor_snr_curriculum_ramps_down_to_the_target_range():
    from rotorloc.models.neural.train import sensor_snr_range

    cfg = TrainConfig(sensor_snr_db=(15.0, 30.0), sensor_snr_ramp_epochs=4, sensor_snr_ramp_db=40.0)
    assert sensor_snr_range(cfg, 0) == (55.0, 70.0)
    assert sensor_snr_range(cfg, 2) == (35.0, 50.0)
    assert sensor_snr_range(cfg, 4) == sensor_snr_range(cfg, 9) == (15.0, 30.0)
    assert sensor_snr_range(TrainConfig(sensor_snr_db=(15.0, 30.0)), 0) == (15.0, 30.0)
    assert sensor_snr_range(TrainConfig(sensor_snr_ramp_epochs=4, sensor_snr_ramp_db=40.0), 0) is None
