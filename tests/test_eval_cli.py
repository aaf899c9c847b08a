"""`rotorloc eval`: registry, option parsing and the subcommands' wiring (no simulation)."""

from __future__ import annotations

import pytest
from rotorloc.companion.cli import build_parser
from rotorloc.models.estimators import ESTIMATORS, build_estimator, register_estimator
from rotorloc.models.physics.eval_table import parse_options
from rotorloc.models.physics.ml_estimator import MaximumLikelihoodLocalizer
from rotorloc.sim.scene import Scene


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
    for sub in (["eval", "bound-maps"], ["eval", "design"], ["eval", "slam"], ["eval", "threshold", "x.json"]):
        assert callable(parser.parse_args(sub).handler)


def test_trained_estimators_run_only_on_their_own_modulation():
    from types import SimpleNamespace

    from rotorloc.models.physics.eval_table import _runs_on

    neural = SimpleNamespace(name="neural-small", plan=object(), random_offsets=False)
    other_neural = SimpleNamespace(name="neural-b", plan=object(), random_offsets=True)
    demod = SimpleNamespace(name="demod-net", modulation="offset_quadrature")
    ml = SimpleNamespace(name="ml")
    assert _runs_on(neural, "learned-small", neural) and not _runs_on(neural, "learned-b", other_neural)
    assert not _runs_on(neural, "slow_sine", None)
    assert _runs_on(demod, "offset_quadrature", None) and not _runs_on(demod, "slow_sine", None)
    assert not _runs_on(demod, "learned-small", neural)
    assert _runs_on(ml, "slow_sine", None) and _runs_on(ml, "learned-small", neural)


def test_table_positions_are_spread_over_the_test_split_not_along_one_wall():
    import numpy as np
    from rotorloc.models.harness import grid_positions, split_positions, spread_test_positions

    scene = Scene()
    pos = spread_test_positions(scene, 12)
    grid = grid_positions(scene)
    test = grid[split_positions(len(grid))["test"]]
    assert len(pos) == 12 and all((test == p).all(1).any() for p in pos)  # test positions only
    assert np.ptp(pos[:, 0]) > 3.0 and np.ptp(pos[:, 1]) > 2.5  # across the room
    for sub in (["eval", "efficiency"], ["eval", "demod-train"]):
        assert callable(build_parser().parse_args(sub).handler)
