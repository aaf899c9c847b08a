"""Confidence intervals for the RMS errors the reports compare (bootstrap over test positions).

The windows of one test position share its position (and, aggregated, are one estimate), so
they are not independent draws: the bootstrap resamples positions, each with all its windows.
Two localizers evaluated on the same windows are compared by the ratio of their RMS errors,
resampled jointly (paired): the interval of the ratio is far narrower than two separate
intervals would suggest. An estimator's efficiency (RMS over the Cramér–Rao bound on the same
windows) is paired the same way with the bound's per-window values.

The interval is the percentile bootstrap: BOOTSTRAP_DRAWS resamples of the positions, with
replacement, from a generator seeded by BOOTSTRAP_SEED, so a report regenerates exactly. With
few positions (8 in the robustness sweeps) it is a rough interval, and too narrow rather than
too wide (the percentile bootstrap from n clusters spreads like a variance over n, not n − 1).
"""

from __future__ import annotations

import math

import numpy as np
from rotorloc.models.harness import EvalReport

BOOTSTRAP_DRAWS = 2000
BOOTSTRAP_SEED = 0


def _squared_errors(report: EvalReport, aggregated: bool) -> tuple[np.ndarray, np.ndarray]:
    """(sum of squared errors, number of windows) per test position, (P,) each."""
    if aggregated:
        err = np.linalg.norm(report.aggregated_m - report.positions_m, axis=-1)
        has = report.ok.any(1)
        return np.where(has, err**2, 0.0), has.astype(float)
    err = report.errors_m()
    return np.where(report.ok, err**2, 0.0).sum(1), report.ok.sum(1).astype(float)


def _draws(n_positions: int, draws: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, n_positions, size=(draws, n_positions))


def _ratio_interval(
    sa: np.ndarray, na: np.ndarray, sb: np.ndarray, nb: np.ndarray, level: float, draws: int
) -> tuple[float, float]:
    """Percentile interval of √((Σ sa / Σ na) / (Σ sb / Σ nb)) over resampled positions."""
    idx = _draws(len(sa), draws, BOOTSTRAP_SEED)
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = np.sqrt((sa[idx].sum(1) / na[idx].sum(1)) / (sb[idx].sum(1) / nb[idx].sum(1)))
    if not np.isfinite(ratio).any():
        return math.nan, math.nan
    lo, hi = np.nanpercentile(ratio, [50 * (1 - level), 50 * (1 + level)])
    return float(lo), float(hi)


def rms_interval(
    report: EvalReport, aggregated: bool = False, level: float = 0.95, draws: int = BOOTSTRAP_DRAWS
) -> tuple[float, float]:
    """(low, high) percentile-bootstrap interval of the RMS error, metres."""
    sq, n = _squared_errors(report, aggregated)
    return _ratio_interval(sq, n, np.ones_like(sq), np.ones_like(n), level, draws)


def rms_ratio_interval(
    a: EvalReport, b: EvalReport, aggregated: bool = False, level: float = 0.95, draws: int = BOOTSTRAP_DRAWS
) -> tuple[float, float]:
    """(low, high) paired-bootstrap interval of RMS(a) / RMS(b) on the same test positions."""
    if a.positions_m.shape != b.positions_m.shape or not np.allclose(a.positions_m, b.positions_m):
        raise ValueError("a paired interval needs both localizers on the same test positions")
    return _ratio_interval(*_squared_errors(a, aggregated), *_squared_errors(b, aggregated), level, draws)


def efficiency_interval(
    report: EvalReport,
    bound_m: np.ndarray,
    aggregated: bool = False,
    level: float = 0.95,
    draws: int = BOOTSTRAP_DRAWS,
) -> tuple[float, float]:
    """(low, high) paired-bootstrap interval of RMS / bound on the report's windows.

    bound_m: the bound's RMS per window (P, J), or per position (P,) when aggregated; taken
    over the same windows as the error (the accepted ones; positions with an aggregate)."""
    sa, na = _squared_errors(report, aggregated)
    keep = report.ok.any(1) if aggregated else report.ok
    if bound_m.shape != keep.shape:
        raise ValueError(f"the bound has shape {bound_m.shape}, the report's windows {keep.shape}")
    sb = np.where(keep, bound_m**2, 0.0)
    return _ratio_interval(sa, na, sb if aggregated else sb.sum(1), na, level, draws)
