"""The trained localizer behind the shared harness's `Estimator` protocol (models/harness.py).

A checkpoint localizes in the kind of room it was trained in: `load(..., scene=)` refuses a
3-D checkpoint in a 2-D room and a 2-D one in a 3-D room (one-line ValueError), as the
demod-net does; `build_estimator("neural", scene)` passes its scene and by default takes the
shipped checkpoint of the room's kind (`shipped.shipped_dir`).

2-D (the paper's; `SHIPPED_DIR`): (x, y) from the window (M, T), the measured rotor
phases (R, N) and the azimuth; relative units are one span (`NetConfig.origin_m`, `span_m`).
Trained on the 2-D forward model (`Scene()`, walls at first order), on 3-D windows the floor
and ceiling paths are unmodelled interference: the shipped small net's RMS goes from
0.4–0.9 m in the 2-D room to ≈ 1.5 m on 3-D windows at 20–60 dB (`benchmarks/nets_2d_on_3d.py`,
RESULTS.md "the learned localizers (trained in 2-D) on windows from the 3-D room").

3-D (`TrainConfig.scene` a room with a floor and a ceiling, e.g. `configs/train/small-3d.toml`
in `room3d-5x5x3`): the same inputs plus the flight controller's (barometric) height
(`height_prior_m`, as the companion passes it; None: the network is told it has none), and
(x, y, z) out, z over the training heights with its own origin and span (`NetConfig.z_origin_m`,
`z_span_m`). It trains jointly with the phases on windows of the 3-D forward model
(`sim.synthesis`, the differentiable fast path) at uniform heights, loss over (x, y, z). The
shipped one (`shipped.SHIPPED_DIR_3D`, 36 min of `small`'s budget on this CPU) on 64 windows of
`room3d-5x5x3`: 42 / 70 / 133 cm RMS xy at 60 / 40 / 20 dB against the 2-D net's 168 / 153 / 151 cm
(the plan's centre alone: 129 cm), and z 15–17 cm with the barometer 0.2 m off, 29–30 cm without
it — its height is the barometer's (`benchmarks/nets_2d_on_3d.py --neural-3d`, RESULTS.md "the
neural localizer trained in the 3-D room"). No covariance in either room
(`Estimate.covariance_m2` is None).
"""

from __future__ import annotations

import math
from pathlib import Path

import torch
from rotorloc.models.harness import Estimate
from rotorloc.models.neural import checkpoint as ckpt
from rotorloc.models.neural.config import train_config_from_dict
from rotorloc.models.neural.network import Localizer, height_input
from rotorloc.models.neural.shipped import SHIPPED_DIR
from rotorloc.sim.phase_plan import PhasePlan
from rotorloc.sim.scene import Scene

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
    def estimate(
        self,
        signals: torch.Tensor,
        phases: torch.Tensor,
        azimuth_rad: torch.Tensor,
        height_prior_m: torch.Tensor | None = None,
    ) -> Estimate:
        """(B, 2) positions; a 3-D network (B, 3), with the flight controller's height
        `height_prior_m` (B,) or (1,) m as its barometer input (NaN or None: not known). A
        2-D network has no height input and ignores it."""
        cfg = self.localizer.cfg
        ref = self.reference_phases() if cfg.align_common_offset else None
        h = None
        if cfg.height_output:
            b = signals.shape[0]
            prior = torch.full((b,), math.nan) if height_prior_m is None else torch.as_tensor(height_prior_m)
            h = height_input(prior.float().reshape(-1).expand(b), cfg)
        rel = self.localizer(signals.float(), phases.float(), azimuth_rad.float(), ref, h)  # (B, 2|3)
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
    def load(
        cls, directory: str | Path = SHIPPED_DIR, name: str | None = None, scene: Scene | None = None
    ) -> NeuralEstimator:
        """From a training run directory (checkpoint + optional governed plan.json); with
        `scene`, refused unless the checkpoint was trained in its kind of room (2-D or 3-D)."""
        d = Path(directory)
        tensors, meta = ckpt.read_checkpoint(d)
        cfg = train_config_from_dict(meta["config"], str(d / ckpt.META))
        if scene is not None and cfg.net.height_output != scene.room.is_3d:
            trained, given = ("a 3-D", "a 2-D") if cfg.net.height_output else ("a 2-D", "a 3-D")
            raise ValueError(
                f"neural checkpoint {d}: trained in {trained} room ({cfg.scene}), "
                f"asked to localize in {given} one ({scene.room.name})"
            )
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
