"""The learnable phase plan: β (R, K) rad/s as a parameter, constant offsets as a buffer."""

from __future__ import annotations

import numpy as np
import torch
from rotorloc.sim.modulation import phase_samples
from rotorloc.sim.phase_plan import PhasePlan
from torch import nn


def initial_plan(name: str, n_rotors: int, n_harmonics: int) -> tuple[np.ndarray, np.ndarray]:
    """(β (R, K), offsets (R,)) of a preset (padded/cut to K harmonics), of a plan file
    ("plan:PATH", a `PhasePlan.save` JSON, e.g. reports/design/info_mean_25dB.json), or zeros
    for "zero"."""
    beta, offset = np.zeros((n_rotors, n_harmonics)), np.zeros(n_rotors)
    if name == "zero":
        return beta, offset
    from rotorloc.sim.presets import preset

    plan = PhasePlan.load(name.removeprefix("plan:")) if name.startswith("plan:") else preset(name)
    if not isinstance(plan, PhasePlan):
        raise ValueError(
            f"init_modulation {name!r} is a sampled waveform, not a β plan; "
            "use one of constant, slow_sine, fast_sine, gradual_frequency, offset, zero"
        )
    if plan.n_rotors != n_rotors:
        raise ValueError(f"preset {name!r} has {plan.n_rotors} rotors, the network {n_rotors}")
    k = min(n_harmonics, plan.n_harmonics)
    beta[:, :k] = plan.beta[:, :k]
    return beta, np.asarray(plan.offset_rad, dtype=np.float64)


class PlanParameter(nn.Module):
    """φ_r(t) = Σ_k (β_rk T_p / 2πk) sin(2πkt/T_p) + c_r on the period grid (paper eq. 6)."""

    def __init__(self, beta: np.ndarray, offset_rad: np.ndarray, period_s: float) -> None:
        super().__init__()
        self.beta = nn.Parameter(torch.as_tensor(beta, dtype=torch.float32).clone())  # (R, K)
        self.register_buffer("offset_rad", torch.as_tensor(offset_rad, dtype=torch.float32).clone())
        self.period_s = float(period_s)

    def samples(self, n: int) -> torch.Tensor:
        """Commanded phases (R, n) rad, differentiable in β."""
        return phase_samples(self.beta, n, self.period_s, self.offset_rad)

    def to_plan(self, name: str, provenance: dict) -> PhasePlan:
        return PhasePlan(
            self.beta.detach().cpu().double().numpy().copy(),
            self.period_s,
            name,
            provenance,
            self.offset_rad.cpu().double().numpy().copy(),
        )


@torch.no_grad()
def equalize_rates_(beta: torch.Tensor) -> None:
    """Scale each rotor's β (R, K) in place to the rotors' mean Σ_k β_rk².

    The hover-rate correction Ω_c,r = √(Ω² − ½ Σ_k β_rk²) (sim.modulation.hover_rate) then
    is the same for every rotor, so the rotors' shaft angles do not drift apart while the
    plan runs (unequal Ω_c,r drift them apart by (Ω_c,r − Ω_c,r') t: 0.4 rad in a minute).
    """
    ms = beta.square().sum(-1)  # (R,)
    scale = torch.where(ms > 0, (ms.mean() / ms.clamp_min(1e-30)).sqrt(), torch.ones_like(ms))
    beta.mul_(scale[:, None])
