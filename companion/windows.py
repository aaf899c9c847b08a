"""One localization window: audio and rotor phases over one modulation period.

A window starts on a plan period, t_w = t_start + n·T_p in FC time, and holds 1025 samples
at the model rate f_s (= one period plus one sample, as the estimators are trained). Its
audio is resampled from the ring at the host times TIMESYNC gives for t_w + k/f_s; its
rotor phases follow the estimator's convention: rotor angle = Ω τ + φ(τ), τ from t_w.

Order tracking with a known plan: the rotors run the plan's realized phase φ_plan(τ)
(the shaft-angle loop's steady state, which the commander computed) up to a per-rotor
constant and a small rate offset (the plan's hover-rate correction), so

    φ(τ) = φ_plan(τ) + c_r + d_r τ,

with (c_r, d_r) fitted to the measured shaft angles in the window, φ_meas(τ_i) =
θ_i − Ω τ_i. The fit's residual is the check: a window whose telemetry does not follow
the plan to `max_residual_rad` is rejected. The rate offset d (mean over rotors) is then
removed by sampling in the rotor-angle domain (order tracking, as the authors did with an
encoder): sample k is taken when the base angle has advanced by 2πk/128, at
τ_k = k / (f_s (1 + d/Ω)), so the window holds exactly one period of the plan and the
phases the estimator gets, φ_plan + c_r, are periodic as it assumes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from rotorloc.companion.config import AudioConfig
from rotorloc.companion.telemetry import RotorSample, wrap_pi

MAX_RESIDUAL_RAD = 0.1  # phase-noise std is ~0.002 rad; 0.1 rad means the plan is not followed
FLAT_FRACTION = 1e-6  # a channel's std below this × full scale carries no sound (24-bit LSB ≈ 1.2e-7)


class WindowRejected(Exception):
    """The window failed a check (the message says which); it is counted, never used."""


class AudioFault(WindowRejected):
    """The audio itself is broken (NaN or inf samples): the capture chain is faulty, not just one
    window, so beyond discarding the window the commander stops the modulation."""


@dataclass(frozen=True)
class Window:
    fc_start_s: float
    signals: np.ndarray  # (M, T) model rate
    phases: np.ndarray  # (R, N) rad, estimator convention
    azimuth_rad: float
    yaw_ned_rad: float
    local_start_s: float  # host time of the first sample (the audio timestamp)
    phase_residual_rad: float
    alignment_s: float = 0.0  # correction applied to the audio sampling times
    yaw_rate_rad_s: float = 0.0  # at the window's centre (telemetry)
    speed_m_s: float = math.nan  # the largest horizontal speed over the window (LOCAL_POSITION_NED); nan: none
    # the flight controller's height at the window's centre (m above the floor, the scene's z:
    # the barometer plus the offset of companion.height_prior, LocalizerTask.fc_height_m); nan: none
    height_m: float = math.nan


def window_phases(
    samples: list[RotorSample],
    fc_start_s: float,
    plan_realized: np.ndarray,
    period_s: float,
    omega_rad_s: float,
    max_residual_rad: float = MAX_RESIDUAL_RAD,
) -> tuple[np.ndarray, float, float]:
    """(R, N) phases on the angle grid, the fit's RMS residual (rad), the rate offset d (rad/s)."""
    if len(samples) < 4:
        raise WindowRejected(f"only {len(samples)} rotor phase samples in the window")
    n_grid = plan_realized.shape[1]
    tau = np.array([s.fc_s - fc_start_s for s in samples])  # (I,)
    theta = np.stack([s.angle_rad for s in samples], axis=1)  # (R, I)
    grid_t = np.arange(n_grid) * period_s / n_grid
    plan_at = np.stack([np.interp(tau, grid_t, p, period=period_s) for p in plan_realized])
    meas = theta - omega_rad_s * tau[None, :] - plan_at  # c + d τ + noise, up to 2π
    meas = np.unwrap(wrap_pi(meas), axis=1)
    a = np.stack([np.ones_like(tau), tau], axis=1)  # (I, 2)
    coef, *_ = np.linalg.lstsq(a, meas.T, rcond=None)  # (2, R)
    resid = meas.T - a @ coef
    rms = float(np.sqrt(np.mean(resid**2)))
    if not math.isfinite(rms) or rms > max_residual_rad:
        raise WindowRejected(f"rotor telemetry does not follow the plan (residual {rms:.3f} rad)")
    d = float(np.mean(coef[1]))
    # c_r is defined mod 2π (the sound is 2π-periodic in each shaft angle); a learned
    # estimator saw c = 0 at training, so it gets the representative nearest to 0.
    const = wrap_pi(coef[0] + (coef[1] - d) * 0.5 * period_s)
    phases = plan_realized + const[:, None]
    return phases, rms, d


def check_capture(block: np.ndarray, audio: AudioConfig) -> None:
    """Raw device samples (n, C) of a window, before resampling (which would round a clipped
    flat top): refuse clipping, a DC offset or a rail-stuck channel, and a dead channel —
    whatever the estimator would make of them (only the physics estimator's χ²
    test refused clipped audio)."""
    fs = audio.full_scale
    mag = np.abs(block)
    clipped = np.mean(mag >= audio.clip_level * fs, axis=0)  # (C,)
    worst = int(np.argmax(clipped))
    if clipped[worst] > audio.max_clipped_fraction:
        raise WindowRejected(f"audio clipped (mic {worst}: {100 * clipped[worst]:.2f} % of samples at full scale)")
    dc = np.abs(np.mean(block, axis=0)) / fs  # (C,)
    worst = int(np.argmax(dc))
    if dc[worst] > audio.max_dc_fraction:
        raise WindowRejected(f"audio DC offset or saturated (mic {worst}: mean {dc[worst]:.2f} of full scale)")
    flat = np.std(block, axis=0) < FLAT_FRACTION * fs
    if np.any(flat) and not np.all(flat):  # all flat is check_audio's "all zeros"
        raise WindowRejected(f"audio channel flat (mic {int(np.argmax(flat))}: dead or stuck)")


def check_audio(signals: np.ndarray) -> None:
    if not np.all(np.isfinite(signals)):
        raise AudioFault("audio contains NaN or inf")
    if not np.any(signals):
        raise WindowRejected("audio is all zeros (muted or disconnected microphones)")
