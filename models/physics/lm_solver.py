"""Box-constrained Levenberg–Marquardt over K starts per window, raced (the ML fit's refinement).

A problem is a weighted complex least-squares cost over P parameters θ (P = 2 for (x, y))

    C(θ) = (1/N) Σ_{m,u} w_u |X_mu − S_mu(θ)|²,

with a forward-difference Jacobian J = ∂S/∂θ and the Gauss–Newton normal equations

    (A + λ diag A) δ = g,   A = (1/N) Σ w Re(Jᴴ J),   g = (1/N) Σ w Re(Jᴴ (X − S)).

The solver knows nothing of rooms or rotors: it sees a `LeastSquaresProblem` (the ML
localizer's `ml_estimator.SpectralProblem`; a toy one in the tests, cross-checked against
`scipy.optimize.least_squares`). Each window's noise variance σ̂² (per sample) sets the
convergence tests against the estimate's own standard error √(σ̂² tr A⁻¹) and the race
between starts (a start whose cost is worse than the best start's by `race_chi2` σ̂² stops).

One iteration per active start: the Jacobian where the point moved (a rejected step leaves
it valid: the damping grows and the same normal equations are solved again), the
convergence test at the current point, then one damped trial step clamped to the box.

A problem that offers its Jacobian (`SecantProblem`) is first tested after an accepted step
shorter than `secant_max_step_m` from the Jacobian of the last point, updated along the step
(Broyden's rank-one secant J + (ΔS − J δ) δᵀ/|δ|², exact along δ), with the model at the new
point: converged there, the new point's forward differences are not evaluated. The secant's
error across δ is ≈ k|δ| of J (k = the problem's `curvature_per_m`: S varies as e^{ikd}), which
moves the Gauss–Newton step by ≈ k|δ| √tr Σ; the secant test passes only with that much to
spare, so where it passes the exact test would have too (the same estimate; its A, and with it
the covariance, within ≈ 2k|δ|). Otherwise the forward differences are evaluated as before.

A problem that offers `evaluate_with_jacobian` (the 3-D `SpectralProblem`) evaluates the starts'
Jacobians with the starts, and a trial step too long for the secant test (after an accepted
one) with its Jacobian, kept if the step is accepted: the same iterations in fewer forward calls
(each call has a fixed cost of its own), at the price of 3 poses per such step rejected; and a
start in a run of rejected steps evaluates its next dampings' trials ahead (`lm_lookahead`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import IntEnum
from typing import NamedTuple, Protocol

import torch
from rotorloc.models.physics.lm_lookahead import Trial, evaluate_trials

BOX_TOL = 2e-6  # a point this close to a box face is on it (the box is drawn 1 µm inside the allowed one)


class FitStatus(IntEnum):
    CONVERGED = 0
    MAX_ITERATIONS = 1  # still moving after `max_iterations`
    STALLED = 2  # λ grew past `lambda_max` with a step still larger than the tolerance
    RESIDUAL_MISMATCH = 3  # converged, but the residual is inconsistent with the noise (χ² test, the caller's)


class LMSettings(Protocol):
    """The knobs the solver reads (`ml_estimator.MLConfig` is their home)."""

    max_iterations: int
    step_tol_m: float
    step_tol_rel: float
    stall_accept_rel: float
    decrease_tol_chi2: float
    lambda_init: float
    lambda_factor: float
    lambda_max: float
    race_chi2: float
    race_predicted: bool
    secant_max_step_m: float
    lookahead_dampings: int


Parts = tuple[torch.Tensor, ...] | None  # a problem's pieces of S kept for its next Jacobian (or None)


class LeastSquaresProblem(Protocol):
    """B windows' costs C over parameters θ (…, P); `ib` (Ba,) selects the windows of a call."""

    poses: float  # forward-model evaluations so far, summed over windows (the problem counts them)

    def evaluate(self, theta: torch.Tensor, ib: torch.Tensor) -> tuple[torch.Tensor, Parts]:
        """(S (Ba, G, …), its parts) at θ (Ba, G, P)."""
        ...

    def cost(self, s: torch.Tensor, ib: torch.Tensor) -> torch.Tensor:
        """C (Ba, G) float64 of model values S (Ba, G, …)."""
        ...

    def normal_equations(
        self, theta: torch.Tensor, s: torch.Tensor, parts: Parts, ib: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(A (Ba, 1, P, P), g (Ba, 1, P)) at θ (Ba, 1, P) where S = s (Ba, 1, …)."""
        ...

    def box(self) -> tuple[torch.Tensor, torch.Tensor]:
        """(lo, hi) (P,) of the allowed box."""
        ...

    def project(self, theta: torch.Tensor) -> torch.Tensor:
        """θ clamped to the box."""
        ...

    def feasible(self, theta: torch.Tensor) -> torch.Tensor:
        """(…,) bool: θ (…, P) is an allowed point (a trial step outside is rejected)."""
        ...


class SecantProblem(LeastSquaresProblem, Protocol):
    """A problem whose normal equations come from a Jacobian the solver may keep and update."""

    secant: bool  # whether the solver tests convergence from the secant-updated Jacobian first
    curvature_per_m: float  # k ≥ |∂²S| / |∂S| per metre: the secant Jacobian's relative error per metre of step

    def jacobian(self, theta: torch.Tensor, s: torch.Tensor, parts: Parts, ib: torch.Tensor) -> torch.Tensor:
        """J = ∂S/∂θ (Ba, 1, …, P) at θ (Ba, 1, P) where S = s."""
        ...

    def normal_from_jacobian(
        self, jac: torch.Tensor, s: torch.Tensor, ib: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(A (Ba, 1, P, P), g (Ba, 1, P)) from J (Ba, 1, …, P) where S = s (Ba, 1, …)."""
        ...


@dataclass
class LMState:
    """Every start's state, (B, K, …): where it is, its model there and the solver's bookkeeping."""

    theta: torch.Tensor  # (B, K, P) current point
    s: torch.Tensor  # (B, K, …) S at theta
    parts: list[torch.Tensor] | None  # the problem's parts of S at theta
    cost: torch.Tensor  # (B, K) float64 C at theta
    lam: torch.Tensor  # (B, K) damping λ
    status: torch.Tensor  # (B, K) FitStatus values
    iterations: torch.Tensor  # (B, K) trial steps taken
    active: torch.Tensor  # (B, K) bool: still iterating
    stale: torch.Tensor  # (B, K) bool: the point moved since its Jacobian
    last_decrease: torch.Tensor  # (B, K) float64: C's decrease at the last accepted step, σ̂² units
    a: torch.Tensor  # (B, K, P, P) normal matrix A at theta
    g: torch.Tensor  # (B, K, P) gradient g at theta
    ahead: torch.Tensor  # (B, K) float64: decrease the Gauss–Newton model still predicts
    jac: torch.Tensor | None = None  # (B, K, …, P) the last Jacobian (a `SecantProblem`'s), else None
    rejected: torch.Tensor | None = None  # (B, K) bool: the last trial step was rejected
    run: torch.Tensor | None = None  # (B, K) long: trial steps rejected in a row
    queued: dict[tuple[int, int], list[Trial]] = field(default_factory=dict)  # trials of the next dampings


class LMResult(NamedTuple):
    theta: torch.Tensor  # (B, K, P)
    cost: torch.Tensor  # (B, K) float64
    normal_matrix: torch.Tensor  # (B, K, P, P): A at theta (σ̂² A⁻¹ is the covariance)
    status: torch.Tensor  # (B, K) FitStatus values
    iterations: torch.Tensor  # (B, K)
    model: torch.Tensor  # (B, K, …): the problem's S at theta


def _start(problem: LeastSquaresProblem, theta: torch.Tensor, lambda_init: float) -> LMState:
    """Every start's state; a `SecantProblem` that offers `evaluate_with_jacobian` also gives the
    first iteration's Jacobians in the same forward call (the same poses, one call fewer)."""
    b, k, p = theta.shape
    dt, dev = theta.dtype, theta.device
    rows = torch.arange(b, device=dev)[:, None].expand(b, k).reshape(-1)
    joint = getattr(problem, "secant", False) and hasattr(problem, "evaluate_with_jacobian")
    jac = a = g = None
    if joint:
        s, parts, jac = problem.evaluate_with_jacobian(theta.reshape(b * k, 1, p), rows)
        if jac is not None:
            a, g = problem.normal_from_jacobian(jac, s, rows)
            jac, a, g = jac.reshape(b, k, *jac.shape[2:]), a.reshape(b, k, p, p), g.reshape(b, k, p)
    else:
        s, parts = problem.evaluate(theta.reshape(b * k, 1, p), rows)
    s = s.reshape(b, k, *s.shape[2:])
    kept = None if parts is None else [q.reshape(b, k, *q.shape[2:]) for q in parts]
    fresh = jac is not None
    return LMState(
        theta=theta,
        s=s,
        parts=kept,
        cost=problem.cost(s, torch.arange(b, device=dev)),
        lam=torch.full((b, k), lambda_init, dtype=dt, device=dev),
        status=torch.full((b, k), int(FitStatus.MAX_ITERATIONS), device=dev),
        iterations=torch.zeros(b, k, dtype=torch.long, device=dev),
        active=torch.ones(b, k, dtype=torch.bool, device=dev),
        stale=torch.full((b, k), not fresh, dtype=torch.bool, device=dev),
        last_decrease=torch.full((b, k), math.inf, dtype=torch.float64, device=dev),
        a=a if fresh else torch.zeros(b, k, p, p, dtype=dt, device=dev),
        g=g if fresh else torch.zeros(b, k, p, dtype=dt, device=dev),
        ahead=torch.zeros(b, k, dtype=torch.float64, device=dev),
        jac=jac,
        rejected=torch.zeros(b, k, dtype=torch.bool, device=dev),
        run=torch.zeros(b, k, dtype=torch.long, device=dev),
    )


def _refresh_jacobians(problem: LeastSquaresProblem, st: LMState) -> None:
    """A, g at every active start whose point moved."""
    jb, jk = torch.nonzero(st.active & st.stale, as_tuple=True)
    if not len(jb):
        return
    pj = None if st.parts is None else tuple(q[jb, jk][:, None] for q in st.parts)
    theta, s = st.theta[jb, jk][:, None], st.s[jb, jk][:, None]
    if getattr(problem, "secant", False):
        jac = problem.jacobian(theta, s, pj, jb)
        if st.jac is None:
            st.jac = torch.zeros(*st.theta.shape[:2], *jac.shape[2:], dtype=jac.dtype, device=jac.device)
        st.jac[jb, jk] = jac[:, 0]
        a, g = problem.normal_from_jacobian(jac, s, jb)
    else:
        a, g = problem.normal_equations(theta, s, pj, jb)
    st.a[jb, jk], st.g[jb, jk] = a[:, 0], g[:, 0]
    st.stale[jb, jk] = False


def _converged(a, g, at, nv, last_decrease, lo, hi, cfg: LMSettings, slack_rel: torch.Tensor | float = 0.0):
    """(done, small, gᵀA⁻¹g or None) of the convergence test at points at (Ba, P) with A, g there;
    `slack_rel` (Ba,): the step's possible error in units of √tr Σ, added to its length.

    Converged: the undamped Gauss–Newton step from here is negligible against the estimate's
    own standard error √tr Σ (the forward-difference Jacobian's O(h) error leaves a spurious
    step of that relative size); at a face of the allowed box only the inward part of the step
    counts (a constrained optimum: KKT)."""
    full = torch.linalg.solve(a, g[..., None])[..., 0]
    gn = torch.where(((at <= lo + BOX_TOL) & (full < 0)) | ((at >= hi - BOX_TOL) & (full > 0)), 0.0, full)
    std = torch.sqrt(nv * torch.linalg.inv(a).diagonal(dim1=-2, dim2=-1).sum(-1))
    ahead = None
    if cfg.race_predicted:  # gᵀA⁻¹g: C(θ) − min of the Gauss–Newton model
        ahead = (g * full).sum(-1).clamp(min=0).double()
    length = gn.norm(dim=-1) + slack_rel * std
    small = length < torch.clamp(cfg.stall_accept_rel * std, min=10 * cfg.step_tol_m)
    # (floored at 10 × step_tol_m: noiseless, σ̂ sits at the noise floor and the float32
    # forward-difference Jacobian leaves steps of a few µm)
    done = (length < torch.clamp(cfg.step_tol_rel * std, min=cfg.step_tol_m)) | (
        small & (last_decrease < cfg.decrease_tol_chi2)
    )
    return done, small, ahead


def levenberg_marquardt(
    problem: LeastSquaresProblem, theta: torch.Tensor, noise_var: torch.Tensor, cfg: LMSettings
) -> LMResult:
    """Refine starts θ (B, K, P) (modified in place) of B windows with noise variances σ̂² (B,)."""
    nv = noise_var
    st = _start(problem, theta, cfg.lambda_init)
    lo, hi = problem.box()
    for _ in range(cfg.max_iterations):
        _refresh_jacobians(problem, st)
        ib, ik = torch.nonzero(st.active, as_tuple=True)
        if not len(ib):
            break
        a, g, at = st.a[ib, ik], st.g[ib, ik], st.theta[ib, ik]
        done, small, ahead = _converged(a, g, at, nv[ib], st.last_decrease[ib, ik], lo, hi, cfg)
        if ahead is not None:
            st.ahead[ib, ik] = ahead
        st.status[ib[done], ik[done]] = int(FitStatus.CONVERGED)
        st.active[ib[done], ik[done]] = False
        keep = ~done
        ib, ik, a, g, small = ib[keep], ik[keep], a[keep], g[keep], small[keep]
        if not len(ib):
            break
        _trial_step(problem, st, ib, ik, a, g, small, nv, cfg)
    return LMResult(st.theta, st.cost, st.a, st.status, st.iterations, st.s)


def _trial_step(problem, st: LMState, ib, ik, a, g, small, nv, cfg: LMSettings) -> None:
    """One damped step per start (ib, ik), accepted where it lowers C; then the damping, the
    stall test and the race."""
    xa = st.theta[ib, ik][:, None]
    trial, inside, s_t, parts_t, ct, ahead_jac, jac_t = evaluate_trials(problem, st, ib, ik, a, g, xa, cfg)
    better = inside[:, 0] & (ct < st.cost[ib, ik])
    st.rejected[ib, ik] = ~better
    st.run[ib, ik] = torch.where(better, 0, st.run[ib, ik] + 1)
    bb, bk = ib[better], ik[better]
    for key in zip(bb.tolist(), bk.tolist(), strict=True):  # moved: its queued trials are another point's
        st.queued.pop(key, None)
    s_before = st.s[bb, bk] if st.jac is not None else None
    st.last_decrease[bb, bk] = ((st.cost[bb, bk] - ct[better]) / nv[bb]).double()
    st.ahead[bb, bk] = (st.ahead[bb, bk] - (st.cost[bb, bk] - ct[better]).double()).clamp(min=0)
    st.theta[bb, bk], st.s[bb, bk], st.cost[bb, bk] = trial[better, 0], s_t[better, 0], ct[better]
    if st.parts is not None:
        for kept, new in zip(st.parts, parts_t, strict=True):
            kept[bb, bk] = new[better, 0]
    st.stale[bb, bk] = True
    if jac_t is not None:  # the accepted long steps' Jacobians, computed ahead: A, g as `_refresh_jacobians`
        use = better[ahead_jac]  # (n_ahead,) of the rows that have one
        jb, jk = ib[ahead_jac][use], ik[ahead_jac][use]
        if len(jb):
            jac = jac_t[use]
            a_j, g_j = problem.normal_from_jacobian(jac, st.s[jb, jk][:, None], jb)
            st.jac[jb, jk], st.a[jb, jk], st.g[jb, jk] = jac[:, 0], a_j[:, 0], g_j[:, 0]
            st.stale[jb, jk] = False
    if s_before is not None and len(bb):
        _secant_test(problem, st, bb, bk, trial[better, 0] - xa[better, 0], s_before, nv, cfg)
    st.lam[ib, ik] = torch.where(better, st.lam[ib, ik] / cfg.lambda_factor, st.lam[ib, ik] * cfg.lambda_factor)
    st.iterations[ib, ik] += 1
    # no descent left (λ at its cap): a minimum to within the Jacobian's accuracy if the
    # remaining step is small against the standard error, else stalled
    capped = ~better & (st.lam[ib, ik] > cfg.lambda_max)
    for flag, status in ((capped & small, FitStatus.CONVERGED), (capped & ~small, FitStatus.STALLED)):
        st.status[ib[flag], ik[flag]] = int(status)
        st.active[ib[flag], ik[flag]] = False
    # race: a start in a basin already worse than the best by race_chi2 stops there (with
    # race_predicted, even after the decrease its quadratic model still expects: a start
    # still far from its own minimum is not yet behind)
    reach = st.cost.double() - st.ahead
    behind = (reach - st.cost.double().min(1, keepdim=True).values) / nv[:, None] > cfg.race_chi2
    st.active &= ~behind


def _secant_test(problem, st: LMState, bb, bk, delta, s_before, nv, cfg: LMSettings) -> None:
    """The convergence test at starts (bb, bk) just moved by δ (Ba, P) from where S was s_before,
    from their Jacobian updated along δ (module docstring); the converged ones stop there."""
    short = (delta.norm(dim=-1) <= cfg.secant_max_step_m) & (delta.norm(dim=-1) > 0)
    bb, bk, delta, s_before = bb[short], bk[short], delta[short], s_before[short]
    if not len(bb):
        return
    jac = st.jac[bb, bk]  # (Ba, …, P)
    d = delta.to(jac.real.dtype).reshape(len(bb), *([1] * (jac.dim() - 2)), -1)  # (Ba, 1…, P)
    miss = (st.s[bb, bk] - s_before) - (jac * d).sum(-1)  # ΔS − J δ
    jac = jac + miss[..., None] * d / (d * d).sum(-1, keepdim=True)
    s = st.s[bb, bk][:, None]
    a, g = problem.normal_from_jacobian(jac[:, None], s, bb)
    a, g = a[:, 0], g[:, 0]
    lo, hi = problem.box()
    slack = problem.curvature_per_m * delta.norm(dim=-1)
    done, _, ahead = _converged(a, g, st.theta[bb, bk], nv[bb], st.last_decrease[bb, bk], lo, hi, cfg, slack)
    db, dk = bb[done], bk[done]
    st.a[db, dk], st.g[db, dk] = a[done], g[done]
    if ahead is not None:
        st.ahead[db, dk] = ahead[done]
    st.status[db, dk] = int(FitStatus.CONVERGED)
    st.active[db, dk] = False
    st.stale[db, dk] = False
