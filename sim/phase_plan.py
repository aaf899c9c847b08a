"""A rotor phase plan: the cosine-basis coefficients β (paper eq. 5) as a small file.

A plan is what training produces, what the companion loads and what the flight
controller flies. The file is JSON, human-readable and exact (floats are written with
`repr`, which round-trips float64):

    {"format": "rotorloc.phase_plan", "version": 1,
     "name": "...", "period_s": 0.3409…,
     "beta_rad_s": [[β_00, …, β_0K], …],      # (R, K), rad/s, φ̇_r = Σ_k β_rk cos(2πkt/T_p)
     "offset_rad": [c_0, …],                  # (R,), constant shaft-angle offsets, rad
     "limits": {…} | null,                    # the PhysicalLimits it was checked against
     "provenance": {…}}                       # free-form: who made it, from what, when

The constructor checks structure (shapes, numbers) but not physics: a plan may hold NaN
or enormous β, because the governor must be able to receive anything. Use
`sim.limits.check_plan` to judge it and `sim.governor.govern` to make it flyable.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from rotorloc.sim.constants import HOVER_SHAFT_RATE_RAD_S, PERIOD_S
from rotorloc.sim.limits import PhysicalLimits
from rotorloc.sim.modulation import accel_samples, hover_rate, phase_samples, rate_samples

# The file format is torch-free, so that commands check a plan before importing torch.
from rotorloc.sim.plan_format import (  # noqa: F401  (PlanFormatError re-exported)
    PLAN_FORMAT,
    PLAN_VERSION,
    PlanFormatError,
    read_plan_fields,
    read_plan_json,
)
from rotorloc.sim.waveform import GRID_SAMPLES


@dataclass(eq=False)  # arrays inside: compare fields explicitly, not with ==
class PhasePlan:
    """β (R, K) in rad/s on a period of `period_s` seconds, plus constant offsets (R,) in rad."""

    beta: np.ndarray
    period_s: float = PERIOD_S
    name: str = "plan"
    provenance: dict = field(default_factory=dict)
    offset_rad: np.ndarray | None = None
    limits: PhysicalLimits | None = None

    def __post_init__(self) -> None:
        try:
            self.beta = np.array(self.beta, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"beta must be an array of numbers (rad/s), shape (rotors, harmonics): {exc}") from None
        if self.beta.ndim != 2 or 0 in self.beta.shape:
            raise ValueError(f"beta must have shape (rotors, harmonics) with both ≥ 1, got {self.beta.shape}")
        if self.offset_rad is None:
            self.offset_rad = np.zeros(self.beta.shape[0])
        try:
            self.offset_rad = np.array(self.offset_rad, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"offset_rad must be an array of numbers (rad): {exc}") from None
        if self.offset_rad.shape != (self.beta.shape[0],):
            raise ValueError(
                f"offset_rad must have one entry per rotor, shape ({self.beta.shape[0]},), got {self.offset_rad.shape}"
            )
        try:
            self.period_s = float(self.period_s)
        except (TypeError, ValueError):
            raise ValueError(f"period_s must be a number of seconds, got {self.period_s!r}") from None
        if not isinstance(self.provenance, dict):
            raise ValueError(f"provenance must be a dict, got {type(self.provenance).__name__}")

    @classmethod
    def from_tensor(cls, beta: torch.Tensor, **kwargs: Any) -> PhasePlan:
        """Freeze learned coefficients (a torch parameter) into a plan."""
        return cls(beta=beta.detach().cpu().double().numpy().copy(), **kwargs)

    @property
    def n_rotors(self) -> int:
        return int(self.beta.shape[0])

    @property
    def n_harmonics(self) -> int:
        return int(self.beta.shape[1])

    def beta_tensor(self) -> torch.Tensor:
        return torch.from_numpy(self.beta.copy())

    def phase_samples(self, n: int = GRID_SAMPLES) -> torch.Tensor:
        """φ (R, n) in rad on the period grid [0, T_p), offsets included (paper eq. 6 + T_p/2πk)."""
        return phase_samples(self.beta_tensor(), n, self.period_s, torch.from_numpy(self.offset_rad.copy()))

    def rate_samples(self, n: int = GRID_SAMPLES) -> torch.Tensor:
        """φ̇ (R, n) in rad/s (paper eq. 5)."""
        return rate_samples(self.beta_tensor(), n, self.period_s)

    def accel_samples(self, n: int = GRID_SAMPLES) -> torch.Tensor:
        """φ̈ (R, n) in rad/s²."""
        return accel_samples(self.beta_tensor(), n, self.period_s)

    def hover_rate_rad_s(self, shaft_rate_rad_s: float = HOVER_SHAFT_RATE_RAD_S) -> np.ndarray:
        """Per-rotor corrected hover rate Ω_c = √(Ω² − ½Σβ²) (R,); `sim.modulation.hover_rate`."""
        with np.errstate(over="ignore", invalid="ignore"):
            return hover_rate(self.beta_tensor(), shaft_rate_rad_s).numpy()

    # --- file -----------------------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        return {
            "format": PLAN_FORMAT,
            "version": PLAN_VERSION,
            "name": self.name,
            "period_s": self.period_s,
            "beta_rad_s": self.beta.tolist(),
            "offset_rad": self.offset_rad.tolist(),
            "limits": None if self.limits is None else self.limits.to_dict(),
            "provenance": self.provenance,
        }

    def save(self, path: str | Path) -> Path:
        """Write the plan as JSON; refuses non-finite numbers (govern the plan first)."""
        bad = [
            what
            for what, values in (
                ("beta", self.beta),
                ("offset_rad", self.offset_rad),
                ("period_s", self.period_s),
            )
            if not np.all(np.isfinite(values))
        ]
        if bad:
            raise ValueError(
                f"plan {self.name!r} has non-finite {', '.join(bad)}; a plan file holds finite "
                f"numbers "
                f"only — pass it through sim.governor.govern first"
            )
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.to_dict(), indent=1, allow_nan=False) + "\n")
        return path

    @classmethod
    def from_dict(cls, data: Any, source: str = "plan") -> PhasePlan:
        """Parse the JSON structure; every problem raises PlanFormatError naming the field."""
        f = read_plan_fields(data, source)
        try:
            limits = None if f["limits"] is None else PhysicalLimits.from_dict(f["limits"])
            return cls(
                beta=np.array(f["beta"], dtype=np.float64),
                period_s=f["period_s"],
                name=f["name"],
                provenance=f["provenance"],
                offset_rad=None if f["offset_rad"] is None else np.array(f["offset_rad"], dtype=np.float64),
                limits=limits,
            )
        except ValueError as exc:
            raise PlanFormatError(f"{source}: {exc}") from None

    @classmethod
    def load(cls, path: str | Path) -> PhasePlan:
        """Read a plan file written by `save`; raises PlanFormatError on a malformed file."""
        return cls.from_dict(read_plan_json(path), source=str(Path(path)))
