"""Rotor source models: fixed point sources × harmonics (paper eq. 1–2).

Source s of a rotor emits a_s(t) = Σ_h α_sh cos(2h θ(t) + ψ_sh), θ the rotor's shaft
angle along its spin direction (θ = Ω t unmodulated), so harmonic h sounds at h × the
blade-pass frequency (2h × the shaft rate). Positions are in the rotor frame of a
counter-clockwise rotor, metres; amplitudes in pressure units × metre (the field of one
source at distance d is α / (4π d)).

Three ways to get a model: `default_source_model()` (physics-derived, shipped as
`sim/data/default_source.npz`, see `tools/derive_default_source.py`), `load_authors_npz()` (the
authors' `input_sound_parameters.npz` layout, not shipped), and
`sim.source_fit.fit_source_model()` (from single-rotor recordings).
"""

from __future__ import annotations

import json
import math
import zipfile
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np
import torch
from rotorloc.sim.constants import HARMONICS

RING_RADII_M = (0.2286, 0.51)
SOURCES_PER_RING = 128


def ring_positions(radii_m=RING_RADII_M, per_ring: int = SOURCES_PER_RING) -> np.ndarray:
    """(len(radii)·per_ring, 2): ring-major, source k of a ring at angle 2πk/per_ring."""
    ang = 2 * np.pi * np.arange(per_ring) / per_ring
    return np.concatenate([np.stack([r * np.cos(ang), r * np.sin(ang)], -1) for r in radii_m])


@dataclass(frozen=True)
class SourceModel:
    harmonics: tuple[float, ...]
    positions_m: np.ndarray  # (S, 2) rotor frame, counter-clockwise rotor
    amplitude: np.ndarray  # (S, H) α ≥ 0
    phase_rad: np.ndarray  # (S, H) ψ
    mirror_axis_rad: float = -math.pi / SOURCES_PER_RING
    name: str = "source model"
    provenance: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        s_count, h_count = self.positions_m.shape[0], len(self.harmonics)
        if self.positions_m.ndim != 2 or self.positions_m.shape[1] != 2:
            raise ValueError(f"{self.name}: positions_m must be (S, 2), got {self.positions_m.shape}")
        for key in ("amplitude", "phase_rad"):
            arr = getattr(self, key)
            if arr.shape != (s_count, h_count):
                raise ValueError(f"{self.name}: {key} must be (S, H) = ({s_count}, {h_count}), got {arr.shape}")
            if not np.isfinite(arr).all():
                raise ValueError(f"{self.name}: {key} has non-finite entries")
        if not np.isfinite(self.positions_m).all():
            raise ValueError(f"{self.name}: positions_m has non-finite entries")
        for h in self.harmonics:
            if not (h > 0 and math.isfinite(h)):
                raise ValueError(f"{self.name}: harmonic {h!r} must be a positive multiple of the blade-pass frequency")

    @property
    def n_sources(self) -> int:
        return self.positions_m.shape[0]

    def complex_amplitude(self, dtype=torch.complex128, device=None) -> torch.Tensor:
        """α e^{iψ}, (S, H)."""
        a = self.amplitude * np.exp(1j * self.phase_rad)
        return torch.as_tensor(a, device=device).to(dtype)

    def mirrored_positions(self) -> np.ndarray:
        """Positions for a clockwise rotor: reflected across the line at `mirror_axis_rad`.

        With the default axis −π/128, ring source k lands at angular index 127 − k — the
        authors' convention ("clockwise rotors use the ring mirrored").
        """
        c, s = math.cos(2 * self.mirror_axis_rad), math.sin(2 * self.mirror_axis_rad)
        refl = np.array([[c, s], [s, -c]])
        return self.positions_m @ refl.T

    def rms_amplitude(self) -> np.ndarray:
        """RMS of α over sources, per harmonic (H,)."""
        return np.sqrt((self.amplitude**2).mean(0))

    def save(self, path: str | Path) -> None:
        np.savez(
            path,
            harmonics=np.asarray(self.harmonics, dtype=np.float64),
            positions_m=self.positions_m,
            amplitude=self.amplitude,
            phase_rad=self.phase_rad,
            mirror_axis_rad=np.float64(self.mirror_axis_rad),
            name=np.str_(self.name),
            provenance=np.str_(json.dumps(self.provenance)),
        )

    @classmethod
    def load(cls, path: str | Path) -> SourceModel:
        """Load a model written by `save` (rotorloc's own layout)."""
        data = _open_npz(path)
        need = ("harmonics", "positions_m", "amplitude", "phase_rad")
        missing = [k for k in need if k not in data]
        if missing:
            if {"coeffs", "phi_0"} <= set(data):
                raise ValueError(f"{path}: this is the authors' layout; use load_authors_npz()")
            raise ValueError(f"{path}: missing arrays {missing}; a rotorloc source model has {list(need)}")
        return cls(
            harmonics=tuple(float(h) for h in data["harmonics"]),
            positions_m=np.asarray(data["positions_m"], dtype=np.float64),
            amplitude=np.asarray(data["amplitude"], dtype=np.float64),
            phase_rad=np.asarray(data["phase_rad"], dtype=np.float64),
            mirror_axis_rad=float(data.get("mirror_axis_rad", -math.pi / SOURCES_PER_RING)),
            name=str(data.get("name", Path(path).stem)),
            provenance=json.loads(str(data["provenance"])) if "provenance" in data else {},
        )


def _open_npz(path: str | Path) -> dict:
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"source model file {path} does not exist")
    try:
        with np.load(path, allow_pickle=False) as f:
            return {k: f[k] for k in f.files}
    except (ValueError, OSError, EOFError, zipfile.BadZipFile) as exc:
        raise ValueError(f"{path}: not a readable .npz file ({exc})") from exc


def load_authors_npz(path: str | Path, rotor_tolerance: float = 1e-9) -> SourceModel:
    """Load the authors' `input_sound_parameters.npz` (REFERENCE.md gives the layout).

    `coeffs` and `phi_0` are (4 harmonics, 1024 = 4 rotors × 256 sources); within a rotor
    block column j is ring ⌊j/128⌋ at angle 2π(j mod 128)/128. The four blocks must agree.
    """
    data = _open_npz(path)
    for key in ("coeffs", "phi_0", "harmonies"):
        if key not in data:
            raise ValueError(
                f"{path}: missing array {key!r}; the authors' file has coeffs, phi_0, harmonies, omega, num_rotors"
            )
    coeffs, phi0 = np.asarray(data["coeffs"], float), np.asarray(data["phi_0"], float)
    harmonies = np.atleast_1d(np.asarray(data["harmonies"], float))
    n_rot = int(np.asarray(data.get("num_rotors", 4)))
    per_rotor = 2 * SOURCES_PER_RING
    want = (len(harmonies), n_rot * per_rotor)
    for key, arr in (("coeffs", coeffs), ("phi_0", phi0)):
        if arr.shape != want:
            raise ValueError(
                f"{path}: {key} has shape {arr.shape}; expected (len(harmonies), num_rotors × 256) = {want}"
            )
        if not np.isfinite(arr).all():
            raise ValueError(f"{path}: {key} has non-finite entries")
    blocks_a = coeffs.reshape(len(harmonies), n_rot, per_rotor)
    blocks_p = phi0.reshape(len(harmonies), n_rot, per_rotor)
    for r in range(1, n_rot):
        if not np.allclose(blocks_a[:, r], blocks_a[:, 0], atol=rotor_tolerance) or not np.allclose(
            np.exp(1j * blocks_p[:, r]), np.exp(1j * blocks_p[:, 0]), atol=rotor_tolerance
        ):
            raise ValueError(f"{path}: rotor block {r} differs from block 0; rotorloc expects identical rotors")
    return SourceModel(
        harmonics=tuple(float(h) for h in harmonies),
        positions_m=ring_positions(),
        amplitude=blocks_a[:, 0].T.copy(),
        phase_rad=blocks_p[:, 0].T.copy(),
        name="authors' fit",
        provenance={"file": str(path), "omega_fB_hz": float(np.asarray(data.get("omega", float("nan"))))},
    )


def default_source_model() -> SourceModel:
    """The shipped physics-derived model (see `tools/derive_default_source.py` for its derivation)."""
    ref = resources.files("rotorloc.sim") / "data" / "default_source.npz"
    with resources.as_file(ref) as p:
        model = SourceModel.load(p)
    if tuple(model.harmonics) != tuple(HARMONICS):
        raise ValueError(f"shipped source model has harmonics {model.harmonics}, expected {HARMONICS}")
    return model
