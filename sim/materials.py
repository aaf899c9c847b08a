"""Surface materials: energy absorption per octave band, amplitude reflection per frequency.

The convention is pyroomacoustics' `Material` (pyroomacoustics/parameters.py): a list of
energy absorption coefficients α at the octave-band centres 125, 250, 500, 1000, 2000, 4000,
8000 Hz (the first len(α) of them), or one frequency-flat α. A reflection scales a pressure
amplitude by √(1 − α(f)). Between and beyond the bands α is interpolated as pyroomacoustics
does (`OctaveBandsFactory.__call__`): linearly in log₂ f, extrapolated linearly past the end
bands, then clipped to [0, 1]. Every rotor harmonic (23–141 Hz at hover) lies below the
lowest band, 125 Hz, so it is the 125 → 250 Hz slope, extrapolated, that sets it.

`NAMED_ABSORPTION` copies a few entries of pyroomacoustics' material table
(pyroomacoustics/data/materials.json, pyroomacoustics 0.10.1, MIT licence, © 2014–2017
EPFL-LCAV; the table cites Vorländer, *Auralization*, 2008) by their pyroomacoustics names.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

OCTAVE_CENTRES_HZ = (125.0, 250.0, 500.0, 1000.0, 2000.0, 4000.0, 8000.0)  # pyroomacoustics' bands

NAMED_ABSORPTION: dict[str, tuple[float, ...]] = {
    "hard_surface": (0.02, 0.02, 0.03, 0.03, 0.04, 0.05, 0.05),
    "brickwork": (0.01, 0.02, 0.02, 0.03, 0.03, 0.04, 0.04),
    "rough_concrete": (0.02, 0.03, 0.03, 0.03, 0.04, 0.07, 0.07),
    "concrete_floor": (0.01, 0.03, 0.05, 0.02, 0.02, 0.02, 0.02),
    "marble_floor": (0.01, 0.01, 0.01, 0.02, 0.02, 0.02, 0.02),
    "linoleum_on_concrete": (0.02, 0.03, 0.03, 0.03, 0.03, 0.02),
    "carpet_cotton": (0.07, 0.31, 0.49, 0.81, 0.66, 0.54, 0.48),
    "plasterboard": (0.15, 0.1, 0.06, 0.04, 0.04, 0.05, 0.05),
    "wooden_lining": (0.27, 0.23, 0.22, 0.15, 0.1, 0.07, 0.06),
    "ceiling_plasterboard": (0.2, 0.15, 0.1, 0.08, 0.04, 0.02),
    "ceiling_fibre_absorber": (0.48, 0.97, 1.0, 0.97, 1.0, 1.0, 1.0),
}


@dataclass(frozen=True)
class Material:
    """Energy absorption α per octave band (`centres_hz`, default pyroomacoustics' first len(α))."""

    absorption: tuple[float, ...]
    centres_hz: tuple[float, ...] | None = None
    name: str = "material"

    def __post_init__(self) -> None:
        a = tuple(float(v) for v in self.absorption)
        object.__setattr__(self, "absorption", a)
        if not a:
            raise ValueError(f"material {self.name!r}: give at least one energy absorption coefficient")
        for i, v in enumerate(a):
            if not (math.isfinite(v) and 0.0 <= v <= 1.0):
                raise ValueError(f"material {self.name!r}: absorption[{i}] = {v}: energy absorption must be in [0, 1]")
        if self.centres_hz is None:
            if len(a) > len(OCTAVE_CENTRES_HZ):
                raise ValueError(f"material {self.name!r}: {len(a)} bands; at most {len(OCTAVE_CENTRES_HZ)} octaves")
            object.__setattr__(self, "centres_hz", OCTAVE_CENTRES_HZ[: len(a)])
        f = tuple(float(v) for v in self.centres_hz)
        object.__setattr__(self, "centres_hz", f)
        if len(f) != len(a):
            raise ValueError(f"material {self.name!r}: {len(a)} absorption coefficients for {len(f)} band centres")
        if any(not (v > 0 and math.isfinite(v)) for v in f) or any(b <= c for c, b in zip(f, f[1:], strict=False)):
            raise ValueError(f"material {self.name!r}: band centres {f} must be positive and increasing (Hz)")

    @classmethod
    def flat(cls, absorption: float, name: str | None = None) -> Material:
        return cls((absorption,), name=name or f"flat α={absorption:g}")

    @classmethod
    def from_reflection(cls, gamma: float, name: str | None = None) -> Material:
        """The flat material whose amplitude reflection is γ (α = 1 − γ²)."""
        if not (math.isfinite(gamma) and 0.0 <= gamma <= 1.0):
            raise ValueError(f"amplitude reflection γ = {gamma} must be in [0, 1]")
        return cls((1.0 - gamma * gamma,), name=name or f"γ={gamma:g}")

    @classmethod
    def named(cls, name: str) -> Material:
        """A material of pyroomacoustics' table by its name (`NAMED_ABSORPTION`)."""
        if name not in NAMED_ABSORPTION:
            raise ValueError(f"material {name!r} is not one of {sorted(NAMED_ABSORPTION)}")
        return cls(NAMED_ABSORPTION[name], name=name)

    @property
    def is_flat(self) -> bool:
        return len(set(self.absorption)) == 1

    def absorption_at(self, freq_hz) -> np.ndarray:
        """α(f): linear in log₂ f through the bands, extrapolated linearly, clipped to [0, 1]."""
        f = np.asarray(freq_hz, dtype=np.float64)
        a = np.asarray(self.absorption)
        if len(a) == 1:
            return np.full(f.shape, a[0])
        x, xq = np.log2(np.asarray(self.centres_hz)), np.log2(f)
        seg = np.clip(np.searchsorted(x, xq) - 1, 0, len(x) - 2)  # the end segments extrapolate
        t = (xq - x[seg]) / (x[seg + 1] - x[seg])
        return np.clip(a[seg] + t * (a[seg + 1] - a[seg]), 0.0, 1.0)

    def reflection_at(self, freq_hz) -> np.ndarray:
        """Amplitude reflection √(1 − α(f))."""
        return np.sqrt(1.0 - self.absorption_at(freq_hz))


def material_from_spec(spec, where: str) -> Material:
    """A material from a setup file: a name from `NAMED_ABSORPTION`, one flat α, or a list of α per octave band."""
    if isinstance(spec, str):
        return Material.named(spec)
    if isinstance(spec, (int, float)) and not isinstance(spec, bool):
        return Material.flat(float(spec), name=f"{where} α={spec:g}")
    if isinstance(spec, list) and spec and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in spec):
        return Material(tuple(float(v) for v in spec), name=where)
    raise ValueError(
        f"{where}: expected a material name ({', '.join(sorted(NAMED_ABSORPTION))}), one energy absorption "
        f"in [0, 1], or a list of them per octave band from 125 Hz; got {spec!r}"
    )
