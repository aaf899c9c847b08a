"""The shaft-angle control loop: how a commanded phase becomes a realized one.

The authors' loop (REFERENCE.md) has plant P(s) = 1/s (shaft angle from commanded rate)
and controller C(s) = (b₁ s + b₀)/(s + a₀) = (250 s + 200)/(s + 1), a lead-lag the paper
calls "a PD controller". The loop acts on the phase φ (the shaft angle minus the nominal
Ω t; P is linear, so the feed-forward Ω drops out). With a rate disturbance d at the plant
input (ESC/commutation ripple, rad/s) and angle-sensor noise n (encoder, rad):

    φ_real = T(s) φ_cmd + S_d(s) d − T(s) n
    T(s)   = L/(1 + L) = (b₁ s + b₀) / (s² + (a₀ + b₁) s + b₀)        (L = C P)
    S_d(s) = P/(1 + L) = (s + a₀) / (s² + (a₀ + b₁) s + b₀)

Poles −0.799 and −250.2 rad/s, zero −0.8: T is close to a first-order low-pass with a
250 rad/s (40 Hz) bandwidth, so the fast-sine preset (k = 10, 184 rad/s) is realized at
|T| ≈ 0.81 and 37° late. Both noise paths are low-pass too: the phase noise is coloured.

State space (x = [φ, x_c], x_c the controller's state; inputs [φ_cmd, d, n]):

    φ̇   = −b₁ φ + (b₀ − b₁ a₀) x_c + b₁ φ_cmd + d − b₁ n
    ẋ_c = −φ − a₀ x_c + φ_cmd − n

Two forms:
- `realize_phase` (torch, differentiable, for training): the periodic steady state of the
  loop on a whole period grid (…, R, N), computed exactly in the frequency domain, plus
  noise shaped by the loop and scaled to a phase SNR. The noise is added in the forward
  pass only (paper §VIII-F); by default the whole loop is straight-through (identity
  gradient), optionally the gradient flows through T.
- `ShaftAngleLoop` (numpy, time domain, for the mock flight controller): the same system
  discretized with the bilinear (Tustin) transform, stepped one sample at a time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import scipy.linalg
import scipy.signal
import torch
from rotorloc.sim.constants import MODEL_RATE_HZ, PERIOD_S

NoiseInput = Literal["disturbance", "sensor"]


@dataclass(frozen=True)
class ShaftAngleLoopConfig:
    """C(s) = (b₁ s + b₀)/(s + a₀) on P(s) = 1/s; the authors' values by default."""

    controller_gain_s: float = 250.0  # b₁, 1/s: rate command per rad of error at high frequency
    controller_gain_dc: float = 200.0  # b₀, 1/s²: b₀/a₀ is the DC gain
    controller_pole_rad_s: float = 1.0  # a₀, rad/s
    noise_input: NoiseInput = "disturbance"  # where the loop's noise enters

    def __post_init__(self) -> None:
        for name in ("controller_gain_s", "controller_gain_dc", "controller_pole_rad_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"loop.{name} must be a positive finite number, got {value!r}")
        if self.noise_input not in ("disturbance", "sensor"):
            raise ValueError(f"loop.noise_input must be 'disturbance' or 'sensor', got {self.noise_input!r}")

    def state_space(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(A, B, C, D) of the closed loop, inputs [φ_cmd, d, n], output φ_real."""
        b1, b0, a0 = self.controller_gain_s, self.controller_gain_dc, self.controller_pole_rad_s
        a = np.array([[-b1, b0 - b1 * a0], [-1.0, -a0]])
        b = np.array([[b1, 1.0, -b1], [1.0, 0.0, -1.0]])
        c = np.array([[1.0, 0.0]])
        d = np.zeros((1, 3))
        return a, b, c, d

    def noise_channel(self) -> int:
        return 1 if self.noise_input == "disturbance" else 2

    def tracking_response(self, omega_rad_s: np.ndarray) -> np.ndarray:
        """T(jω), complex, for angular frequencies ω (rad/s)."""
        s = 1j * np.asarray(omega_rad_s, dtype=np.float64)
        b1, b0, a0 = self.controller_gain_s, self.controller_gain_dc, self.controller_pole_rad_s
        return (b1 * s + b0) / (s**2 + (a0 + b1) * s + b0)

    def noise_response(self, omega_rad_s: np.ndarray) -> np.ndarray:
        """S_d(jω) (disturbance) or −T(jω) (sensor): how the loop's noise reaches φ."""
        s = 1j * np.asarray(omega_rad_s, dtype=np.float64)
        b1, b0, a0 = self.controller_gain_s, self.controller_gain_dc, self.controller_pole_rad_s
        if self.noise_input == "disturbance":
            return (s + a0) / (s**2 + (a0 + b1) * s + b0)
        return -self.tracking_response(omega_rad_s)


# --- (a) differentiable periodic form --------------------------------------------------------


def _periodic_filter(x: torch.Tensor, response: np.ndarray) -> torch.Tensor:
    """Periodic steady state of an LTI system on samples x (..., N): irfft(rfft(x)·H)."""
    h = torch.as_tensor(response, dtype=torch.complex128, device=x.device).to(
        torch.complex64 if x.dtype == torch.float32 else torch.complex128
    )
    return torch.fft.irfft(torch.fft.rfft(x, dim=-1) * h, n=x.shape[-1], dim=-1)


def _bin_frequencies(n: int, period_s: float) -> np.ndarray:
    return 2.0 * math.pi * np.arange(n // 2 + 1) / period_s  # rad/s


def loop_noise(
    shape: tuple[int, ...],
    period_s: float = PERIOD_S,
    config: ShaftAngleLoopConfig | None = None,
    generator: torch.Generator | None = None,
    dtype: torch.dtype = torch.float64,
) -> torch.Tensor:
    """Coloured phase noise (…, N) on the period grid: white noise through the loop's noise path,
    normalised to unit mean square over the last axis (so callers set its power)."""
    config = config or ShaftAngleLoopConfig()
    white = torch.randn(shape, generator=generator, dtype=dtype)
    shaped = _periodic_filter(white, config.noise_response(_bin_frequencies(shape[-1], period_s)))
    return shaped / shaped.pow(2).mean(-1, keepdim=True).sqrt()


def realize_phase(
    commanded: torch.Tensor,
    phase_snr_db: float | torch.Tensor = math.inf,
    period_s: float = PERIOD_S,
    config: ShaftAngleLoopConfig | None = None,
    generator: torch.Generator | None = None,
    straight_through: bool = True,
) -> torch.Tensor:
    """Realized phase on the period grid for commanded phase (…, R, N), rad.

    φ_real = T φ_cmd + ν, the loop's periodic steady state plus coloured noise ν with

        10 log₁₀( mean((φ_cmd − φ̄_cmd)²) / mean(ν²) ) = phase_snr_db

    exactly over each window (means over rotors and samples of one batch element), φ̄_cmd each
    rotor's mean over the period. The signal is the modulation about each rotor's constant: a
    constant shaft-angle offset carries no modulation and is arbitrary (the realized phase is
    known only up to constants), so it must not set the noise level — with mean(φ_cmd²), the
    `offset` preset's r·90° constants put 21.7 dB more noise on a learned plan started from it
    than its modulation's SNR said (`reports/neural/phase_snr_probe.py`). An unmodulated
    (constant) command has no signal power and gets no noise. `phase_snr_db` may be a
    tensor broadcasting to the batch dims (…) for a range of SNRs in one batch; inf = no noise.

    Gradient: the noise never carries one (forward pass only, paper §VIII-F). With
    `straight_through` the whole perturbation φ_real − φ_cmd is detached too, so
    ∂φ_real/∂φ_cmd = I; otherwise the gradient flows through T.
    """
    config = config or ShaftAngleLoopConfig()
    n = commanded.shape[-1]
    tracked = _periodic_filter(commanded, config.tracking_response(_bin_frequencies(n, period_s)))
    snr = torch.as_tensor(phase_snr_db, dtype=commanded.dtype, device=commanded.device)
    with torch.no_grad():
        modulation = commanded - commanded.mean(dim=-1, keepdim=True)
        signal_power = modulation.pow(2).mean(dim=(-2, -1))  # (…)
        noise_power = signal_power * torch.pow(10.0, -snr / 10.0)  # inf SNR → 0
        nu = loop_noise(tuple(commanded.shape), period_s, config, generator, commanded.dtype)
        nu = nu.to(commanded.device) * noise_power.sqrt()[..., None, None]
    if straight_through:
        return commanded + (tracked + nu - commanded).detach()
    return tracked + nu


# --- (b) time-domain form for the mock flight controller ------------------------------------


class ShaftAngleLoop:
    """The loop for R rotors, one sample at a time (bilinear discretization of the state space).

    `noise_std_rad` is the stationary standard deviation of the realized phase noise (rad)
    with a zero command; the white input driving the noise path is scaled to produce it
    (discrete Lyapunov equation). `step(φ_cmd)` returns φ_real for this sample and advances
    the state by `dt_s`.
    """

    def __init__(
        self,
        n_rotors: int = 4,
        dt_s: float = 1.0 / MODEL_RATE_HZ,
        noise_std_rad: float = 0.0,
        seed: int | None = None,
        config: ShaftAngleLoopConfig | None = None,
    ) -> None:
        if not (isinstance(n_rotors, int) and n_rotors >= 1):
            raise ValueError(f"n_rotors must be a positive integer, got {n_rotors!r}")
        if not (math.isfinite(dt_s) and dt_s > 0):
            raise ValueError(f"dt_s must be a positive finite time step in seconds, got {dt_s!r}")
        if not (math.isfinite(noise_std_rad) and noise_std_rad >= 0):
            raise ValueError(f"noise_std_rad must be a finite number ≥ 0, got {noise_std_rad!r}")
        self.config = config or ShaftAngleLoopConfig()
        self.n_rotors, self.dt_s, self.noise_std_rad = n_rotors, dt_s, noise_std_rad
        a, b, c, d, _ = scipy.signal.cont2discrete(self.config.state_space(), dt_s, method="bilinear")
        self._a, self._b, self._c, self._d = a, b, c.ravel(), d.ravel()
        self._noise_input_std = noise_std_rad / self.unit_noise_std() if noise_std_rad > 0 else 0.0
        self._rng = np.random.default_rng(seed)
        self.reset()

    def unit_noise_std(self) -> float:
        """Stationary output std for unit-variance white noise on the noise input."""
        j = self.config.noise_channel()
        b_w, d_w = self._b[:, j : j + 1], self._d[j]
        p = scipy.linalg.solve_discrete_lyapunov(self._a, b_w @ b_w.T)
        return math.sqrt(float(self._c @ p @ self._c) + d_w**2)

    def reset(self) -> None:
        """Zero state: realized phase 0, controller at rest (the noise stream continues)."""
        self._x = np.zeros((self.n_rotors, self._a.shape[0]))

    def step(self, commanded_phase: np.ndarray) -> np.ndarray:
        """Realized phase (R,) in rad for commanded phase (R,) in rad at this sample."""
        cmd = np.asarray(commanded_phase, dtype=np.float64)
        if cmd.shape != (self.n_rotors,):
            raise ValueError(f"commanded_phase must have shape ({self.n_rotors},), got {cmd.shape}")
        if not np.all(np.isfinite(cmd)):
            raise ValueError(f"commanded_phase must be finite, got {cmd}")
        u = np.zeros((self.n_rotors, 3))
        u[:, 0] = cmd
        if self._noise_input_std > 0:
            u[:, self.config.noise_channel()] = self._noise_input_std * self._rng.standard_normal(self.n_rotors)
        y = self._x @ self._c + u @ self._d
        self._x = self._x @ self._a.T + u @ self._b.T
        return y

    def step_block(self, commanded_phase: np.ndarray) -> np.ndarray:
        """Realized phases (n, R) for commanded phases (n, R), n samples in a row: the same
        numbers, noise draws included, as n calls of `step` (tests/test_phase_loop.py), with
        the checks and the noise drawn once (the mock steps a second of world time at once)."""
        cmd = np.asarray(commanded_phase, dtype=np.float64)
        if cmd.ndim != 2 or cmd.shape[1] != self.n_rotors:
            raise ValueError(f"commanded_phase must have shape (n, {self.n_rotors}), got {cmd.shape}")
        if not np.all(np.isfinite(cmd)):
            raise ValueError("commanded_phase must be finite")
        u = np.zeros((len(cmd), self.n_rotors, 3))
        u[:, :, 0] = cmd
        if self._noise_input_std > 0:
            u[:, :, self.config.noise_channel()] = self._noise_input_std * self._rng.standard_normal(cmd.shape)
        direct = u @ self._d  # (n, R): the inputs' share of each output, computed apart from the state
        drive = u @ self._b.T  # (n, R, S)
        y = np.empty_like(cmd)
        x, c, a_t = self._x, self._c, self._a.T
        for k in range(len(cmd)):
            y[k] = x @ c + direct[k]
            x = x @ a_t + drive[k]
        self._x = x
        return y
