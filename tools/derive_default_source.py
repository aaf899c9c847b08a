"""Regenerate sim/data/default_source.npz: the built-in rotor source model, derived from the
physics of a rotating two-blade rotor.

Derivation (low-Mach compact-dipole loading noise, Lowson 1965 / Gutin 1936, in the rotor
plane). Each blade b ∈ {0, 1} is a point force at radius r_e = 0.75 R_tip turning with the
shaft, θ_b(τ) = Ω τ + π b (counter-clockwise). In the rotor plane only the in-plane force
radiates (the thrust is normal to the plane): the blade's drag acts on the air along the
direction of motion t̂(θ) with magnitude

    F_b(θ) = F_0 (1 + ε_b) (1 + κ Σ_arm exp(−wrap(θ − θ_arm)² / 2w²)),   ε_b = ±ε,

a steady part, an unsteady part each time the blade passes over the motor arm (the
blade–arm interaction that dominates multi-rotor tonal noise), and a small blade-to-blade
load imbalance ε that sounds at the shaft rate (the h = 0.5 harmonic). The pressure of a
compact force F moving on a path y(τ), observed at x, is (stationary medium, M ≪ 1)

    p(x, t) = (1/4π) [ r̂·Ḟ / (c R) + r̂·F / R² ]_{τ = t − R(τ)/c},   R = |x − y(τ)|,

evaluated at the exact retarded time (fixed-point iteration). Sampled at 128 samples per
revolution on rings of virtual microphones at the authors' recording radii, projected onto
the model's harmonics (shaft orders 1, 2, 4, 6; the other orders are dropped as the
authors' low-pass and 4-harmonic model do), then fitted onto the 2 × 128 point-source array
with `sim.source_fit.fit_source_model`. The load constants below were chosen once so that
the per-harmonic RMS source amplitudes come out of the same order as the authors' fit
(≈ 0.005, 0.05, 0.006, 0.003 for h = 0.5, 1, 2, 3); `python tools/derive_default_source.py` regenerates
`sim/data/default_source.npz` and prints them: 0.0057, 0.0500, 0.0083, 0.0015, with a relative
fit residual of 3.7 % (monopoles on two rings in the plane cannot represent the in-plane
field of the rotating dipoles exactly; the ridge 1e-3 trades 2 % of residual for amplitudes
without the cancelling giants an unregularised fit produces at h = 2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from rotorloc.sim.constants import HARMONICS, HOVER_SHAFT_RATE_RAD_S, N_BLADES, SAMPLES_PER_REV, SPEED_OF_SOUND_M_S
from rotorloc.sim.source_fit import FitConfig, FitResult, fit_source_model
from rotorloc.sim.sources import RING_RADII_M


@dataclass(frozen=True)
class RotorLoading:
    tip_radius_m: float = RING_RADII_M[0]  # 18-inch rotor
    effective_radius_fraction: float = 0.75
    drag_force_n: float = 1.0  # F_0, sets the overall level (arbitrary pressure units)
    arm_angles_rad: tuple[float, ...] = (math.pi,)  # the motor arm under the disc
    arm_pulse_gain: float = 0.25  # κ
    arm_pulse_width_rad: float = 0.22  # w
    blade_imbalance: float = 0.12  # ε
    shaft_rate_rad_s: float = HOVER_SHAFT_RATE_RAD_S
    speed_of_sound_m_s: float = SPEED_OF_SOUND_M_S


RECORDING_RADII_M = (0.53, 0.57, 0.63, 0.68, 0.73, 0.83, 0.93, 1.03)  # paper §VIII-A
TARGET_RMS = (0.005, 0.05, 0.006, 0.003)


def _drag(theta: np.ndarray, blade: int, ld: RotorLoading) -> tuple[np.ndarray, np.ndarray]:
    """Drag magnitude F(θ) and dF/dθ."""
    pulse = np.zeros_like(theta)
    dpulse = np.zeros_like(theta)
    for arm in ld.arm_angles_rad:
        x = np.angle(np.exp(1j * (theta - arm)))
        g = np.exp(-(x**2) / (2 * ld.arm_pulse_width_rad**2))
        pulse += g
        dpulse += -x / ld.arm_pulse_width_rad**2 * g
    eps = ld.blade_imbalance * (1 if blade == 0 else -1)
    f0 = ld.drag_force_n * (1 + eps)
    return f0 * (1 + ld.arm_pulse_gain * pulse), f0 * ld.arm_pulse_gain * dpulse


def rotor_pressure(observers: np.ndarray, t: np.ndarray, ld: RotorLoading | None = None) -> np.ndarray:
    """Pressure (M, T) of the rotating blades at rotor-frame observers (M, 2), times t (T,) s."""
    ld = ld or RotorLoading()
    r_e = ld.effective_radius_fraction * ld.tip_radius_m
    om, c = ld.shaft_rate_rad_s, ld.speed_of_sound_m_s
    x = observers[:, None, :]
    out = np.zeros((observers.shape[0], t.shape[0]))
    for b in range(N_BLADES):
        tau = np.broadcast_to(t[None, :] - np.linalg.norm(observers, axis=1)[:, None] / c, out.shape).copy()
        for _ in range(30):  # fixed point of τ = t − R(τ)/c, contraction factor ≈ Mach ≈ 0.08
            th = om * tau + math.pi * b
            y = r_e * np.stack([np.cos(th), np.sin(th)], -1)
            tau_new = t[None, :] - np.linalg.norm(x - y, axis=-1) / c
            if np.abs(tau_new - tau).max() < 1e-15:
                break
            tau = tau_new
        th = om * tau + math.pi * b
        y = r_e * np.stack([np.cos(th), np.sin(th)], -1)
        tang = np.stack([-np.sin(th), np.cos(th)], -1)
        inward = -np.stack([np.cos(th), np.sin(th)], -1)
        mag, dmag = _drag(th, b, ld)
        force = mag[..., None] * tang
        dforce = om * (dmag[..., None] * tang + mag[..., None] * inward)
        rvec = x - y
        dist = np.linalg.norm(rvec, axis=-1)
        rhat = rvec / dist[..., None]
        out += ((rhat * dforce).sum(-1) / (c * dist) + (rhat * force).sum(-1) / dist**2) / (4 * math.pi)
    return out


def virtual_recording(
    ld: RotorLoading | None = None, angles: int = 64, revs: int = 1, harmonics=HARMONICS
) -> tuple[np.ndarray, np.ndarray]:
    """Microphone rings at the recording radii; signals projected onto the model's harmonics."""
    ang = 2 * np.pi * (np.arange(angles) + 0.5) / angles
    mics = np.concatenate([np.stack([r * np.cos(ang), r * np.sin(ang)], -1) for r in RECORDING_RADII_M])
    n = SAMPLES_PER_REV * revs
    t = np.arange(n) / SAMPLES_PER_REV * 2 * np.pi / (ld or RotorLoading()).shaft_rate_rad_s
    p = rotor_pressure(mics, t, ld)
    spec = np.fft.rfft(p, axis=1)
    keep = np.zeros_like(spec)
    for h in harmonics:
        k = int(round(2 * h * revs))
        keep[:, k] = spec[:, k]
    return mics, np.fft.irfft(keep, n=n, axis=1)


def derive_default(ld: RotorLoading | None = None, ridge: float = 1e-3) -> FitResult:
    mics, sig = virtual_recording(ld)
    return fit_source_model(mics, sig, cfg=FitConfig(ridge=ridge))


def main() -> None:
    from pathlib import Path

    ld = RotorLoading()
    res = derive_default(ld)
    rms = res.model.rms_amplitude()
    # one overall scale maps the arbitrary F_0 onto the authors' level at the blade-pass harmonic
    scale = TARGET_RMS[1] / rms[1]
    model = res.model
    model = type(model)(
        harmonics=model.harmonics,
        positions_m=model.positions_m,
        amplitude=model.amplitude * scale,
        phase_rad=model.phase_rad,
        name="rotorloc default (rotating two-blade loading noise)",
        provenance={
            **model.provenance,
            "derivation": "tools/derive_default_source.py",
            "loading": ld.__dict__,
            "level_scale": float(scale),
        },
    )
    out = Path(__file__).resolve().parents[1] / "sim" / "data" / "default_source.npz"
    model.save(out)
    print(f"wrote {out}: relative fit residual {res.relative_residual:.2e}, {res.iterations} L-BFGS evaluations")
    print(
        "per-harmonic RMS amplitude:",
        ", ".join(f"h={h:g}: {a:.4f}" for h, a in zip(model.harmonics, model.rms_amplitude(), strict=True)),
    )


if __name__ == "__main__":
    main()
