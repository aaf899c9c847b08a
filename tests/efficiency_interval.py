"""Acceptance intervals for efficiency tests, from the stated result and the χ² sampling law.

An unbiased estimator whose errors e are Gaussian with covariance κ² F⁻¹ (κ = its RMS over
the Cramér–Rao bound, F the Fisher information) has eᵀ F e ~ κ² χ²₂ per window, so over N
independent windows the statistic

    T = (1/2N) Σ_i e_iᵀ F_i e_i  ~  κ² χ²_{2N} / 2N.

The project states κ ∈ [0.88, 1.08] for every modulation from 30 to 60 dB: the range of the
30–60 dB rows of `reports/eval/efficiency/*/efficiency.json` (192 windows each; summarized in
`benchmarks/HISTORY.md`, "every row is 0.88–1.08"; `tests/test_reports.py` holds the constant
to those files), and 0.92–1.07 at 20 dB. A test of N windows accepts T in

    [0.88² χ²_{2N}(0.005) / 2N,  1.08² χ²_{2N}(0.995) / 2N]

— the stated range widened by the 99 % sampling interval of N windows, nothing guessed. Only
a test with enough windows can then tell the stated 1.08 from the 1.2 target (κ² = 1.44).
"""

from __future__ import annotations

import numpy as np
from scipy.stats import chi2

STATED_RMS_OVER_CRB = (0.88, 1.08)  # reports/eval/efficiency/*: ML at 30–60 dB, all six modulations
STATED_SNRS_DB = (30.0, 40.0, 60.0)
CONFIDENCE = 0.99


def mahalanobis_interval(
    n_windows: int,
    stated: tuple[float, float] = STATED_RMS_OVER_CRB,
    confidence: float = CONFIDENCE,
    dim: int = 2,
) -> tuple[float, float]:
    """(low, high) for T = mean(eᵀ F e)/P over `n_windows` windows of an estimator within `stated`;
    P = `dim` coordinates a window (2: x, y; 3: x, y, z), so T ~ κ² χ²_{PN} / PN."""
    dof = dim * n_windows
    tail = (1 - confidence) / 2
    return (
        stated[0] ** 2 * chi2.ppf(tail, dof) / dof,
        stated[1] ** 2 * chi2.ppf(1 - tail, dof) / dof,
    )


def mahalanobis_statistic(errors_m: np.ndarray, fisher: np.ndarray) -> float:
    """T = mean over windows of eᵀ F e / P; errors (N, P) in m, Fisher (N, P, P) in 1/m²."""
    return float(np.einsum("bi,bij,bj->b", errors_m, fisher, errors_m).mean() / errors_m.shape[-1])


def inflate(errors_m: np.ndarray, fisher: np.ndarray, kappa: float, rng: np.random.Generator) -> np.ndarray:
    """The errors of a deliberately worse estimator: plus independent Gaussian noise of covariance
    (κ² − 1) F⁻¹, so that an efficient estimator becomes κ × the bound."""
    cov = (kappa**2 - 1) * np.linalg.inv(fisher)
    return errors_m + np.einsum("bij,bj->bi", np.linalg.cholesky(cov), rng.standard_normal(errors_m.shape))


def bias_along_weakest(fisher: np.ndarray, sigmas: float) -> np.ndarray:
    """A bias of `sigmas` bound standard deviations along each window's least informed direction."""
    val, vec = np.linalg.eigh(fisher)  # ascending: column 0 is the weakest direction
    return sigmas * vec[:, :, 0] / np.sqrt(val[:, :1])
