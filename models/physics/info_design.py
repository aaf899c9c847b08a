"""Phases designed for information: the modulation that minimises the Cramér–Rao bound.

Objective over a fixed set of design poses (positions × azimuths) at a sensor SNR:

    L(β) = mean_poses tr F⁻¹(pose; φ(β))          ("mean", m²)
    L(β) = softmax-weighted worst tr F⁻¹          ("worst", temperature `worst_temperature`)

with φ(β) the paper's cosine-basis modulation (`sim.modulation.phase`, β (R, K) rad/s)
and F from `crb.information_per_noise`, differentiable in β through the modulation
coefficients of exp(i 2h φ). Adam on β, then `sim.governor.govern` makes the plan satisfy
every hard limit (`sim.limits`) — the same limits the end-to-end learned modulation obeys.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
from rotorloc.models.physics.crb import CRBConfig, information_per_noise
from rotorloc.models.physics.spectral_model import SpectralModel
from rotorloc.sim.governor import govern
from rotorloc.sim.limits import PhysicalLimits, check_plan
from rotorloc.sim.modulation import period_grid, phase
from rotorloc.sim.phase_plan import PhasePlan
from rotorloc.sim.scene import Scene


@dataclass(frozen=True)
class DesignConfig:
    snr_db: float = 25.0
    objective: str = "mean"  # "mean" or "worst"
    worst_temperature: float = 0.2  # softmax temperature on tr F⁻¹ / mean, for "worst"
    steps: int = 20
    lr_rad_s: float = 0.5  # Adam step on β (rad/s)
    n_harmonics: int = 10  # K
    seed: int = 0
    init_scale_rad_s: float = 1.0  # random start β ~ N(0, scale²)
    crb: CRBConfig = field(default_factory=CRBConfig)


def design_objective(
    model: SpectralModel, poses: torch.Tensor, phases: torch.Tensor, cfg: DesignConfig
) -> torch.Tensor:
    """L for phases (R, N) at poses (P, 3); differentiable in the phases."""
    a, power = information_per_noise(model, poses, phases.expand(len(poses), *phases.shape), cfg.crb.fd_step_m)
    fisher = a / (power * 10.0 ** (-cfg.snr_db / 10.0))[:, None, None]
    tr = torch.linalg.inv(fisher).diagonal(dim1=-2, dim2=-1).sum(-1)  # (P,) m²
    if cfg.objective == "mean":
        return tr.mean()
    if cfg.objective == "worst":
        w = torch.softmax(tr / tr.detach().mean() / cfg.worst_temperature, 0)
        return (w * tr).sum()
    raise ValueError(f"objective {cfg.objective!r}: choose 'mean' or 'worst'")


def design_phases(
    scene: Scene, poses: torch.Tensor, cfg: DesignConfig = DesignConfig(), limits: PhysicalLimits | None = None
) -> tuple[PhasePlan, list[float]]:
    """(governed plan, objective per step as RMS bound in m) minimising L over `poses`."""
    limits = limits or PhysicalLimits()
    model = SpectralModel(scene, cfg.crb.spectral)
    n_rot = scene.drone.n_rotors
    gen = torch.Generator().manual_seed(cfg.seed)
    beta = (
        cfg.init_scale_rad_s * torch.randn(n_rot, cfg.n_harmonics, generator=gen, dtype=torch.float64)
    ).requires_grad_()
    grid = period_grid(scene.period_samples, scene.period_s)
    opt = torch.optim.Adam([beta], lr=cfg.lr_rad_s)
    history = []
    poses = poses.to(torch.float64)
    for _ in range(cfg.steps):
        loss = design_objective(model, poses, phase(beta, grid, scene.period_s), cfg)
        opt.zero_grad()
        loss.backward()
        opt.step()
        history.append(float(loss.detach().sqrt()))
    plan = PhasePlan.from_tensor(
        beta,
        period_s=scene.period_s,
        name="info_design",
        provenance={
            "designed_by": "models.physics.info_design",
            "objective": cfg.objective,
            "snr_db": cfg.snr_db,
            "steps": cfg.steps,
            "poses": int(len(poses)),
        },
    )
    governed, _ = govern(plan, limits)
    if check_plan(governed, limits):
        raise RuntimeError("the governor returned a plan that still violates a hard limit")
    return governed, history


def design_poses(scene: Scene, n_side: int, n_azimuths: int, margin_m: float = 0.93) -> torch.Tensor:
    """(n_side² · n_azimuths, 3) poses on a coarse grid for the design objective."""
    from rotorloc.models.harness import grid_positions

    pos = grid_positions(scene, n_side, margin_m)
    az = 2 * np.pi * (np.arange(n_azimuths) + 0.5) / n_azimuths
    return torch.as_tensor(np.concatenate([np.repeat(pos, len(az), 0), np.tile(az, len(pos))[:, None]], -1))
