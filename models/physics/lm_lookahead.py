"""Levenberg–Marquardt's trial steps, with the dampings of a run of rejections evaluated ahead (`lm_solver`).

A start whose trial step is rejected keeps its point, its normal matrix A and gradient g: only the
damping λ grows (× `lambda_factor`), so the trial points of its next iterations are known before they
come. A forward call has a fixed cost of its own (≈ 1.5 ms on the 2-core VM against ≈ 0.6 ms a pose,
benchmarks/RESULTS.md), and a 3-D fit in a flat valley rejects up to 11 steps in a row: evaluating
the next dampings' trials in the call of the current one takes the same path (the same points,
models and decisions, bit for bit: tests/test_ml_3d_search_paths.py) in fewer calls.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import torch

if TYPE_CHECKING:
    from rotorloc.models.physics.lm_solver import LMSettings, LMState


class Trial(NamedTuple):
    """One start's trial step evaluated ahead, at damping `lam` (a run of rejected steps: `_trial_step`)."""

    lam: float
    theta: torch.Tensor  # (1, P)
    inside: torch.Tensor  # () bool
    s: torch.Tensor  # (1, …)
    parts: tuple[torch.Tensor, ...] | None  # each (1, …)
    cost: torch.Tensor  # () float64


def damped_trials(problem, a, g, xa, lam) -> tuple[torch.Tensor, torch.Tensor]:
    """(trial points (Ba, 1, P), inside (Ba, 1)): the damped steps (A + λ diag A) δ = g from xa, clamped to
    the box; a step out of the allowed set stays at xa (and is rejected)."""
    damp = a + lam[:, None, None] * torch.diag_embed(torch.diagonal(a, dim1=-2, dim2=-1))
    step = torch.linalg.solve(damp, g[..., None])[..., 0]  # (Ba, P)
    trial = problem.project(xa + step[:, None])
    inside = problem.feasible(trial)
    return torch.where(inside[..., None], trial, xa), inside


def evaluate_trials(problem, st: LMState, ib, ik, a, g, xa, cfg: LMSettings):
    """Every start's (ib, ik) trial point and its model: (trial (Ba, 1, P), inside (Ba, 1), S (Ba, 1, …), its
    parts, C (Ba,), the rows whose Jacobian came along (Ba,) bool or None, those Jacobians or None).

    A start whose steps are being rejected keeps its point, A and g: only λ grows (× `lambda_factor`), so
    its next trial points are known now. With `lookahead_dampings` d, a start r steps into such a run
    also evaluates the next min(r, d) dampings' trials in this call (`LMState.queued`), and its next
    iterations take them from there: the same trial points, models and decisions, in fewer calls (a
    run of 10 rejections in 4 instead of 10), each ahead trial a pose spent if the run ends first."""
    lam = st.lam[ib, ik]
    keys = list(zip(ib.tolist(), ik.tolist(), strict=True))
    lam_f = lam.tolist()
    queued = [st.queued.get(key) for key in keys]
    ready = [q is not None and len(q) > 0 and q[0].lam == lf for q, lf in zip(queued, lam_f, strict=True)]
    need = [i for i, r in enumerate(ready) if not r]
    # the dampings evaluated ahead: rows in a run of rejections that are evaluated anyway
    extra: list[tuple[int, float]] = []
    if cfg.lookahead_dampings > 0 and getattr(problem, "secant", False):  # (the 2-D fit keeps its pinned path)
        runs = st.run[ib, ik].tolist()
        for i in need:
            lt = lam[i]
            for _ in range(min(runs[i], cfg.lookahead_dampings)):
                lt = lt * cfg.lambda_factor  # (as `lm_solver._trial_step` grows it: the same float)
                if float(lt) > cfg.lambda_max:
                    break
                extra.append((i, float(lt)))
    n = len(keys)
    trial = torch.empty_like(xa)
    inside = torch.zeros(n, 1, dtype=torch.bool, device=xa.device)
    ahead_jac = jac_t = None
    s_t = parts_t = ct = None
    if need:
        rows = torch.tensor(need + [i for i, _ in extra], device=xa.device)
        lam_e = torch.cat([lam[need], torch.tensor([lf for _, lf in extra], dtype=lam.dtype, device=lam.device)])
        t_e, in_e = damped_trials(problem, a[rows], g[rows], xa[rows], lam_e)
        ib_e = ib[rows]
        n_need = len(need)
        rows_jac = None
        if st.jac is not None and hasattr(problem, "evaluate_with_jacobian"):
            # a long step (no secant test) after an accepted one: its Jacobian in the same call, used if it is
            # accepted (the one the next iteration would evaluate there), else dropped — fewer calls, same path
            long_step = (t_e - xa[rows])[:, 0].norm(dim=-1) > cfg.secant_max_step_m
            rows_jac = in_e[:, 0] & ~st.rejected[ib_e, ik[rows]] & long_step
            rows_jac[n_need:] = False
        if rows_jac is not None and bool(rows_jac.any()):
            s_e, parts_e, jac_t = problem.evaluate_with_jacobian(t_e, ib_e, rows_jac)
        else:
            (s_e, parts_e), rows_jac = problem.evaluate(t_e, ib_e), None
        c_e = problem.cost(s_e, ib_e)[:, 0]
        for j, (i, lf) in enumerate(extra, start=n_need):  # queued for the iterations to come
            part = None if parts_e is None else tuple(q[j : j + 1] for q in parts_e)
            st.queued.setdefault(keys[i], []).append(
                Trial(lf, t_e[j : j + 1], in_e[j, 0], s_e[j : j + 1], part, c_e[j])
            )
        if len(need) == n:  # (the usual case: no start took a queued trial)
            t_n, i_n, s_n, p_n, c_n = t_e[:n], in_e[:n], s_e[:n], parts_e, c_e[:n]
            if p_n is not None:
                p_n = tuple(q[:n] for q in p_n)
            if rows_jac is not None:
                ahead_jac = rows_jac[:n]
            return t_n, i_n, s_n, p_n, c_n, ahead_jac, jac_t
        s_t = s_e.new_empty((n, *s_e.shape[1:]))
        parts_t = None if parts_e is None else tuple(q.new_empty((n, *q.shape[1:])) for q in parts_e)
        ct = c_e.new_empty(n)
        idx = torch.tensor(need, device=xa.device)
        trial[idx], inside[idx], s_t[idx], ct[idx] = t_e[:n_need], in_e[:n_need], s_e[:n_need], c_e[:n_need]
        if parts_t is not None:
            for kept, new in zip(parts_t, parts_e, strict=True):
                kept[idx] = new[:n_need]
        if rows_jac is not None:
            ahead_jac = torch.zeros(n, dtype=torch.bool, device=xa.device)
            ahead_jac[idx] = rows_jac[:n_need]
    for i, r in enumerate(ready):  # the trials evaluated ahead, in the order their dampings come
        if not r:
            continue
        q = st.queued[keys[i]].pop(0)
        if s_t is None:
            s_t = q.s.new_empty((n, *q.s.shape[1:]))
            parts_t = None if q.parts is None else tuple(p.new_empty((n, *p.shape[1:])) for p in q.parts)
            ct = q.cost.new_empty(n)
        trial[i], inside[i, 0], s_t[i], ct[i] = q.theta, q.inside, q.s[0], q.cost
        if parts_t is not None:
            for kept, new in zip(parts_t, q.parts, strict=True):
                kept[i] = new[0]
    return trial, inside, s_t, parts_t, ct, ahead_jac, jac_t
