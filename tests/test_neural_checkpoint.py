"""Checkpoints: safetensors + JSON round trip, corruption and mismatch errors, exact resume."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest
import torch
from rotorloc.models.neural.checkpoint import CheckpointError, read_checkpoint
from rotorloc.models.neural.config import load_train_config
from rotorloc.models.neural.estimator import NeuralEstimator
from rotorloc.models.neural.train import train
from safetensors.torch import load_file

TINY = load_train_config("configs/train/tiny.toml")


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("tiny")
    train(TINY, out, progress=False, max_epochs=2)
    return out


def test_a_run_stopped_early_has_the_plan_of_its_checkpoint(run_dir):
    """`rotorloc train --help`: plan.json is rewritten with every checkpoint (this run stopped at
    2 of the schedule's epochs)."""
    from rotorloc.sim.limits import check_plan
    from rotorloc.sim.phase_plan import PhasePlan

    assert TINY.total_epochs > 2
    tensors, _ = read_checkpoint(run_dir)
    plan = PhasePlan.load(run_dir / "plan.json")
    assert check_plan(plan) == [] and (run_dir / "governor.txt").exists()
    torch.testing.assert_close(torch.as_tensor(plan.beta), tensors["plan/beta"].double(), rtol=1e-6, atol=1e-9)


def test_checkpoint_is_safetensors_and_json_with_the_config(run_dir):
    tensors, meta = read_checkpoint(run_dir)
    assert meta["epoch"] == 2 and meta["step"] == 2
    assert meta["config"]["name"] == "tiny"
    assert tensors["plan/beta"].shape == (4, TINY.n_harmonics)
    assert any(k.startswith("optim/") for k in tensors)
    head = (run_dir / "checkpoint.safetensors").read_bytes()[:8]
    assert head[:2] != b"\x80\x04"  # not a pickle: an 8-byte little-endian header length
    assert int.from_bytes(head, "little") < 10_000_000


def test_estimator_round_trip_reproduces_the_network(run_dir):
    est = NeuralEstimator.load(run_dir)
    weights = load_file(str(run_dir / "checkpoint.safetensors"))
    for k, v in est.localizer.state_dict().items():
        torch.testing.assert_close(v, weights[f"model/{k}"], rtol=0, atol=0)
    out = est.estimate(torch.randn(2, 8, 1025), torch.zeros(2, 4, 1024), torch.zeros(2))
    assert out.position_m.shape == (2, 2) and out.ok.all()


def test_corrupt_checkpoint_is_reported_not_loaded(run_dir, tmp_path):
    import shutil

    bad = tmp_path / "bad"
    shutil.copytree(run_dir, bad)
    tensor_files = sorted(bad.glob("*.safetensors"))  # the plain name and the committed one
    for f in tensor_files:
        data = bytearray(f.read_bytes())
        data[-10] ^= 0xFF
        f.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="corrupt: SHA-256"):
        read_checkpoint(bad)
    (bad / "checkpoint.json").write_text("{not json")
    with pytest.raises(CheckpointError, match="not valid JSON"):
        read_checkpoint(bad)
    for f in tensor_files:
        f.unlink()
    with pytest.raises(CheckpointError, match="checkpoint.safetensors is missing"):
        read_checkpoint(bad)


def test_resume_with_a_different_config_names_the_field(run_dir, tmp_path):
    import shutil

    other = tmp_path / "other"
    shutil.copytree(run_dir, other)
    changed = dataclasses.replace(TINY, batch_size=6)
    with pytest.raises(CheckpointError, match="batch_size: checkpoint 4 ≠ expected 6"):
        train(changed, other, resume=True, progress=False, max_epochs=3)


def test_checkpoint_with_mismatched_network_is_an_error(run_dir, tmp_path):
    import shutil

    other = tmp_path / "net"
    shutil.copytree(run_dir, other)
    meta = json.loads((other / "checkpoint.json").read_text())
    meta["config"]["net"]["d_model"] = 64
    (other / "checkpoint.json").write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="does not fit the network"):
        NeuralEstimator.load(other)


def test_refuses_to_overwrite_a_run_without_resume(run_dir):
    with pytest.raises(ValueError, match="already holds a checkpoint"):
        train(TINY, run_dir, progress=False, max_epochs=1)


def test_resume_equals_an_uninterrupted_run(run_dir, tmp_path):
    split = tmp_path / "split"
    train(TINY, split, progress=False, max_epochs=1)
    train(TINY, split, resume=True, progress=False, max_epochs=2)
    a = load_file(str(run_dir / "checkpoint.safetensors"))
    b = load_file(str(split / "checkpoint.safetensors"))
    assert a.keys() == b.keys()
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=0, msg=k)


def test_single_rotor_stages_move_only_their_rotor(run_dir):
    from rotorloc.models.neural.plan_param import initial_plan

    beta0 = torch.as_tensor(initial_plan(TINY.init_modulation, 4, TINY.n_harmonics)[0]).float()
    beta = load_file(str(run_dir / "checkpoint.safetensors"))["plan/beta"]
    moved = (beta - beta0).abs().sum(1)  # (R,) after epochs rotor0, rotor1
    assert moved[0] > 0 and moved[1] > 0  # the gradient reached the phase plan
    assert moved[2] == 0 and moved[3] == 0  # frozen rotors exactly unchanged


def test_shipped_small_checkpoint_localizes_unseen_positions():
    import math

    from rotorloc.models.harness import EvalConfig
    from rotorloc.models.neural.estimator import SHIPPED_DIR
    from rotorloc.models.neural.report import evaluate_neural, test_positions
    from rotorloc.sim.limits import check_plan
    from rotorloc.sim.scene import Scene

    size = sum(p.stat().st_size for p in SHIPPED_DIR.parent.rglob("*") if p.is_file())
    assert size <= 20e6
    est = NeuralEstimator.load()
    assert check_plan(est.plan) == []  # what ships satisfies the hard limits
    cfg = EvalConfig(n_azimuths=8, max_positions=3)
    scene = Scene()
    assert est.random_offsets  # trained, and here tested, with the rotors' constants unaligned
    report, offsets = evaluate_neural(est, scene, cfg, test_positions(scene, cfg))  # test split only
    assert offsets is not None and offsets.std() > 1.0  # common constants all round the circle
    # A smoke check on 24 windows (the grid-centre answer scores ≈ 1.27 m RMS); the stated
    # numbers are held by test_shipped_checkpoint_scores_its_reports_numbers below.
    assert report.metrics()["rms_single_m"] < 0.5
    assert math.isfinite(report.metrics()["rms_aggregated_m"])


@pytest.mark.slow
def test_shipped_checkpoint_scores_its_reports_numbers():
    """The shipped model at the numbers `reports/neural/small/report/main.json` states for it
    (post-hoc row: 32.6 cm single, 13.7 cm aggregated), on the same 24 test positions × 32
    azimuths, rotor constants and noise draws: no sampling margin, 2 % for float32 arithmetic
    on another machine. Its errors 0.1 m worse per axis fail it."""
    import numpy as np
    from rotorloc.models.harness import EvalConfig
    from rotorloc.models.neural.report import evaluate_neural, test_positions
    from rotorloc.sim.scene import Scene

    report_dir = Path(__file__).resolve().parents[1] / "reports" / "neural" / "small" / "report"
    (stated,) = [r for r in json.loads((report_dir / "main.json").read_text()) if "post-hoc" in r["estimator"]]
    cfg = EvalConfig(n_azimuths=stated["config"]["n_azimuths"], max_positions=stated["config"]["max_positions"])
    scene = Scene()
    report, _ = evaluate_neural(NeuralEstimator.load(), scene, cfg, test_positions(scene, cfg))
    got = report.metrics()
    for key in ("rms_single_m", "rms_aggregated_m"):
        assert got[key] == pytest.approx(stated[key], rel=0.02), key
    worse = report.estimates_m + 0.1 * np.random.default_rng(0).standard_normal(report.estimates_m.shape)
    rms_worse = float(np.sqrt(np.mean(np.sum((worse - report.positions_m[:, None]) ** 2, -1))))
    assert rms_worse > (1 + 0.02) * stated["rms_single_m"]


def test_init_from_starts_with_that_runs_network_and_plan(run_dir):
    from rotorloc.models.neural.train import build, initialize_from

    cfg = dataclasses.replace(TINY, init_from=str(run_dir), rotor_cycle_epochs=0, joint_epochs=0)
    cfg, joint, _, _ = build(cfg)
    initialize_from(run_dir, cfg, joint)
    tensors, _ = read_checkpoint(run_dir)
    torch.testing.assert_close(joint.plan.beta.detach(), tensors["plan/beta"])
    for name, value in joint.localizer.state_dict().items():
        torch.testing.assert_close(value, tensors[f"model/{name}"])
    other = dataclasses.replace(cfg, net=dataclasses.replace(cfg.net, d_model=48))
    _, joint2, _, _ = build(other)
    with pytest.raises(CheckpointError, match="d_model"):
        initialize_from(run_dir, other, joint2)


def test_snr_sweep_evaluates_every_run_at_every_snr_on_the_same_windows(run_dir, tmp_path):
    import math

    from rotorloc.models.harness import EvalConfig
    from rotorloc.models.neural.comparisons import snr_sweep

    cfg = EvalConfig(n_azimuths=2, max_positions=2)
    snr_sweep({"a": run_dir, "b": run_dir}, tmp_path, cfg, [0.0, math.inf])
    rows = json.loads((tmp_path / "snr_sweep.json").read_text())["rows"]
    assert list(rows) == ["a", "b"] and list(rows["a"]) == ["0", "inf"]
    for snr in ("0", "inf"):  # same windows and noise for every run (timings aside)
        assert rows["a"][snr]["rms_single_m"] == rows["b"][snr]["rms_single_m"]
    assert rows["a"]["0"]["rms_single_m"] != rows["a"]["inf"]["rms_single_m"]  # the noise was added
    assert "| a | " in (tmp_path / "snr_sweep.md").read_text()


@pytest.mark.slow
def test_noisy_checkpoint_flies_the_posthoc_plan_and_localizes_at_20_db():
    """At the number its README states (report/snr_sweep.json, 20 dB: 64.5 cm single, 30.9 cm
    aggregated), on the same 16 test positions × 16 azimuths and noise draws: no sampling
    margin, 2 % for float32 arithmetic on another machine. A model 0.3 m worse per axis, or
    one answering the room's centre (≈ 1.3 m), fails it."""
    import numpy as np
    from rotorloc.models.harness import EvalConfig
    from rotorloc.models.neural.report import evaluate_neural, test_positions
    from rotorloc.sim.limits import check_plan
    from rotorloc.sim.scene import Scene

    noisy_dir = Path(__file__).resolve().parents[1] / "reports" / "neural" / "small_noisy"  # not in the wheel
    noisy = NeuralEstimator.load(noisy_dir)
    meta = json.loads((noisy_dir / "checkpoint.json").read_text())
    assert meta["config"]["sensor_snr_db"] == [15.0, 30.0] and meta["config"]["phase_snr_db"] is None
    assert check_plan(noisy.plan) == []
    torch.testing.assert_close(torch.as_tensor(noisy.plan.beta), torch.as_tensor(NeuralEstimator.load().plan.beta))
    sweep = json.loads((noisy_dir / "report" / "snr_sweep.json").read_text())
    stated = sweep["rows"]["curriculum20"]["20"]
    cfg = EvalConfig(n_azimuths=sweep["azimuths"], max_positions=sweep["positions"], sensor_snr_db=20.0)
    scene = Scene()
    report, _ = evaluate_neural(noisy, scene, cfg, test_positions(scene, cfg))
    got = report.metrics()
    for key in ("rms_single_m", "rms_aggregated_m"):
        assert got[key] == pytest.approx(stated[key], rel=0.02), key

    def rms(estimates: np.ndarray) -> float:
        return float(np.sqrt(np.mean(np.sum((estimates - report.positions_m[:, None]) ** 2, -1))))

    assert rms(report.estimates_m) == pytest.approx(got["rms_single_m"], rel=1e-9)
    worse = report.estimates_m + 0.3 * np.random.default_rng(0).standard_normal(report.estimates_m.shape)
    centre = np.broadcast_to(np.mean(np.array(scene.room.vertices_m), 0), report.estimates_m.shape)
    for wrong in (worse, centre):
        assert rms(wrong) > (1 + 0.02) * stated["rms_single_m"]


@pytest.mark.slow  # 27 settings, each its own scene: ≈ 30 s unloaded, 115 s at load 15
def test_the_robustness_sweep_alone_gives_each_setting_its_interval_and_the_centre(run_dir, tmp_path):
    """`rotorloc train-report --robustness-only`: robustness.{json,md,png} and their entries in
    report.json, nothing of the main table; every row with its bootstrap interval, and the RMS
    of answering the grid's centre beside it."""
    import numpy as np
    from rotorloc.companion.cli import main
    from rotorloc.models.harness import EvalConfig
    from rotorloc.models.neural.report import test_positions
    from rotorloc.sim.scene import Scene

    (tmp_path / "report.json").write_text(json.dumps({"run": "kept", "main": {"a": 1}}))
    args = ["train-report", "--run", str(run_dir), "--out", str(tmp_path), "--robustness-only"]
    assert main([*args, "--sweep-positions", "2", "--sweep-azimuths", "2"]) == 0
    assert not (tmp_path / "main.json").exists() and (tmp_path / "robustness.png").stat().st_size > 0
    meta = json.loads((tmp_path / "report.json").read_text())
    assert meta["main"] == {"a": 1} and meta["sweep_positions"] == 2 and "robustness_skipped" in meta
    rows = json.loads((tmp_path / "robustness.json").read_text())
    assert {r["sweep"] for r in rows} >= {"area", "sensor_snr_db", "phase_snr_db"}
    for r in rows:
        lo, hi = r["rms_single_ci_m"]
        assert lo <= r["rms_single_m"] <= hi and r["centre_guess_rms_m"] > 0
    ref = next(r for r in rows if r["sweep"] == "area" and r["setting"] == "reference")
    lo, hi = ref["rms_single_ci_m"]
    table = (tmp_path / "robustness.md").read_text()
    assert f"{100 * ref['rms_single_m']:.1f} [{100 * lo:.1f}, {100 * hi:.1f}]" in table
    # the centre of the reference grid is the room's, (2.5, 2.5) m
    positions = test_positions(Scene(), EvalConfig(max_positions=2))
    centre_rms = float(np.sqrt(np.mean(np.sum((positions - 2.5) ** 2, -1))))
    assert ref["centre_guess_rms_m"] == pytest.approx(centre_rms, rel=1e-9)
