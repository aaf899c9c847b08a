"""The trained localizer behind the shared harness's `Estimator` protocol (models/harness.py).

In a 3-D room (a setup with a floor and a ceiling, e.g. `room3d-5x5x3`) it stays a 2-D localizer:
- inputs: dimension-free — the window (M, T) at the model rate, the measured rotor phases
  (R, N), the azimuth; nothing in them is 2-D, so 3-D audio goes in as it is;
- output: (x, y) only — the head is `nn.Linear(d_model, 2)` and relative units are one span
  (`NetConfig.origin_m`, `span_m`); the companion then publishes it with the FC's own height
  (companion.publisher, 2-D mode);
- training: the shipped checkpoints saw only the paper's 2-D forward model (`Scene()`, walls at
  first order), so on 3-D windows the floor and ceiling paths are unmodelled interference, as
  they are for the 2-D ML (≈ 75 cm): the shipped small net's RMS goes from 0.4–0.9 m in the
  2-D room to ≈ 1.5 m on 3-D windows at 20–60 dB (`benchmarks/nets_2d_on_3d.py`, RESULTS.md
  "the learned localizers (trained in 2-D) on windows from the 3-D room").
To localize in 3-D it needs: training windows from the 3-D scene at (x, y, z) (the dataset's
pose grid has no height today: `sim.dataset.pose_grid`), a head of 3 outputs with a per-axis
origin and span (the allowed heights span 2.4 m, the plan 3.14 m), and a loss over (x, y, z);
the 3-D forward model costs ≈ 0.44 × (unmodulated) and 0.17 × (modulated, with gradients) the
2-D rate today (benchmarks/RESULTS.md, "Forward model in the 3-D room"), which sizes the
dataset's generation time.
"""

from __future__ import annotations

import math
from pathlib import Path

import torch
from rotorloc.models.harness import Estimate
from rotorloc.models.neural import checkpoint as ckpt
from rotorloc.models.neural.config import train_config_from_dict
from rotorloc.models.neural.network import Localizer
from rotorloc.models.neural.shipped import SHIPPED_DIR
from rotorloc.sim.phase_plan import PhasePlan

__all__ = ["SHIPPED_DIR", "NeuralEstimator"]


class NeuralEstimator:
    """estimate(signals (B, M, T), phases (B, R, N), azimuth (B,)) → positions in metres."""

    def __init__(
        self,
        localizer: Localizer,
        plan: PhasePlan,
        name: str = "neural",
        random_offsets: bool = False,
        offset_spread_rad: float = math.pi,
    ) -> None:
        self.localizer = localizer.eval()
        self.plan = plan  # the plan it was trained with (governed if it flew as plan.json)
        self.name = name
        # Trained with arbitrary per-rotor constants (as the companion measures them): test so.
        self.random_offsets = random_offsets
        self.offset_spread_rad = offset_spread_rad  # per-rotor spread about the common constant
        self._reference: torch.Tensor | None = None

    @torch.no_grad()
    def estimate(self, signals: torch.Tensor, phases: torch.Tensor, azimuth_rad: torch.Tensor) -> Estimate:
        ref = self.reference_phases() if self.localizer.cfg.align_common_offset else None
        rel = self.localizer(signals.float(), phases.float(), azimuth_rad.float(), ref)  # (B, 2)
        pos = self.localizer.to_metres(rel)
        return Estimate(pos, None, torch.ones(len(pos), dtype=torch.bool))

    def reference_phases(self) -> torch.Tensor:
        """(R, N) the plan's noise-free realized phases: what the rotors run, up to constants."""
        if self._reference is None:
            from rotorloc.sim.phase_loop import realize_phase

            n = self.localizer.cfg.phase_samples
            self._reference = realize_phase(self.plan.phase_samples(n), math.inf, self.plan.period_s).float()
        return self._reference

    def commanded_phases(self, n: int) -> torch.Tensor:
        """(R, n) commanded phases of the plan, for simulating its test windows."""
        return self.plan.phase_samples(n).float()

    @classmethod
    def load(cls, directory: str | Path = SHIPPED_DIR, name: str | None = None) -> NeuralEstimator:
        """From a training run directory (checkpoint + optional governed plan.json)."""
        d = Path(directory)
        tensors, meta = ckpt.read_checkpoint(d)
        cfg = train_config_from_dict(meta["config"], str(d / ckpt.META))
        localizer = Localizer(cfg.net)
        ckpt.load_module_state(localizer, tensors, "model/", str(d))
        if (d / "plan.json").exists():
            plan = PhasePlan.load(d / "plan.json")
        else:
            plan = PhasePlan(
                tensors["plan/beta"].double().numpy(),
                name=f"learned-{cfg.name}",
                offset_rad=tensors["plan/offset_rad"].double().numpy(),
            )
        return cls(localizer, plan, name or f"neural-{cfg.name}", cfg.random_rotor_offsets, cfg.rotor_offset_spread_rad)
