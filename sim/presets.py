"""The paper's hand-crafted modulations (§VIII-D, Fig. 5) as named presets.

With A = 20° and T_p = 8 revolutions, a pure sine φ_r(t) = a sin(2π k t / T_p) is the
single basis term β_rk = 2π k a / T_p (because φ = Σ β_k (T_p/2πk) sin(2πkt/T_p)). Its
peaks are |φ| = a, |φ̇| = 2πk a/T_p = β_rk, |φ̈| = (2πk/T_p)² a.

| preset             | φ_r(t)                                  | representation              |
|--------------------|-----------------------------------------|-----------------------------|
| constant           | 0                                       | β = 0 (exact)               |
| slow_sine          | A sin(2πt/T_p)                          | β_r1 (exact)                |
| fast_sine          | A_f sin(2π·10 t/T_p), A_f = 2°          | β_r10 (exact, needs K ≥ 10) |
| gradual_frequency  | A/(r+1) · sin(2π(r+1)t/T_p)             | β_r,r+1 = 2πA/T_p (exact)   |
| offset             | A sin(2πt/T_p) + r·90°                  | β_r1 + constant offset c_r  |
| offset_quadrature  | A sin(2πt/T_p + r·90°)                  | explicit waveform           |

The basis cannot hold a constant φ (φ̇ has no k = 0 term) nor a cosine in φ (no sine in
φ̇). "Offset" in the paper ("sine waves … offset by multiples of 90 degrees for each
rotor") is read by default as a constant shaft-angle offset r·90° (the inter-rotor phase
differences of the paper's "constant modulations"), carried by `PhasePlan.offset_rad`;
the other reading — the sine's argument shifted by r·90°, a quarter period in time — is
`offset_quadrature`, held as samples (`sim.waveform.SampledModulation`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from rotorloc.sim.constants import PERIOD_S
from rotorloc.sim.phase_plan import PhasePlan
from rotorloc.sim.waveform import GRID_SAMPLES, Modulation, SampledModulation


@dataclass(frozen=True)
class PresetConfig:
    """Parameters of the hand-crafted modulations (paper §VIII-D defaults)."""

    n_rotors: int = 4
    n_harmonics: int = 10  # K
    period_s: float = PERIOD_S  # T_p = 8 revolutions
    slow_sine_peak_deg: float = 20.0  # A
    fast_sine_peak_deg: float = 2.0  # A_f
    fast_sine_cycles_per_period: int = 10
    offset_step_deg: float = 90.0  # per rotor
    waveform_samples: int = GRID_SAMPLES  # for presets held as explicit samples


def _beta_for_sine(peak_rad: float, k: int, period_s: float) -> float:
    """β_k of φ = a sin(2πkt/T_p): β_k = 2πk a / T_p (rad/s)."""
    return 2.0 * math.pi * k * peak_rad / period_s


def _plan(config: PresetConfig, name: str, beta: np.ndarray, offset: np.ndarray | None = None) -> PhasePlan:
    return PhasePlan(
        beta=beta,
        period_s=config.period_s,
        name=name,
        offset_rad=offset,
        provenance={"preset": name, "source": "paper §VIII-D hand-crafted modulation"},
    )


def _check_harmonic(config: PresetConfig, k: int, name: str) -> None:
    if k > config.n_harmonics:
        raise ValueError(
            f"preset {name!r} needs harmonic {k} but the basis has K = {config.n_harmonics}; use n_harmonics ≥ {k}"
        )


def constant(config: PresetConfig = PresetConfig()) -> PhasePlan:
    return _plan(config, "constant", np.zeros((config.n_rotors, config.n_harmonics)))


def slow_sine(config: PresetConfig = PresetConfig()) -> PhasePlan:
    beta = np.zeros((config.n_rotors, config.n_harmonics))
    beta[:, 0] = _beta_for_sine(math.radians(config.slow_sine_peak_deg), 1, config.period_s)
    return _plan(config, "slow_sine", beta)


def fast_sine(config: PresetConfig = PresetConfig()) -> PhasePlan:
    k = config.fast_sine_cycles_per_period
    _check_harmonic(config, k, "fast_sine")
    beta = np.zeros((config.n_rotors, config.n_harmonics))
    beta[:, k - 1] = _beta_for_sine(math.radians(config.fast_sine_peak_deg), k, config.period_s)
    return _plan(config, "fast_sine", beta)


def gradual_frequency(config: PresetConfig = PresetConfig()) -> PhasePlan:
    _check_harmonic(config, config.n_rotors, "gradual_frequency")
    beta = np.zeros((config.n_rotors, config.n_harmonics))
    peak = math.radians(config.slow_sine_peak_deg)
    for r in range(config.n_rotors):
        beta[r, r] = _beta_for_sine(peak / (r + 1), r + 1, config.period_s)
    return _plan(config, "gradual_frequency", beta)


def offset(config: PresetConfig = PresetConfig()) -> PhasePlan:
    plan = slow_sine(config)
    step = math.radians(config.offset_step_deg)
    return _plan(config, "offset", plan.beta, np.arange(config.n_rotors) * step)


def offset_quadrature(config: PresetConfig = PresetConfig()) -> SampledModulation:
    n = config.waveform_samples
    t = np.arange(n) * (config.period_s / n)
    shift = math.radians(config.offset_step_deg) * np.arange(config.n_rotors)[:, None]
    samples = math.radians(config.slow_sine_peak_deg) * np.sin(2 * math.pi * t / config.period_s + shift)
    return SampledModulation(
        samples,
        config.period_s,
        "offset_quadrature",
        {"preset": "offset_quadrature", "source": "paper §VIII-D, time-shifted reading"},
    )


PRESETS: dict[str, Callable[[PresetConfig], Modulation]] = {
    "constant": constant,
    "slow_sine": slow_sine,
    "fast_sine": fast_sine,
    "gradual_frequency": gradual_frequency,
    "offset": offset,
    "offset_quadrature": offset_quadrature,
}


def preset(name: str, config: PresetConfig = PresetConfig()) -> Modulation:
    """The named hand-crafted modulation; ValueError listing the names if unknown."""
    try:
        make = PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown modulation preset {name!r}; choose one of {sorted(PRESETS)}") from None
    return make(config)
