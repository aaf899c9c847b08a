"""The 3-D full search's shortcuts evaluate the same likelihood as the plain forward model:
the grid and the height line from each image at the coordinates it depends on
(`models.physics.grid_model`), the LM's first Jacobians in its first call
(`SpectralProblem.evaluate_with_jacobian`), a restart's windows sliced, not prepared again."""

from __future__ import annotations

import math

import pytest
import torch
from rotorloc.models.harness import simulate_windows
from rotorloc.models.physics.grid_model import grid_model
from rotorloc.models.physics.ml_estimator import MaximumLikelihoodLocalizer
from rotorloc.models.physics.ml_starts import plan_at_heights
from rotorloc.models.physics.spectral_problem import SpectralProblem
from rotorloc.sim.config import load_scene
from rotorloc.sim.presets import preset

ROOM3D = load_scene("room3d-5x5x3")
TRUTH = torch.tensor([[2.3, 2.6, 1.2], [1.5, 3.1, 1.9]])
AZ = torch.tensor([0.7, 2.0])


@pytest.fixture(scope="module")
def ml_windows():
    ml = MaximumLikelihoodLocalizer(ROOM3D)
    ph = torch.as_tensor(preset("slow_sine").phase_samples(ROOM3D.period_samples), dtype=torch.float32)
    sig, real = simulate_windows(ml.model.st, TRUTH, AZ, ph, 20.0, math.inf, torch.Generator().manual_seed(2))
    return ml, ml.prepare(sig, real, AZ)


def _rel(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a - b).abs().max() / b.abs().max())


def test_the_images_group_by_the_coordinates_they_reflect(ml_windows):
    ml, _ = ml_windows
    groups = {axes: len(images) for axes, images in ml.model.image_axes().items()}
    # the shoebox at order 2: 6 translations, floor and ceiling, 2 + 2 walls, 4 + 4 wall–floor/ceiling
    # pairs, 4 vertical corners: 24 images
    assert groups == {(): 6, (2,): 2, (0,): 2, (1,): 2, (0, 2): 4, (1, 2): 4, (0, 1): 4}


@pytest.mark.parametrize("with_fixed", [False, True])
@pytest.mark.parametrize("heights", [[[1.2], [1.4]], [[0.5, 1.0, 1.5], [0.9, 2.2, 2.5]]])
def test_the_grouped_grid_equals_the_forward_model_at_every_point(ml_windows, heights, with_fixed):
    ml, w = ml_windows
    w = SpectralProblem.with_fixed(ml, w) if with_fixed else w
    z = torch.tensor(heights)
    with torch.no_grad():
        s, poses = grid_model(ml, w, ml.plan_grid.expand(2, -1, -1), z)
        ref = ml._synth(plan_at_heights(ml.plan_grid, z), w.azimuth_rad, w.modulation, w.support)
    assert s.shape == (2, len(ml.plan_grid), z.shape[1], *ref.shape[2:])
    assert _rel(s.flatten(1, 2), ref) < 1e-6
    assert poses < 0.5 * ref.shape[1]  # the point of it: well under one pose per grid point


def test_the_grouped_height_line_equals_the_forward_model(ml_windows):
    ml, w = ml_windows
    zs = torch.linspace(0.35, 2.65, 24).expand(2, -1)
    with torch.no_grad():
        s, poses = grid_model(ml, w, TRUTH[:, None, :2], zs)
        line = torch.cat([TRUTH[:, None, :2].expand(2, 24, 2), zs[..., None]], -1)
        ref = ml._synth(line, w.azimuth_rad, w.modulation, w.support)
    assert _rel(s[:, 0], ref) < 1e-6
    assert poses < 0.5 * 24  # the floor's and ceiling's 10 images along it, the rest once


def test_the_first_call_gives_the_same_model_and_jacobian_as_two(ml_windows):
    ml, w = ml_windows
    w = SpectralProblem.with_fixed(ml, w)
    xy = torch.tensor([[[2.25, 2.65, 1.25]], [[1.55, 3.05, 1.85]]])
    ib = torch.arange(2)
    with torch.no_grad():
        joint = SpectralProblem(ml, w, None)
        s, parts, jac = joint.evaluate_with_jacobian(xy, ib)
        apart = SpectralProblem(ml, w, None)
        s_ref, parts_ref = apart.evaluate(xy, ib)
        jac_ref = apart.jacobian(xy, s_ref, parts_ref, ib)
    assert joint.poses == pytest.approx(apart.poses)  # the same poses, in one call
    assert _rel(s, s_ref) < 1e-6 and _rel(parts[0], parts_ref[0]) < 1e-6
    assert jac.shape == jac_ref.shape == (*s.shape, 3)
    assert _rel(jac, jac_ref) < 1e-6  # the same poses: the same differences


def test_a_selected_window_is_the_window_prepared_alone(ml_windows):
    ml, w = ml_windows
    w = SpectralProblem.with_fixed(ml, w)
    one = w.select(torch.tensor([1]))
    assert one.spectrum.shape[0] == one.noise_var.shape[0] == one.fixed.shape[0] == 1
    torch.testing.assert_close(one.spectrum, w.spectrum[1:])
    torch.testing.assert_close(one.fixed, w.fixed[1:])
    torch.testing.assert_close(one.azimuth_rad, w.azimuth_rad[1:])
    assert one.modulation.coef.shape[0] == 1


class _OneAtATime:
    """The same problem without `evaluate_with_jacobian`: every Jacobian in a call of its own."""

    def __init__(self, problem: SpectralProblem) -> None:
        self._p = problem

    def __getattr__(self, name: str):
        if name == "evaluate_with_jacobian":
            raise AttributeError(name)
        return getattr(self._p, name)


def test_the_jacobians_computed_ahead_leave_the_lm_path_unchanged_in_fewer_calls(ml_windows):
    """The LM's first Jacobians come with its starts, and a long accepted step's with its trial point
    (`lm_solver._trial_step`): the same iterations, points and normal matrices as one call each."""
    from rotorloc.models.physics.lm_solver import levenberg_marquardt

    ml, w = ml_windows
    w = SpectralProblem.with_fixed(ml, w)
    starts = TRUTH[:, None] + torch.tensor([[0.25, -0.2, 0.15], [-0.1, 0.3, -0.2]])[None].transpose(0, 1)
    runs = {}
    for name in ("ahead", "apart"):
        problem = SpectralProblem(ml, w, None)
        calls = []
        moving = problem._moving
        problem._moving = lambda xy, ib, f=moving, c=calls: c.append(xy.shape) or f(xy, ib)
        solver_view = problem if name == "ahead" else _OneAtATime(problem)
        with torch.no_grad():
            runs[name] = (levenberg_marquardt(solver_view, starts.clone(), w.noise_var, ml.cfg), len(calls))
    (ahead, n_ahead), (apart, n_apart) = runs["ahead"], runs["apart"]
    assert torch.equal(ahead.iterations, apart.iterations) and torch.equal(ahead.status, apart.status)
    torch.testing.assert_close(ahead.theta, apart.theta, rtol=0, atol=1e-6)
    torch.testing.assert_close(ahead.normal_matrix, apart.normal_matrix, rtol=1e-5, atol=0)
    assert int(ahead.iterations.max()) >= 2  # long steps were taken: there was something to save
    assert n_ahead <= n_apart - 3, (n_ahead, n_apart)  # 5 forward calls against 9 here


def test_the_dampings_looked_ahead_leave_the_lm_path_unchanged_in_fewer_calls(ml_windows):
    """A start whose trial steps are rejected in a run evaluates its next dampings' trials in the call
    of its current one (`lm_solver._evaluate_trials`): the same points, iterations and normal matrices,
    bit for bit, in fewer forward calls."""
    import dataclasses

    from rotorloc.models.physics.lm_solver import levenberg_marquardt

    ml, w = ml_windows
    w = SpectralProblem.with_fixed(ml, w)
    starts = TRUTH[:, None] + torch.tensor([[[0.2, -0.22, 0.33]], [[0.19, 0.25, -0.31]]])
    runs = {}
    for lookahead in (0, 3):
        problem = SpectralProblem(ml, w, None)
        calls = []
        moving = problem._moving
        problem._moving = lambda xy, ib, f=moving, c=calls: c.append(xy.shape) or f(xy, ib)
        cfg = dataclasses.replace(ml.cfg, lookahead_dampings=lookahead)
        with torch.no_grad():
            runs[lookahead] = (levenberg_marquardt(problem, starts.clone(), w.noise_var, cfg), len(calls))
    (apart, n_apart), (ahead, n_ahead) = runs[0], runs[3]
    assert torch.equal(ahead.iterations, apart.iterations) and torch.equal(ahead.status, apart.status)
    assert torch.equal(ahead.theta, apart.theta) and torch.equal(ahead.normal_matrix, apart.normal_matrix)
    assert int(apart.iterations.max()) >= 8  # a run of rejected steps: there was something to save
    assert n_ahead <= n_apart - 2, (n_ahead, n_apart)
