"""The ML fit's parts: the Levenberg–Marquardt solver against scipy's, and the whole fit against
the estimates it gave before it was split into likelihood, solver and restart policies."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from rotorloc.models.harness import simulate_windows
from rotorloc.models.physics.lm_solver import FitStatus, levenberg_marquardt
from rotorloc.models.physics.ml_estimator import MaximumLikelihoodLocalizer, MLConfig
from rotorloc.models.physics.robust_bins import RobustConfig
from rotorloc.sim.presets import preset
from rotorloc.sim.scene import Scene
from scipy.optimize import least_squares

N_SAMPLES = 64  # the toy's "period": C = (1/N) Σ w |X − S|², as the spectral model's


class DecayingPhasor:
    """A small weighted complex least-squares problem, θ = (decay, frequency):

    S_mu(θ) = g_m exp((−θ₀ + iθ₁) t_u) on U bins and M channels of gains g_m, exact Jacobian
    ∂S/∂θ₀ = −t S, ∂S/∂θ₁ = i t S; the box [lo, hi]."""

    def __init__(self, x: torch.Tensor, lo: tuple[float, float], hi: tuple[float, float]) -> None:
        self.x = x  # (B, M, U) complex128
        self.t = torch.linspace(0.0, 1.0, x.shape[-1], dtype=torch.float64)
        self.gain = torch.linspace(0.5, 1.5, x.shape[-2], dtype=torch.float64)
        self.w = torch.full((x.shape[-1],), 2.0, dtype=torch.float64)
        self.w[[0, -1]] = 1.0
        self.lo, self.hi = torch.tensor(lo, dtype=torch.float64), torch.tensor(hi, dtype=torch.float64)
        self.poses = 0.0

    def model(self, theta: torch.Tensor) -> torch.Tensor:  # (…, 2) → (…, M, U)
        rate = torch.complex(-theta[..., 0], theta[..., 1])[..., None, None]
        return self.gain[:, None] * torch.exp(rate * self.t)

    def evaluate(self, theta, ib):
        self.poses += theta.shape[0] * theta.shape[1]
        return self.model(theta), None

    def cost(self, s, ib):
        return (self.w * (self.x[ib][:, None] - s).abs() ** 2).sum((-2, -1)) / N_SAMPLES

    def normal_equations(self, theta, s, parts, ib):
        jac = torch.stack([-self.t * s, 1j * self.t * s], -1)  # (Ba, 1, M, U, 2)
        wj = self.w[:, None] * jac
        a = torch.einsum("bkmui,bkmuj->bkij", wj.conj(), jac).real / N_SAMPLES
        g = torch.einsum("bkmui,bkmu->bki", wj.conj(), self.x[ib][:, None] - s).real / N_SAMPLES
        return a, g

    def box(self):
        return self.lo, self.hi

    def project(self, theta):
        return torch.minimum(torch.maximum(theta, self.lo), self.hi)

    def feasible(self, theta):
        return ((theta >= self.lo) & (theta <= self.hi)).all(-1)

    def scipy_fit(self, b: int, start: np.ndarray, method: str) -> np.ndarray:
        """scipy.optimize.least_squares on the same cost: residuals √(w/N) (Re, Im)(X − S)."""
        x, sw = self.x[b].numpy(), np.sqrt(self.w.numpy() / N_SAMPLES)

        def residual(th: np.ndarray) -> np.ndarray:
            r = (x - self.model(torch.as_tensor(th)).numpy()) * sw
            return np.concatenate([r.real.ravel(), r.imag.ravel()])

        def jacobian(th: np.ndarray) -> np.ndarray:
            s = self.model(torch.as_tensor(th)).numpy()
            t = self.t.numpy()
            cols = [(t * s * sw), (-1j * t * s * sw)]  # ∂r/∂θ = −∂S/∂θ, weighted
            return np.stack([np.concatenate([c.real.ravel(), c.imag.ravel()]) for c in cols], -1)

        bounds = (self.lo.numpy(), self.hi.numpy()) if method == "trf" else (-np.inf, np.inf)
        tol = dict(xtol=1e-15, ftol=1e-15, gtol=1e-15)
        return least_squares(residual, start, jac=jacobian, bounds=bounds, method=method, **tol).x


def _toy(truth: torch.Tensor, sigma: float, seed: int, lo=(0.0, 0.0), hi=(5.0, 12.0)):
    """B windows of the toy at truths (B, 2) with complex bin noise of variance N σ² (as the rfft's)."""
    gen = torch.Generator().manual_seed(seed)
    clean = DecayingPhasor(torch.zeros(len(truth), 4, 24, dtype=torch.complex128), lo, hi).model(truth)
    noise = torch.complex(*(torch.randn(2, *clean.shape, generator=gen, dtype=torch.float64)))
    x = clean + noise * sigma * math.sqrt(N_SAMPLES / 2)
    return DecayingPhasor(x, lo, hi)


def _std(problem: DecayingPhasor, theta: torch.Tensor, sigma: float) -> torch.Tensor:
    """√(σ² tr A⁻¹) (B,) at θ (B, 2): the estimate's standard error, the solver's yardstick."""
    s = problem.model(theta)[:, None]
    a, _ = problem.normal_equations(theta[:, None], s, None, torch.arange(len(theta)))
    return (sigma**2 * torch.linalg.inv(a[:, 0]).diagonal(dim1=-2, dim2=-1).sum(-1)).sqrt()


def test_the_solver_finds_scipys_levenberg_marquardt_minimum():
    truth = torch.tensor([[1.0, 3.0], [2.5, 7.0], [0.4, 9.5], [3.3, 1.2]], dtype=torch.float64)
    sigma = 0.02
    problem = _toy(truth, sigma, seed=1)
    starts = truth + torch.tensor([[0.5, -0.4], [-0.3, 0.5], [0.2, 0.3], [-0.4, -0.3]], dtype=torch.float64)
    fit = levenberg_marquardt(problem, starts[:, None].clone(), torch.full((4,), sigma**2), MLConfig())
    assert (fit.status[:, 0] == int(FitStatus.CONVERGED)).all(), fit.status
    ours = fit.theta[:, 0]
    theirs = torch.tensor(np.stack([problem.scipy_fit(b, starts[b].numpy(), "lm") for b in range(4)]))
    std = _std(problem, theirs, sigma)
    # converged means a remaining Gauss–Newton step below 2 % of the standard error (`step_tol_rel`)
    assert float(((ours - theirs).norm(dim=-1) / std).max()) < 0.03
    assert float((ours - truth).norm(dim=-1).max()) > 1e-3  # the noise moved the optimum: not a trivial test
    c_theirs = problem.cost(problem.model(theirs)[:, None], torch.arange(4))[:, 0]
    excess = (fit.cost[:, 0] - c_theirs) / sigma**2  # in σ² units: what the 2 % step leaves
    assert -1e-9 < float(excess.min()) and float(excess.max()) < 1e-3


def test_the_solver_stops_on_the_box_where_scipy_does():
    """Truths past the box's faces: the constrained minimum lies on the face (KKT), as scipy's
    bounded trust-region solver finds it."""
    truth = torch.tensor([[-0.3, 4.0], [2.0, 12.6]], dtype=torch.float64)
    sigma = 0.01
    problem = _toy(truth, sigma, seed=2)
    starts = torch.tensor([[0.8, 4.5], [2.4, 11.5]], dtype=torch.float64)
    fit = levenberg_marquardt(problem, starts[:, None].clone(), torch.full((2,), sigma**2), MLConfig())
    assert (fit.status[:, 0] == int(FitStatus.CONVERGED)).all(), fit.status
    ours = fit.theta[:, 0]
    theirs = torch.tensor(np.stack([problem.scipy_fit(b, starts[b].numpy(), "trf") for b in range(2)]))
    assert float(ours[0, 0]) == 0.0 and float(theirs[0, 0]) == pytest.approx(0.0, abs=1e-9)  # on the face θ₀ = lo
    assert float(ours[1, 1]) == 12.0 and float(theirs[1, 1]) == pytest.approx(12.0, abs=1e-9)  # θ₁ = hi
    std = _std(problem, theirs, sigma)
    assert float(((ours - theirs).norm(dim=-1) / std).max()) < 0.03


def test_the_race_stops_the_start_in_the_worse_basin_and_the_cap_stops_the_rest():
    truth = torch.tensor([[1.0, 3.0]], dtype=torch.float64)
    sigma = 0.02
    problem = _toy(truth, sigma, seed=3)
    starts = torch.tensor([[[1.1, 3.1], [1.0, 9.0]]], dtype=torch.float64)  # the true basin, a far one
    fit = levenberg_marquardt(problem, starts.clone(), torch.full((1,), sigma**2), MLConfig())
    assert int(fit.status[0, 0]) == int(FitStatus.CONVERGED)
    assert float(fit.cost[0, 1] - fit.cost[0, 0]) / sigma**2 > MLConfig().race_chi2
    assert int(fit.status[0, 1]) == int(FitStatus.MAX_ITERATIONS)  # stopped by the race, not converged
    far = starts[:, :1].clone() + 1.0
    short = levenberg_marquardt(problem, far, torch.full((1,), sigma**2), MLConfig(max_iterations=1))
    assert int(short.status[0, 0]) == int(FitStatus.MAX_ITERATIONS) and int(short.iterations[0, 0]) == 1


# ---- the whole fit, against main before the split (same windows, same seeds) ----------------
SCENE = Scene()
POSITIONS = [[2.3, 1.7], [0.96, 3.2], [4.05, 0.98], [3.4, 3.9]]  # mid-room, and three beside walls
AZIMUTHS = [0.4, 2.1, 4.0, 5.5]
# (config, noise seed, SNR dB, modulation) → (positions, statuses, iterations, evaluations/window),
# printed by `fit` on main at 63af008 before the split
BEFORE = {
    "default": (
        (MLConfig(), 21, 20.0, "slow_sine"),
        [
            [2.2728543281555176, 1.688378930091858],
            [0.9587847590446472, 3.2366909980773926],
            [4.045567035675049, 0.9806005358695984],
            [3.4037201404571533, 3.8980541229248047],
        ],
        [0, 0, 0, 0],
        [5, 4, 2, 9],
        62.0,
        [0.9502597012091536, 0.9670626046555654, 1.0458040136037177, 1.0839636801308041],
    ),
    "plain": (
        # (without `robust_bins`: its refit of the mismatched window comes after the policies pinned here)
        (
            MLConfig(separable_grid=False, separable_jacobian=False, robust=RobustConfig(enabled=False)),
            22,
            40.0,
            "gradual_frequency",
        ),
        [
            [2.3060028553009033, 1.7028605937957764],
            [0.960059642791748, 3.1912448406219482],
            [4.0456647872924805, 0.9799924492835999],
            [3.401907444000244, 3.899832010269165],
        ],
        [0, 0, 3, 0],
        [2, 2, 2, 10],
        96.5,
        [1.0351269337905993, 1.0272958157998422, 1.5948810344136877, 1.047728455982438],
    ),
}


@pytest.mark.parametrize("name", sorted(BEFORE))
def test_a_fixed_seed_fit_gives_the_estimates_it_gave_before_the_split(name):
    """`default`: separable grid and Jacobian, the restart policies (three windows beside walls);
    `plain`: every pose summed, and a residual mismatch that runs every policy."""
    (cfg, seed, snr_db, modulation), pos, status, iterations, evaluations, ratio = BEFORE[name]
    gen = torch.Generator().manual_seed(seed)
    ph = torch.as_tensor(preset(modulation).phase_samples(SCENE.period_samples), dtype=torch.float32)
    truth, az = torch.tensor(POSITIONS), torch.tensor(AZIMUTHS)
    sig, real = simulate_windows(SCENE.tensors(torch.float32), truth, az, ph, snr_db, math.inf, gen)
    fit = MaximumLikelihoodLocalizer(SCENE, cfg).fit(sig, real, az)
    torch.testing.assert_close(fit.position_m, torch.tensor(pos), rtol=0, atol=2e-6)  # float32 ulps
    assert fit.status.tolist() == status and fit.iterations.tolist() == iterations
    assert fit.evaluations == pytest.approx(evaluations, abs=1e-9)
    # (the ratios since σ̂² is a median over the noise bins, `SpectralModel.measure`: ≤ 6 % from the mean's)
    torch.testing.assert_close(fit.residual_ratio, torch.tensor(ratio, dtype=torch.float64), rtol=1e-5, atol=0)
