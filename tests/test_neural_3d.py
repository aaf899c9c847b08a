"""The neural localizer in a 3-D room: height output, barometer input, loss over (x, y, z),
room-kind refusal; and the 2-D checkpoints exactly as before."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch
from rotorloc.models.neural.config import load_train_config
from rotorloc.models.neural.estimator import NeuralEstimator
from rotorloc.models.neural.network import Localizer, height_input
from rotorloc.models.neural.schedule import paper_schedule
from rotorloc.models.neural.shipped import SHIPPED_DIR, SHIPPED_DIR_3D
from rotorloc.models.neural.train import _step, build, train
from rotorloc.sim.config import load_scene
from rotorloc.sim.scene import Scene
from torch import nn

ROOM = "room3d-5x5x3"
TINY = load_train_config("configs/train/tiny.toml")
TINY_3D = dataclasses.replace(TINY, scene=ROOM)


@pytest.fixture(scope="module")
def run_3d(tmp_path_factory):
    out = tmp_path_factory.mktemp("tiny3d")
    # one joint epoch and one through the geometric median (over x, y, z), one step each
    train(dataclasses.replace(TINY_3D, rotor_cycle_epochs=0, frozen_epochs=0), out, progress=False)
    return out


def test_shipped_2d_checkpoint_gives_the_outputs_it_gave_before_the_3d_head():
    """Recorded with the code before the 3-D head (commit 1f38189); equal there bitwise on 64
    noisy windows too. Noiseless windows of the reference room, the plan the net flies."""
    from rotorloc.models.harness import simulate_windows

    est = NeuralEstimator.load(scene=Scene())
    assert not est.localizer.cfg.height_output and est.localizer.head.out_features == 2
    pos = torch.tensor([[1.2, 1.5], [2.5, 2.5], [3.7, 1.1], [1.9, 3.8]])
    az = torch.tensor([0.3, 1.7, 3.9, 5.5])
    st = Scene().tensors(torch.float32)
    with torch.no_grad():
        sig, real = simulate_windows(st, pos, az, est.commanded_phases(st.scene.period_samples))
    before = [
        [1.1041960716247559, 1.7060072422027588],
        [2.5057835578918457, 2.260080099105835],
        [3.5278639793395996, 1.305235743522644],
        [2.0864322185516357, 3.7549359798431396],
    ]
    got = est.estimate(sig, real, az, height_prior_m=torch.tensor([1.5])).position_m  # 2-D: ignored
    assert got.shape == (4, 2)
    torch.testing.assert_close(got, torch.tensor(before), rtol=0, atol=1e-5)


def test_a_3d_scene_gives_the_net_a_height_frame_over_the_allowed_heights():
    cfg, joint, _, _ = build(TINY_3D)
    assert cfg.height_m == (0.3, 2.7)  # the ML's allowed heights: 0.3 m from floor and ceiling
    assert cfg.net.height_output and (cfg.net.z_origin_m, cfg.net.z_span_m) == (0.3, 2.4)
    assert cfg.net.origin_m == (0.93, 0.93) and cfg.net.span_m == pytest.approx(3.14)
    assert joint.localizer.head.out_features == 3
    assert joint.localizer.azimuth_mlp[0].in_features == 4  # cos α, sin α, barometer, its flag
    loc = joint.localizer
    p = torch.tensor([[0.93, 4.07, 0.3], [2.5, 2.5, 2.7]])
    torch.testing.assert_close(loc.to_relative(p), torch.tensor([[0.0, 1.0, 0.0], [0.5, 0.5, 1.0]]))
    torch.testing.assert_close(loc.to_metres(loc.to_relative(p)), p)


def test_heights_outside_the_room_or_in_a_2d_room_are_errors():
    with pytest.raises(ValueError, match=r"height_m \(0.3, 3.5\): must lie between the floor 0.0 m and the ceiling 3"):
        build(dataclasses.replace(TINY_3D, height_m=(0.3, 3.5)))
    with pytest.raises(ValueError, match="'reference' is a 2-D room"):
        build(dataclasses.replace(TINY, height_m=(1.0, 2.0)))


class _Oracle(nn.Module):
    """Predicts the truth plus a fixed offset (relative units), and records what it was given."""

    def __init__(self, joint: nn.Module, offset: list[float]) -> None:
        super().__init__()
        self.joint, self.offset, self.seen = joint, torch.tensor(offset), {}

    def forward(self, pos, az, sensor, phase, gen, train_phases, height_in=None):
        self.seen = {"pos": pos, "height_in": height_in}
        return self.joint.localizer.to_relative(pos) + self.offset


@pytest.mark.parametrize("offset", [[0.1, 0.0, 0.0], [0.0, 0.0, 0.1]])
def test_the_3d_loss_is_over_x_y_and_z(offset):
    cfg, joint, _, splits = build(TINY_3D)
    stage = paper_schedule(cfg)[-2]  # frozen phases
    oracle = _Oracle(joint, offset)
    loss, terms = _step(oracle, joint, stage, cfg, 8, splits["train"], torch.Generator().manual_seed(1), None)
    assert terms["mse_rel2"] == pytest.approx(0.01, rel=1e-5)  # 0.1² whichever axis is off
    pos, h = oracle.seen["pos"], oracle.seen["height_in"]
    assert pos.shape == (8, 3) and ((pos[:, 2] >= 0.3) & (pos[:, 2] <= 2.7)).all()
    assert h.shape == (8, 2) and set(h[:, 1].tolist()) <= {0.0, 1.0}
    known = h[:, 1] == 1
    baro = cfg.net.z_origin_m + cfg.net.z_span_m * (h[known, 0] + 0.5)  # back to metres
    assert (baro - pos[known, 2]).abs().max() < cfg.prior_bias_m + 5 * cfg.prior_noise_m


def test_a_tiny_3d_net_trains_with_finite_loss_and_gradients_reach_the_phases():
    cfg, joint, opt, splits = build(TINY_3D)
    stage = paper_schedule(cfg)[4]  # joint: every rotor's phases learn
    gen = torch.Generator().manual_seed(2)
    for _ in range(3):
        loss, terms = _step(joint, joint, stage, cfg, 2, splits["train"], gen, None)
        opt.zero_grad()
        loss.backward()
        assert math.isfinite(float(loss.detach())) and (joint.plan.beta.grad.abs().sum(1) > 0).all()
        opt.step()


def test_the_3d_run_records_its_frame_and_its_estimator_gives_z(run_3d):
    import json

    meta = json.loads((run_3d / "checkpoint.json").read_text())
    assert meta["config"]["scene"] == ROOM and meta["config"]["height_m"] == [0.3, 2.7]
    assert meta["config"]["net"]["height_output"] is True and meta["config"]["net"]["z_span_m"] == 2.4
    assert "val_rms_z_m" in meta["metrics"]
    scene = load_scene(ROOM)
    est = NeuralEstimator.load(run_3d, scene=scene)
    cfg = est.localizer.cfg
    sig, ph, az = torch.randn(3, cfg.n_mics, cfg.signal_samples), torch.zeros(3, 4, cfg.phase_samples), torch.zeros(3)
    e = est.estimate(sig, ph + est.reference_phases(), az, height_prior_m=torch.tensor([1.5]))
    assert e.position_m.shape == (3, 3) and e.covariance_m2 is None and e.ok.all()
    h = height_input(torch.full((3,), 1.5), cfg)
    rel = est.localizer(sig, ph + est.reference_phases(), az, est.reference_phases(), h)
    torch.testing.assert_close(e.position_m[:, 2], 0.3 + 2.4 * rel[:, 2])


def test_the_barometer_input_changes_the_3d_output(run_3d):
    est = NeuralEstimator.load(run_3d, scene=load_scene(ROOM))
    cfg = est.localizer.cfg
    sig = torch.randn(2, cfg.n_mics, cfg.signal_samples, generator=torch.Generator().manual_seed(0))
    ph, az = est.reference_phases().expand(2, -1, -1), torch.tensor([0.5, 2.0])
    out = {h: est.estimate(sig, ph, az, None if h is None else torch.tensor([h])).position_m for h in (None, 1.0, 2.0)}
    # An untrained tiny net: the barometer is one token's input among many, its effect small
    # but far above float32 rounding (≈ 1e-7 m here).
    assert (out[1.0] - out[2.0]).abs().max() > 5e-6 and (out[None] - out[1.0]).abs().max() > 5e-6
    assert torch.equal(out[None], est.estimate(sig, ph, az, torch.tensor([math.nan])).position_m)
    expected = torch.tensor([[-0.5, 1.0], [0.5, 1.0], [0.0, 0.0]])  # the allowed heights' ends, unknown
    torch.testing.assert_close(height_input(torch.tensor([0.3, 2.7, math.nan]), cfg), expected)


def test_a_checkpoint_is_refused_in_the_other_kind_of_room(run_3d):
    from rotorloc.models.estimators import build_estimator

    with pytest.raises(ValueError, match=r"trained in a 3-D room \(room3d-5x5x3\), asked to localize in a 2-D one"):
        NeuralEstimator.load(run_3d, scene=Scene())
    with pytest.raises(ValueError, match=r"trained in a 2-D room \(reference\), asked to localize in a 3-D one"):
        build_estimator("neural", load_scene(ROOM), {"checkpoint": str(SHIPPED_DIR)})
    assert build_estimator("neural", load_scene(ROOM), {"checkpoint": str(run_3d)}).localizer.cfg.height_output
    assert build_estimator("neural", load_scene(ROOM)).localizer.cfg.height_output  # the 3-D default
    assert not build_estimator("neural", Scene()).localizer.cfg.height_output


def test_the_shipped_3d_checkpoint_localizes_3d_windows_it_never_saw():
    """benchmarks/RESULTS.md, "the neural localizer trained in the 3-D room": 41.7 cm xy and
    15.1 cm z (barometer +0.2 m) at 60 dB on 64 windows; here 16 other noiseless ones."""
    from rotorloc.models.harness import simulate_windows

    scene = load_scene(ROOM)
    est = NeuralEstimator.load(SHIPPED_DIR_3D, scene=scene)
    gen = torch.Generator().manual_seed(11)
    pos = torch.cat([0.93 + 3.14 * torch.rand(16, 2, generator=gen), 1.0 + torch.rand(16, 1, generator=gen)], -1)
    az = 2 * math.pi * torch.rand(16, generator=gen)
    with torch.no_grad():
        sig, real = simulate_windows(scene.tensors(torch.float32), pos, az, est.commanded_phases(scene.period_samples))
    e = est.estimate(sig, real, az, height_prior_m=pos[:, 2] + 0.2).position_m - pos
    rms_xy, rms_z = float(e[:, :2].square().sum(-1).mean().sqrt()), float(e[:, 2].square().mean().sqrt())
    # 0.35 m and 0.15 m when written; the plan's centre alone is ≈ 1.3 m, the 2-D net ≈ 1.5 m, and
    # the barometer alone 0.2 m: the net pulls it a quarter of the way to the truth
    assert rms_xy < 0.6 and rms_z < 0.19, (rms_xy, rms_z)


def test_a_2d_network_has_no_height_input():
    loc = Localizer(TINY.net)
    sig, ph = torch.randn(1, 8, TINY.net.signal_samples), torch.zeros(1, 4, TINY.net.phase_samples)
    with pytest.raises(ValueError, match="built for a 2-D room"):
        loc(sig, ph, torch.zeros(1), None, torch.zeros(1, 2))


def test_checkpoints_written_before_the_3d_fields_still_initialize_a_run():
    """The shipped 2-D checkpoint's config has no height fields: they read as their defaults."""
    from rotorloc.models.neural.checkpoint import read_checkpoint
    from rotorloc.models.neural.config import train_config_from_dict
    from rotorloc.models.neural.train import initialize_from

    _, meta = read_checkpoint(SHIPPED_DIR)
    assert "height_output" not in meta["config"]["net"]
    cfg, joint, _, _ = build(train_config_from_dict(meta["config"]))
    initialize_from(SHIPPED_DIR, cfg, joint)
    assert torch.equal(joint.localizer.head.weight, NeuralEstimator.load().localizer.head.weight)


def test_a_3d_training_summary_shows_the_height_error_on_its_own_line(tmp_path):
    from rotorloc.models.train_cli import format_metrics

    metrics = {"epoch": 3, "stage": "frozen", "val_rms_m": 0.5, "val_rms_rel": 0.159, "val_rms_z_m": 0.25}
    lines = format_metrics("small-3d", str(tmp_path), metrics).splitlines()
    assert lines[1].split()[:6] == ["validation", "RMS", "error", "(x,", "y)", "50.00"]
    assert lines[2].split() == ["validation", "RMS", "error", "(z)", "25.00", "cm"]
