"""Other sound sources in the room: narrowband tones and broadband fan noise.

A real room hums. Two kinds of interference are added to the microphones on top of the
drone's own sound and the white sensor noise (`sim.noise`):

- a narrowband tone (a fan's blade pass, a machine, mains hum) of frequency f and power
  L dB below a reference mean-square pressure P_ref (Pa²):

      t_m(t) = A cos(2π f t + φ_m),   A = √(2 P_ref 10^(L/10)),

  with a phase φ_m per microphone drawn once (the source sits somewhere in the room: the
  paths to the microphones differ) and t absolute time, so consecutive blocks join up;
- broadband fan noise: Gaussian, independent per microphone (a diffuse field: the mic ring's
  1.8 m diameter exceeds λ/2 above 95 Hz), coloured by a first-order low-pass of corner f_c,

      PSD(f) ∝ 1 / (1 + (f/f_c)²)      (y_k = a y_{k−1} + (1 − a) x_k, a = e^{−2π f_c / f_s}),

  of total power L dB below P_ref; the filter state is carried across blocks.

`RoomInterference.render(t0, n)` gives (M, n) samples at world times t0 + k/f_s; the demo
world (`sim.demo.world.WorldConfig.interference`) and the reality benchmark
(`benchmarks/bench_reality.py`) add them to the microphones.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Tone:
    frequency_hz: float
    level_db: float  # power re. the reference mean-square pressure (−20: a hundredth of it)


@dataclass(frozen=True)
class FanNoise:
    level_db: float  # total power re. the reference mean-square pressure
    corner_hz: float = 80.0  # the low-pass corner: most of a fan's broadband power is below it


@dataclass(frozen=True)
class InterferenceConfig:
    tones: tuple[Tone, ...] = ()
    fan: FanNoise | None = None
    reference_power_pa2: float = 1.0  # P_ref: the levels' 0 dB (the bench: the drone's own mean square)

    def __post_init__(self) -> None:
        if not self.reference_power_pa2 > 0:
            raise ValueError(f"reference_power_pa2 must be > 0 Pa², got {self.reference_power_pa2}")
        for t in self.tones:
            if not t.frequency_hz > 0:
                raise ValueError(f"a tone's frequency must be > 0 Hz, got {t.frequency_hz}")
        if self.fan is not None and not self.fan.corner_hz > 0:
            raise ValueError(f"the fan noise's corner must be > 0 Hz, got {self.fan.corner_hz}")


class RoomInterference:
    """The room's other sources at M microphones sampled at `rate_hz` (stateful: the fan's filter)."""

    def __init__(self, cfg: InterferenceConfig, n_mics: int, rate_hz: float, seed: int | None = 0) -> None:
        self.cfg, self.n_mics, self.rate_hz = cfg, n_mics, rate_hz
        self._rng = np.random.default_rng(seed)
        self._tone_phase = self._rng.uniform(0, 2 * math.pi, (len(cfg.tones), n_mics))  # φ_m per tone
        for t in cfg.tones:
            if t.frequency_hz >= rate_hz / 2:
                raise ValueError(f"tone at {t.frequency_hz} Hz is above the Nyquist frequency {rate_hz / 2} Hz")
        self._fan_state = None
        if cfg.fan is not None:
            a = math.exp(-2 * math.pi * cfg.fan.corner_hz / rate_hz)
            # the low-pass' output variance is (1 − a)/(1 + a) of its white input's
            self._fan_a = a
            self._fan_in_std = math.sqrt(cfg.reference_power_pa2 * 10 ** (cfg.fan.level_db / 10) * (1 + a) / (1 - a))
            self._fan_state = self._rng.normal(0, 1, n_mics) * self._fan_in_std * math.sqrt((1 - a) / (1 + a))

    def render(self, t0: float, n: int) -> np.ndarray:
        """(M, n) interference at world times t0 + k / rate_hz (float64, Pa)."""
        out = np.zeros((self.n_mics, n))
        t = t0 + np.arange(n) / self.rate_hz
        for tone, phase in zip(self.cfg.tones, self._tone_phase, strict=True):
            amp = math.sqrt(2 * self.cfg.reference_power_pa2 * 10 ** (tone.level_db / 10))
            out += amp * np.cos(2 * math.pi * tone.frequency_hz * t[None, :] + phase[:, None])
        if self._fan_state is not None:
            out += self._fan_block(n)
        return out

    def _fan_block(self, n: int) -> np.ndarray:
        from scipy.signal import lfilter

        a = self._fan_a
        x = self._rng.normal(0, self._fan_in_std, (self.n_mics, n))
        y, zf = lfilter([1 - a], [1, -a], x, axis=-1, zi=(a * self._fan_state)[:, None])
        self._fan_state = zf[:, 0] / a
        return y
