"""A calibrated localizer that tracks the calibration's drift while it flies.

`DriftTrackingEstimator` is `CalibratedEstimator` (models/physics/calibration.py) with a
`DriftTracker` (models/physics/drift.py) behind it. Each window the localizer places — accepted,
or refused only because its residual is above the noise (what an untracked drift leaves, the rule
`calibrate` uses to start its joint fit) — updates the tracked microphone gains and phases, shaft
phase constants and walls' γ at the window's fitted pose; the next window is corrected with them
(gains and shaft phases at once, γ by rebuilding the localizer's scene once it has moved by
`DriftLimits.gamma_rebuild`: a rebuild costs one first fit of a new scene, 4–5 s).

The published covariance carries the tracker's uncertainty: with ν known to the tracker's prior P⁻
(before the window's own update), the position's covariance is

    Σ = (F_θθ − F_θν (F_νν + (P⁻)⁻¹)⁻¹ F_νθ)⁻¹        (F = AᵀA, A the window's whitened Jacobian)

and Σ − F_θθ⁻¹ (what ν's uncertainty adds to the known-ν bound) is added to the localizer's own.

Safety: a tracker whose state is not finite, has moved a microphone's gain or phase or a wall's γ
beyond `DriftLimits` from the calibration, or whose windows keep being refused for their residual
(`DriftLimits.refused_in_a_row`) is reset to the calibration and says so (a warning).
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np
import torch
from rotorloc.models.physics.calibration import RESIDUAL_REFUSAL, CalibratedEstimator, Calibration
from rotorloc.models.physics.drift import DriftConfig, DriftTracker
from rotorloc.models.physics.lm_solver import FitStatus
from rotorloc.sim.scene import Scene

log = logging.getLogger("rotorloc.drift")


@dataclass(frozen=True)
class DriftLimits:
    mic_gain_db: float = 2.0  # a tracked gain this far from the calibration's: diverged (drift is ≲ 0.1 dB/min)
    mic_phase_deg: float = 20.0
    wall_gamma: float = 0.3
    refused_in_a_row: int = 12  # placed windows refused for their residual in a row, the tracker updating
    gamma_rebuild: float = 0.02  # rebuild the localizer's scene when a wall's γ moved this much


@dataclass
class DriftState:
    updates: int = 0  # windows the tracker learned from
    resets: int = 0
    rebuilds: int = 0  # the localizer's scene rebuilt for a moved γ
    refused_in_a_row: int = 0
    last_reset: str = ""
    extra_variance_m2: list[float] = field(default_factory=list)  # trace of the covariance added, last window


class DriftTrackingEstimator:
    """`estimate` and `fit(..., initial_m=)` of the calibrated localizer, each placed window
    updating the tracked drift; `factory(scene)` builds the inner (physics) localizer."""

    def __init__(
        self,
        factory: object,
        base: Scene,
        cal: Calibration,
        cfg: DriftConfig | None = None,
        limits: DriftLimits | None = None,
    ) -> None:
        cfg, limits = cfg or DriftConfig(), limits or DriftLimits()
        if base.room.is_3d:
            raise ValueError("drift tracking: the calibration's model is the 2-D room's (the scene is 3-D)")
        self.factory, self.base, self.calibration, self.cfg, self.limits = factory, base, cal, cfg, limits
        self.inner = CalibratedEstimator(factory, base, cal)
        if not hasattr(self.inner, "fit"):
            raise ValueError(f"drift tracking needs a localizer that fits a pose (physics), not {self.inner.name}")
        self.name = f"{self.inner.name}+drift"
        self.tracker = DriftTracker(base, cal, cfg)
        self.applied_gamma = np.asarray(cal.wall_gamma, dtype=float).copy()
        self.state = DriftState()
        self.learning = True

    # --- the localizer's interface ------------------------------------------------------------

    def fit(self, signals: torch.Tensor, phases: torch.Tensor, azimuth_rad: torch.Tensor, initial_m=None):
        r = self.inner.fit(signals, phases, azimuth_rad, initial_m=initial_m)
        return self._learn(signals, phases, azimuth_rad, r)

    def estimate(self, signals: torch.Tensor, phases: torch.Tensor, azimuth_rad: torch.Tensor):
        from rotorloc.models.harness import Estimate
        from rotorloc.models.physics.ml_estimator import refusals

        with torch.no_grad():
            r = self.fit(signals, phases, azimuth_rad)
        return Estimate(r.position_m, r.covariance_m2, r.status == int(FitStatus.CONVERGED), refusals(r))

    def model_window(self, signals, phases, dtype: torch.dtype):
        """The window as the calibration with the drift tracked so far has it (`CalibratedEstimator`)."""
        return self.inner.model_window(signals, phases, dtype)

    @contextlib.contextmanager
    def frozen(self) -> Iterator[None]:
        """Estimates that teach the tracker nothing (a warm-up on synthesized windows)."""
        self.learning = False
        try:
            yield
        finally:
            self.learning = True

    # --- tracking -----------------------------------------------------------------------------

    def _learn(self, signals, phases, azimuth_rad, r):
        if not self.learning:
            return r
        status = [FitStatus(int(s)) for s in r.status]
        cov, stat_t, pos_t = r.covariance_m2.clone(), r.status.clone(), r.position_m.clone()
        extra = []
        for j, st in enumerate(status):
            pos = r.position_m[j, :2].double()
            placed = st in (FitStatus.CONVERGED, FitStatus.RESIDUAL_MISMATCH) and bool(torch.isfinite(pos).all())
            if not placed:
                continue
            pose = torch.cat([pos, azimuth_rad[j : j + 1].double()])[None]
            sig, ph = signals[j : j + 1], phases[j : j + 1]  # their own dtype: the tracker's band follows it
            try:
                blocks = self.tracker.blocks(sig, ph, pose)
                added = self._added_covariance(*blocks[0][:2])
                self.tracker.update(sig, ph, pose, blocks)
            except (ValueError, RuntimeError) as exc:  # a singular system, the pose outside the model
                self._reset(f"update failed ({exc})")
                continue
            self.state.updates += 1
            if not self._check():
                continue
            # The window again, corrected by what it has just taught the tracker (from where it was
            # placed: one tracking fit): the joint estimate of (θ, ν) under ν's prior, whose position
            # covariance is the Σ above. Without it each window pays the last window's drift step.
            again = self.inner.fit(
                sig,
                ph,
                azimuth_rad[j : j + 1],
                initial_m=pos.to(r.position_m.dtype).reshape(1, 1, -1),
            )
            if FitStatus(int(again.status[0])) in (FitStatus.CONVERGED, FitStatus.RESIDUAL_MISMATCH):
                status[j] = FitStatus(int(again.status[0]))
                stat_t[j], pos_t[j], cov[j] = again.status[0], again.position_m[0], again.covariance_m2[0]
            if torch.isfinite(added).all():
                cov[j, :2, :2] += added.to(cov.dtype)
                extra.append(float(added.trace()))
            residual = status[j] == FitStatus.RESIDUAL_MISMATCH
            self.state.refused_in_a_row = self.state.refused_in_a_row + 1 if residual else 0
            if self.state.refused_in_a_row >= self.limits.refused_in_a_row:
                self._reset(
                    f"{self.state.refused_in_a_row} windows in a row refused for their residual ({RESIDUAL_REFUSAL})"
                )
        self.state.extra_variance_m2 = extra
        return dataclasses.replace(r, covariance_m2=cov, status=stat_t, position_m=pos_t)

    def _added_covariance(self, a_t: torch.Tensor, a_n: torch.Tensor) -> torch.Tensor:
        """Σ − F_θθ⁻¹ (2, 2): what the tracker's prior uncertainty of ν adds to the window's position."""
        f_tt, f_tn, f_nn = a_t.T @ a_t, a_t.T @ a_n, a_n.T @ a_n
        prior_info = torch.linalg.inv(self.tracker.prior())
        schur = f_tt - f_tn @ torch.linalg.solve(f_nn + prior_info, f_tn.T)
        added = torch.linalg.inv(schur) - torch.linalg.inv(f_tt)
        return (added + added.T) / 2

    def _check(self) -> bool:
        """Apply the tracked state (True), or reset a diverged tracker to the calibration (False)."""
        c, c0, lim = self.tracker.calibration, self.calibration, self.limits
        vec = self.tracker.vector()
        why = ""
        if not (np.all(np.isfinite(vec)) and torch.isfinite(self.tracker.cov).all()):
            why = "the tracked state is not finite"
        elif np.abs(c.mic_gain_db - c0.mic_gain_db).max() > lim.mic_gain_db:
            why = f"a microphone's gain moved {np.abs(c.mic_gain_db - c0.mic_gain_db).max():.2f} dB"
        elif np.degrees(np.abs(c.mic_phase_rad - c0.mic_phase_rad)).max() > lim.mic_phase_deg:
            why = f"a microphone's phase moved {np.degrees(np.abs(c.mic_phase_rad - c0.mic_phase_rad)).max():.1f}°"
        elif np.abs(c.wall_gamma - c0.wall_gamma).max() > lim.wall_gamma:
            why = f"a wall's γ moved {np.abs(c.wall_gamma - c0.wall_gamma).max():.2f}"
        if why:
            self._reset(why)
            return False
        # the shaft phase constants wander without bound (an angle integrated from rpm): keep them in (−π, π]
        c.rotor_phase_rad = np.angle(np.exp(1j * c.rotor_phase_rad))
        self._apply(c)
        return True

    def _apply(self, cal: Calibration) -> None:
        if np.abs(cal.wall_gamma - self.applied_gamma).max() > self.limits.gamma_rebuild:
            self.inner = CalibratedEstimator(self.factory, self.base, cal)
            self.applied_gamma = np.asarray(cal.wall_gamma, dtype=float).copy()
            self.state.rebuilds += 1
            log.info("drift: the walls' γ moved; the localizer's scene rebuilt (%s)", np.round(self.applied_gamma, 3))
        else:  # gains and shaft phases correct the window; γ stays the scene's until it has moved enough
            self.inner.cal = dataclasses.replace(cal, wall_gamma=self.applied_gamma.copy())

    def _reset(self, why: str) -> None:
        self.state.resets += 1
        self.state.last_reset = why
        self.state.refused_in_a_row = 0
        log.warning("drift tracking reset to the calibration: %s", why)
        self.tracker = DriftTracker(self.base, self.calibration, self.cfg)
        self._apply(self.calibration)

    def std(self) -> dict[str, list[float]]:
        """The tracker's standard deviations, in dB, degrees, degrees and γ."""
        s = self.tracker.std()
        to_db, to_deg = 1 / math.log(10) * 20, math.degrees(1.0)
        return {
            "mic_gain_db": list(s["mic_gain"] * to_db),
            "mic_phase_deg": list(s["mic_phase"] * to_deg),
            "rotor_phase_deg": list(s["rotor_phase"] * to_deg),
            "wall_gamma": list(s["wall_gamma"]),
        }
