"""`rotorloc eval`: registry, option parsing and the subcommands' wiring (no simulation)."""

from __future__ import annotations

import pytest

from companion.cli import build_parser
from models.estimators import ESTIMATORS, build_estimator, register_estimator
from models.physics.eval_table import parse_options
from models.physics.ml_estimator import MaximumLikelihoodLocalizer
from sim.scene import Scene


def test_options_parse_as_python_literals_per_estimator():
    got = parse_options(["ml.n_starts=2", "ml.grid_spacing_m=0.5", "nn.checkpoint=runs/a.safetensors"])
    assert got == {"ml": {"n_starts": 2, "grid_spacing_m": 0.5}, "nn": {"checkpoint": "runs/a.safetensors"}}
    with pytest.raises(ValueError, match="NAME.KEY=VALUE"):
        parse_options(["n_starts=2"])


def test_registry_builds_ml_with_options_and_names_the_known_estimators():
    est = build_estimator("ml", Scene(), {"n_starts": 2})
    assert isinstance(est, MaximumLikelihoodLocalizer) and est.cfg.n_starts == 2
    with pytest.raises(KeyError, match="registered: .*ml"):
        build_estimator("no-such-estimator", Scene())
    register_estimator("ml-copy", ESTIMATORS["ml"].factory, "test entry")
    assert build_estimator("ml-copy", Scene()).name == "ml"
    del ESTIMATORS["ml-copy"]


def test_eval_subcommands_are_registered_on_the_root_cli():
    parser = build_parser()
    args = parser.parse_args(["eval", "table", "--estimators", "ml", "--snr", "inf,25", "--positions", "1"])
    assert args.positions == 1 and callable(args.handler)
    for sub in (["eval", "bound-maps"], ["eval", "design"], ["eval", "slam"]):
        assert callable(parser.parse_args(sub).handler)
