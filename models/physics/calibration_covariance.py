"""An honest position covariance after calibration: the nuisances' own uncertainty propagated.

A localizer on the calibrated scene fits each window's position θ with the nuisances ν fixed at
the calibration's ν̂. Its estimate then errs by the noise (Σ₀ = F_θθ⁻¹, what the ML fit reports)
and by the calibration's error δν = ν̂ − ν, through the position's sensitivity to ν:

    θ̂ − θ ≈ −G δν,   G = F_θθ⁻¹ F_θν   ⇒   Σ = F_θθ⁻¹ + G Σ_ν Gᵀ,

with Σ_ν the calibration's covariance: the inverse of the flight's information on ν with every
window's position eliminated (`nuisance_bound.calibration_information`), scaled by the joint
fit's χ²/dof where it exceeds 1 (the quasi-likelihood scale: what the model does not explain
widens what it determined).

The sensitivity G needs the window's Jacobian in every nuisance (`nuisance_bound.nuisance_jacobian`:
float64 forward evaluations per nuisance group and axis, many times the window's own fit), so the calibration measures
the term on its own flight, where the joint fit has the Jacobian anyway: the mean variance

    v = mean_j tr(G_j Σ_ν G_jᵀ) / P      (m², P = 2 coordinates),

and a later window's covariance is the fit's + v I (`Calibration.position_variance_m2`). It is
absolute, not relative to the window's own: the calibration's error is one fixed offset of the
model, whatever the noise of the window that meets it (G does not depend on the noise level).

Why not a residual-based (sandwich, or χ²-scaled) covariance alone: in rooms off by ±1.15 %
(the survey's σ of ±2 %; nominal scene, 30 dB, 12 windows) the fit's own covariance gives NEES 35
while every window's residual stays at χ²/D 0.92–1.06, inside the χ² test; with the survey's
variance NEES is 2.2 (`tests/test_calibration_covariance.py`, 2026-12-17). The
stretch is almost exactly a shift of the position, so the residual cannot see it. What the model
leaves unknown has to enter as the parameter's uncertainty — the calibration's Σ_ν, or
uncalibrated the survey's tolerance (`survey_variance_m2`).
"""

from __future__ import annotations

import numpy as np
import torch
from rotorloc.models.physics.crb import CRBConfig
from rotorloc.models.physics.nuisance_bound import calibration_information, nuisance_jacobian


def nuisance_covariance(window_info: torch.Tensor, chi2_per_dof: float = 1.0, n_pos: int = 2) -> torch.Tensor:
    """Σ_ν (K, K) of a calibration from its windows' information (J, n_pos + K, n_pos + K) over
    (θ_j, ν), the n_pos position coordinates first (whitened: in units of the noise), scaled by
    max(1, χ²/dof)."""
    keep = list(range(window_info.shape[-1]))
    info = calibration_information(window_info, keep, n_pos)
    return torch.linalg.pinv(info, hermitian=True) * max(1.0, float(chi2_per_dof))


def propagated(window_info: torch.Tensor, nu_cov: torch.Tensor, n_pos: int = 2) -> tuple[torch.Tensor, torch.Tensor]:
    """(F_θθ⁻¹ (J, D, D), G Σ_ν Gᵀ (J, D, D)) of windows with information (J, D + K, D + K), D = n_pos."""
    d = n_pos
    f_tt, f_tn = window_info[:, :d, :d], window_info[:, :d, d:]
    g = torch.linalg.solve(f_tt, f_tn)  # (J, D, K)
    return torch.linalg.inv(f_tt), g @ nu_cov @ g.transpose(1, 2)


def position_variance_m2(window_info: torch.Tensor, nu_cov: torch.Tensor, n_pos: int = 2) -> float:
    """v (m²): the mean over windows of tr(G Σ_ν Gᵀ) per coordinate (a window's covariance + v I)."""
    _, extra = propagated(window_info, nu_cov, n_pos)
    return float(extra.diagonal(dim1=1, dim2=2).mean())


def survey_variance_m2(scene, poses: torch.Tensor, phases: torch.Tensor, prior_std: dict[str, float]) -> float:
    """v (m²) of an uncalibrated scene whose nuisance groups `prior_std` are known only to a
    survey's standard deviation (one per group, in the parameter's units: a room scale's is a
    fraction), measured at windows poses (B, 3) with phases (R, N) | (B, R, N)."""
    groups = tuple(prior_std)
    jac = nuisance_jacobian(scene, poses, phases, groups, CRBConfig())
    keep = jac.columns(groups)
    info = jac.information_per_noise()[:, keep][:, :, keep]
    std = np.array([prior_std[jac.names[i].split("[")[0]] for i in keep[2:]])
    return position_variance_m2(info, torch.diag(torch.as_tensor(std**2, dtype=info.dtype)))
