"""Help texts name the defaults the code uses (each read from its home, not retyped)."""

from __future__ import annotations

import argparse
import dataclasses
import inspect

import pytest
from rotorloc.companion.cli import build_parser


def _help(command: str) -> tuple[str, argparse.ArgumentParser]:
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    parser = sub.choices[command]
    return " ".join(parser.format_help().split()), parser  # argparse wraps lines


def test_demo_help_names_the_checkpoint_and_plan_the_demo_uses():
    from rotorloc.companion.demo import DemoOptions, resolve_plan
    from rotorloc.models.neural.estimator import SHIPPED_DIR, NeuralEstimator
    from rotorloc.models.neural.shipped import SHIPPED_DIR_3D, shown

    text, _ = _help("demo")
    assert inspect.signature(NeuralEstimator.load).parameters["directory"].default == SHIPPED_DIR
    assert f"{shown(SHIPPED_DIR_3D)} in a 3-D room, {shown(SHIPPED_DIR)} in the paper's 2-D one" in text
    assert shown(SHIPPED_DIR) == "models/data/neural_small_posthoc"  # what a user finds in the tree
    assert shown(SHIPPED_DIR_3D) == "models/data/neural_small_3d"
    assert (SHIPPED_DIR / "checkpoint.json").exists() and (SHIPPED_DIR_3D / "checkpoint.json").exists()
    # the demo's default room is 3-D: it flies the 3-D checkpoint's plan
    assert resolve_plan(DemoOptions(estimator="neural")) == str((SHIPPED_DIR_3D / "plan.json").resolve())
    paper = resolve_plan(DemoOptions(estimator="neural", room="reference"))
    assert paper == str((SHIPPED_DIR / "plan.json").resolve())
    assert f"default: {resolve_plan(DemoOptions()).removeprefix('preset:')};" in text


def test_demo_arguments_default_to_the_demo_options():
    from rotorloc.companion.demo import DemoOptions

    text, parser = _help("demo")
    args = parser.parse_args([])
    fields = {"duration": "duration_s", "audio": "audio", "view": "view", "view_file": "rrd"}
    fields |= {"estimator": "estimator", "checkpoint": "checkpoint", "plan": "plan"}
    fields |= {"world": "world", "seed": "seed", "room": "room"}
    want = {f.name: f.default for f in dataclasses.fields(DemoOptions)}
    for arg, field in fields.items():
        assert getattr(args, arg) == want[field], arg
    assert f"seconds of flight (default {DemoOptions.duration_s})" in text
    assert f"default {DemoOptions.estimator}" in text


@pytest.mark.parametrize("phrase", ["plan.json", "rewritten with every checkpoint", "--max-epochs run has one"])
def test_train_help_says_when_the_plan_is_written(phrase):
    text, _ = _help("train")
    assert phrase in text
