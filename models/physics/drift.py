"""Online drift tracking: the calibration's slowly wandering nuisances, followed in flight.

After the calibration flight some nuisances keep moving: a MEMS microphone's gain and phase
with temperature, a rotor's shaft phase constant where the angle is integrated from the ESC's
rpm telemetry (stock ESCs report speed, not angle: every rpm error integrates into the
constant), the walls' γ as the room fills. Each is modelled as a random walk of standard
deviation `DriftConfig.*_per_sqrt_s` × √(window duration) per window, and tracked by an
extended Kalman filter in information form from the windows the localizer places:

    ν⁻ = ν,   P⁻ = P + Q                                 (predict: the random walk)
    I = A_νᵀ (1 − A_θ (A_θᵀA_θ)⁻¹ A_θᵀ) A_ν,   g = the same projection of A_νᵀ r
    P = ((P⁻)⁻¹ + I)⁻¹,   ν = ν⁻ + P g                    (update: one Gauss–Newton step)

with r the window's whitened spectrum residual and A = ∂S/∂(θ, ν) whitened (`nuisance_bound`,
the same model the calibration fits): the window's own position θ is eliminated (its Schur
complement), so a window contributes only what it says about ν beyond where it was.

No gauges here: the source model is held at its calibrated value, so a common drift of every
microphone's gain or phase, or of every shaft phase, is identifiable (the calibration's gauges
were there because the source model was free).

`steady_state_bound` is the price: the position bound of a window when the drifting nuisances
are known only as well as the tracker's stationary covariance (Riccati recursion) knows them.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np
import torch
from rotorloc.models.physics.calibration import GAMMA_RANGE, NP_PER_DB, Calibration, _measure, _whitened
from rotorloc.models.physics.crb import CRBConfig
from rotorloc.models.physics.nuisance_bound import hybrid_position_bound_m, nuisance_jacobian, position_bound_m
from rotorloc.sim.scene import Scene

DRIFTING = ("mic_gain", "mic_phase", "rotor_phase", "wall_gamma")


@dataclass(frozen=True)
class DriftConfig:
    # random-walk rates (assumed, not measured: set them from the airframe's data)
    mic_gain_np_per_sqrt_s: float = 0.01 * NP_PER_DB  # 0.01 dB/√s (MEMS gain vs temperature)
    mic_phase_rad_per_sqrt_s: float = math.radians(0.05)
    rotor_phase_rad_per_sqrt_s: float = math.radians(0.5)  # an angle integrated from rpm telemetry
    gamma_per_sqrt_s: float = 5e-4
    initial_std: tuple[float, float, float, float] = (0.02 * NP_PER_DB, math.radians(0.2), math.radians(0.2), 0.01)
    crb: CRBConfig = field(default_factory=CRBConfig)

    def rates(self) -> tuple[float, float, float, float]:
        return (
            self.mic_gain_np_per_sqrt_s,
            self.mic_phase_rad_per_sqrt_s,
            self.rotor_phase_rad_per_sqrt_s,
            self.gamma_per_sqrt_s,
        )


def _group_of(name: str) -> str:
    return name.split("[")[0]


class DriftTracker:
    """`update(signals, phases, poses)` after each placed window; `calibration` is the current one."""

    def __init__(self, base: Scene, calibration: Calibration, cfg: DriftConfig = DriftConfig()) -> None:
        self.base, self.cfg, self.calibration = base, cfg, calibration
        self.window_s = base.period_s
        sizes = {
            "mic_gain": len(calibration.mic_gain_db),
            "mic_phase": len(calibration.mic_phase_rad),
            "rotor_phase": len(calibration.rotor_phase_rad),
            "wall_gamma": len(calibration.wall_gamma),
        }
        self.groups = [g for g in DRIFTING for _ in range(sizes[g])]
        per = dict(zip(DRIFTING, cfg.rates(), strict=True))
        init = dict(zip(DRIFTING, cfg.initial_std, strict=True))
        self.q = torch.diag(torch.tensor([per[g] ** 2 * self.window_s for g in self.groups], dtype=torch.float64))
        self.cov = torch.diag(torch.tensor([init[g] ** 2 for g in self.groups], dtype=torch.float64))
        self.windows = 0

    def vector(self) -> np.ndarray:
        c = self.calibration
        return np.concatenate([c.mic_gain_db * NP_PER_DB, c.mic_phase_rad, c.rotor_phase_rad, c.wall_gamma])

    def _moved(self, step: np.ndarray) -> Calibration:
        v = self.vector() + step
        m, r = len(self.calibration.mic_gain_db), len(self.calibration.rotor_phase_rad)
        return dataclasses.replace(
            self.calibration,
            mic_gain_db=v[:m] / NP_PER_DB,
            mic_phase_rad=v[m : 2 * m],
            rotor_phase_rad=v[2 * m : 2 * m + r],
            wall_gamma=np.clip(v[2 * m + r :], *GAMMA_RANGE),
        )

    def _cfg_for(self, dtype: torch.dtype) -> DriftConfig:
        """The Jacobian's model for phases of `dtype`: its band no finer than their rounding. The
        companion's phases are float32 (`run_window`): their rounding (≈ 1e-8 rad) spreads over every
        modulation bin, and the bound's band (all but 1e-9 of the energy) then runs to the cap on
        it alone (slow_sine: 257 terms, where its float64 phases need 25 and this floor keeps 19;
        most of the tracker's time). The synthesis floors its own tolerance at 10 eps of its dtype
        the same way (`sim.synthesis.modulation_coefficients`). σ̂² is then read just above the
        support the rotors fill (`SpectralModel.measure`), as the localizer's own fit reads it,
        instead of above the rounding's: estimates within 0.03 σ of the position and 0.12 σ of the
        drift state (benchmarks/RESULTS.md, bench_drift_window)."""
        spectral = self.cfg.crb.spectral
        tol = max(spectral.band_tol, 10 * torch.finfo(dtype).eps)
        if tol == spectral.band_tol:
            return self.cfg
        crb = dataclasses.replace(self.cfg.crb, spectral=dataclasses.replace(spectral, band_tol=tol))
        return dataclasses.replace(self.cfg, crb=crb)

    def blocks(self, signals: torch.Tensor, phases: torch.Tensor, poses: torch.Tensor) -> list[tuple]:
        """Per window of (B, M, T), phases (B, R, N) at poses (B, 3): (A_θ (D, 2), A_ν (D, K), r (D,)),
        the whitened Jacobian of its position and of the tracked ν, and its whitened residual."""
        cal, cfg = self.calibration, self._cfg_for(phases.dtype)
        x, noise_var = _measure(self.base, signals.double(), phases.double(), cfg)
        ph = phases.double() + torch.as_tensor(cal.rotor_phase_rad, dtype=torch.float64)[:, None]
        jac = nuisance_jacobian(cal.scene_for(self.base), poses.double(), ph, DRIFTING, cfg.crb)
        cols = [0, 1] + [i for i, n in enumerate(jac.names) if _group_of(n) in DRIFTING]
        if len(cols) - 2 != len(self.groups):
            raise ValueError(f"drift: {len(cols) - 2} nuisance columns for {len(self.groups)} tracked parameters")
        gains = torch.as_tensor(cal.mic_gains(), dtype=torch.complex128)
        r, a = _whitened(jac, x, gains, noise_var, cols)  # r: (re, im) of (B, M, U); a (B, M, U, P)
        b, half = signals.shape[0], r.numel() // 2
        out = []
        for j in range(b):
            aj = torch.cat([a[j].real.reshape(-1, a.shape[-1]), a[j].imag.reshape(-1, a.shape[-1])])
            rj = torch.cat([r[:half].reshape(b, -1)[j], r[half:].reshape(b, -1)[j]])
            out.append((aj[:, :2], aj[:, 2:], rj))
        return out

    def information(self, signals: torch.Tensor, phases: torch.Tensor, poses: torch.Tensor, blocks=None):
        """(I (K, K), g (K,)): what windows (B, M, T), phases (B, R, N) at poses (B, 3) say about ν,
        each window's position eliminated (`blocks`: theirs, if already computed)."""
        info = torch.zeros(len(self.groups), len(self.groups), dtype=torch.float64)
        grad = torch.zeros(len(self.groups), dtype=torch.float64)
        for a_t, a_n, rj in blocks if blocks is not None else self.blocks(signals, phases, poses):
            proj = a_n - a_t @ torch.linalg.solve(a_t.T @ a_t, a_t.T @ a_n)  # a_n less its position part
            info += proj.T @ proj
            grad += proj.T @ rj
        return info, grad

    def prior(self, windows: int = 1) -> torch.Tensor:
        """The covariance of ν before the next `windows` windows (P + Q each)."""
        return self.cov + windows * self.q

    def update(self, signals: torch.Tensor, phases: torch.Tensor, poses: torch.Tensor, blocks=None) -> Calibration:
        """One predict-update per window (B of them, in order of time: B predictions)."""
        info, grad = self.information(signals, phases, poses, blocks)
        prior = self.prior(signals.shape[0])
        post_info = torch.linalg.inv(prior) + info
        step = torch.linalg.solve(post_info, grad).numpy()
        self.cov = torch.linalg.inv(post_info)
        self.cov = (self.cov + self.cov.T) / 2
        self.calibration = self._moved(step)
        self.windows += signals.shape[0]
        return self.calibration

    def std(self) -> dict[str, np.ndarray]:
        """The tracker's standard deviation of each group (Np, rad, rad, γ)."""
        d = self.cov.diagonal().sqrt().numpy()
        return {g: d[[i for i, x in enumerate(self.groups) if x == g]] for g in DRIFTING}


def steady_state_bound(
    scene: Scene,
    poses: torch.Tensor,
    phases: torch.Tensor,
    snr_db: float,
    cfg: DriftConfig = DriftConfig(),
    iterations: int = 400,
) -> dict[str, float]:
    """Median single-window position bound (m): drifting nuisances known, tracked (the stationary
    Kalman covariance of a random walk observed by windows like `poses`), or free per window."""
    jac = nuisance_jacobian(scene, poses, phases, DRIFTING, cfg.crb)
    fisher = jac.fisher(snr_db)
    keep = [0, 1] + [i for i, n in enumerate(jac.names) if _group_of(n) in DRIFTING]
    f = fisher[:, keep][:, :, keep]
    schur = f[:, 2:, 2:] - f[:, 2:, :2] @ torch.linalg.solve(f[:, :2, :2], f[:, :2, 2:])
    per_window = schur.mean(0)
    tracker = DriftTracker(scene, Calibration.nominal(scene), cfg)
    q, cov = tracker.q, tracker.cov
    for _ in range(iterations):  # Riccati: P ← ((P + Q)⁻¹ + I)⁻¹
        new = torch.linalg.inv(torch.linalg.inv(cov + q) + per_window)
        done = torch.allclose(new, cov, rtol=1e-9, atol=0)
        cov = (new + new.T) / 2
        if done:
            break
    prior = torch.linalg.inv(cov + q)  # what the tracker knows before the window
    tracked = hybrid_position_bound_m(fisher, keep, prior)
    std = cov.diagonal().sqrt()
    return {
        "known_m": float(position_bound_m(fisher, [0, 1]).median()),
        "tracked_m": float(tracked.median()),
        "free_m": float(position_bound_m(fisher, keep).median()),
        "steady_std": {g: float(std[[i for i, x in enumerate(tracker.groups) if x == g]].max()) for g in DRIFTING},
    }
