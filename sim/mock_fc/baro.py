"""The flight controller's own height: barometric, so biased and noisy, not the truth.

Indoors without GNSS or a range finder, EKF2's height reference is the barometer
(EKF2_HGT_REF 0 by default; firmware_params/ekf2_vision_height.params switches it to vision). A
barometer's height error is the usual sensor model of a constant offset, a slowly wandering
(correlated) part and white noise (e.g. MathWorks' barometerSensor: "constant measurement bias,
uncorrelated white noise, and correlated noise"); EKF2 smooths the white part, and indoors the
offset (the pressure at EKF2's height origin, temperature, the rotors' own downwash) is a few
dm. LOCAL_POSITION_NED's down is the true height with this error (`BaroHeight.error_m`), so a
companion that uses it as a prior (companion.localizer: the 3-D search's height) sees what a
real one would. Deterministic per seed, a function of world time (queried in order).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class BaroConfig:
    bias_m: float = 0.2  # reported − true height (m, up), the constant part
    walk_m_per_sqrt_s: float = 0.01  # random walk of the offset: ≈ 8 cm over a minute
    noise_std_m: float = 0.03  # white part left after EKF2's smoothing, per sample
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("bias_m", "walk_m_per_sqrt_s", "noise_std_m"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"baro {name} must be finite, got {getattr(self, name)}")
        if self.walk_m_per_sqrt_s < 0 or self.noise_std_m < 0:
            raise ValueError("baro walk_m_per_sqrt_s and noise_std_m must be ≥ 0")


class BaroHeight:
    """error_m(t): the reported height minus the true one at world time t (s)."""

    def __init__(self, cfg: BaroConfig | None = None) -> None:
        self.cfg = cfg or BaroConfig()
        self._rng = np.random.default_rng(self.cfg.seed)
        self._t = 0.0
        self._walk = 0.0

    def error_m(self, t: float) -> float:
        c = self.cfg
        dt = t - self._t
        if dt > 0:  # (a query back in time reuses the latest offset)
            self._walk += c.walk_m_per_sqrt_s * math.sqrt(dt) * float(self._rng.standard_normal())
            self._t = t
        return c.bias_m + self._walk + c.noise_std_m * float(self._rng.standard_normal())
