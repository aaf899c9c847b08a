"""An independent oracle for the forward model: the paper's direct sum in plain NumPy.

Nothing here imports `rotorloc`: the oracle reads only the data the product ships (the
setup TOML and the source-model .npz) and the reference numbers of REFERENCE.md, and
writes the physics from the paper's equations (seed/000, eq. 1–2, §III, §VI):

    a_s(t)  = Σ_h α_sh cos(2h θ_r(t) + ψ_sh),      θ_r(t) = Ω t + φ_r(t)       (eq. 1)
    p_m(t)  = Σ_{r, image, s} γ^order a_s(t − d/c) / (4π d)                    (eq. 2, §III-C)

with d the distance from source s of rotor r (or its image) to microphone m. The images are
those of a rectangular room [0, W] × [0, H] by the Allen–Berkley index formula (image index
i along x sits at i W + x for even i and (i + 1) W − x for odd i, order |i| + |j|), not by
composing wall reflections as `sim.room` does. Clockwise rotors use the counter-clockwise
ring with its angular order reversed (REFERENCE.md: "source k emits column 127 − k"), not a
reflection matrix. The pose (x, y, α) rotates the whole body about its centre.

`signals` evaluates the sum sample by sample (every source at its own retarded time, the
rotor phase an analytic function of time); `steady_signals` is its closed form for φ = 0
(each harmonic's complex amplitude Σ g α e^{iψ} e^{−i 2hΩ d/c}), checked against `signals`.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
SETUP_TOML = REPO / "sim" / "data" / "setups" / "reference.toml"
SOURCE_NPZ = REPO / "sim" / "data" / "default_source.npz"

# REFERENCE.md "Physical constants and the reference drone"
SHAFT_RATE_REV_S = 23.4666844
SAMPLES_PER_REV = 128
PERIOD_REVS = 8
WINDOW_SAMPLES = 1025
SOURCES_PER_RING = 128

PhaseFn = Callable[[int, np.ndarray], np.ndarray]  # (rotor, times s) → φ_r (rad)


@dataclass(frozen=True)
class OracleSetup:
    """Everything the direct sum needs, in SI units."""

    speed_of_sound_m_s: float
    shaft_rate_rad_s: float
    rotor_centres_m: np.ndarray  # (R, 2) body frame
    spin: np.ndarray  # (R,) +1 counter-clockwise, −1 clockwise
    mics_m: np.ndarray  # (M, 2) body frame
    room_m: tuple[float, float]  # (W, H): the room is [0, W] × [0, H]
    gamma: float  # amplitude reflection per wall
    max_order: int
    harmonics: np.ndarray  # (H,) multiples of the blade-pass frequency
    source_offsets_m: np.ndarray  # (S, 2) rotor frame, counter-clockwise ring layout
    amplitude: np.ndarray  # (S, H) α
    phase_rad: np.ndarray  # (S, H) ψ

    @property
    def model_rate_hz(self) -> float:
        return SAMPLES_PER_REV * self.shaft_rate_rad_s / (2 * math.pi)

    @property
    def period_s(self) -> float:
        return PERIOD_REVS * 2 * math.pi / self.shaft_rate_rad_s

    def with_room(self, **changes) -> OracleSetup:
        return replace(self, **changes)


def load_setup(toml_path: Path = SETUP_TOML, npz_path: Path = SOURCE_NPZ) -> OracleSetup:
    """The reference setup as the shipped TOML and source model describe it."""
    cfg = tomllib.loads(toml_path.read_text())
    n_mic, radius = int(cfg["mics"]["count"]), float(cfg["mics"]["radius_m"])
    ang = math.radians(float(cfg["mics"].get("offset_deg", 0.0))) + 2 * np.pi * np.arange(n_mic) / n_mic
    room = cfg["room"]
    if room["kind"] != "rectangle":
        raise ValueError(f"the oracle knows rectangular rooms only, not {room['kind']!r}")
    with np.load(npz_path) as src:
        offsets, amp, psi, harm = src["positions_m"], src["amplitude"], src["phase_rad"], src["harmonics"]
    return OracleSetup(
        speed_of_sound_m_s=float(cfg["medium"]["speed_of_sound_m_s"]),
        shaft_rate_rad_s=2 * math.pi * SHAFT_RATE_REV_S,
        rotor_centres_m=np.asarray(cfg["drone"]["rotor_centres_m"], dtype=float),
        spin=np.asarray(cfg["drone"]["spin"], dtype=int),
        mics_m=radius * np.stack([np.cos(ang), np.sin(ang)], -1),
        room_m=(float(room["width_m"]), float(room["height_m"])),
        gamma=float(room["gamma"]),
        max_order=int(room["max_order"]),
        harmonics=np.asarray(harm, dtype=float),
        source_offsets_m=np.asarray(offsets, dtype=float),
        amplitude=np.asarray(amp, dtype=float),
        phase_rad=np.asarray(psi, dtype=float),
    )


def rotor_sources(setup: OracleSetup, rotor: int) -> tuple[np.ndarray, np.ndarray]:
    """(offsets (S, 2), complex α e^{iψ} (S, H)) of one rotor: clockwise ones reverse each ring."""
    coef = setup.amplitude * np.exp(1j * setup.phase_rad)
    if setup.spin[rotor] > 0:
        return setup.source_offsets_m, coef
    n_rings = len(coef) // SOURCES_PER_RING
    k = np.arange(SOURCES_PER_RING)
    order = np.concatenate([ring * SOURCES_PER_RING + (SOURCES_PER_RING - 1 - k) for ring in range(n_rings)])
    return setup.source_offsets_m, coef[order]


def check_ring_layout(setup: OracleSetup) -> None:
    """The index reversal above is the mirror only for the ring layout: refuse anything else."""
    off = setup.source_offsets_m
    ang = np.arctan2(off[:, 1], off[:, 0]).reshape(-1, SOURCES_PER_RING)
    want = 2 * np.pi * np.arange(SOURCES_PER_RING) / SOURCES_PER_RING
    if not np.allclose(np.exp(1j * ang), np.exp(1j * want), atol=1e-9):
        raise ValueError("source offsets are not rings of 128 equally spaced points starting at angle 0")


def image_points(setup: OracleSetup, point: np.ndarray) -> list[tuple[np.ndarray, float]]:
    """Images of a point (…, 2) in the shoebox up to max_order: [(positions (…, 2), gain γ^order)]."""
    w, h = setup.room_m

    def axis(i: int, v: np.ndarray, size: float) -> np.ndarray:
        return i * size + v if i % 2 == 0 else (i + 1) * size - v

    out = []
    n = setup.max_order
    for i in range(-n, n + 1):
        for j in range(-(n - abs(i)), n - abs(i) + 1):
            pos = np.stack([axis(i, point[..., 0], w), axis(j, point[..., 1], h)], -1)
            out.append((pos, setup.gamma ** (abs(i) + abs(j))))
    return out


def _rot(alpha: np.ndarray | float) -> np.ndarray:
    """Counter-clockwise rotation matrices (…, 2, 2)."""
    c, s = np.cos(alpha), np.sin(alpha)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def world_geometry(setup: OracleSetup, pose: np.ndarray) -> tuple[list[np.ndarray], np.ndarray]:
    """Per rotor the world positions of its sources (…, S, 2), and the microphones (…, M, 2),
    for poses (…, 3)."""
    pose = np.asarray(pose, dtype=float)
    rot, xy = _rot(pose[..., 2]), pose[..., None, :2]

    def place(body: np.ndarray) -> np.ndarray:
        return np.einsum("...ij,pj->...pi", rot, body) + xy

    srcs = [place(setup.rotor_centres_m[r] + setup.source_offsets_m) for r in range(len(setup.spin))]
    return srcs, place(setup.mics_m)


def path_terms(setup: OracleSetup, pose: np.ndarray):
    """Yield (rotor, distances (…, M, S), gains (…, M, S), coefficients (S, H)) for every image path."""
    check_ring_layout(setup)
    srcs, mics = world_geometry(setup, pose)
    for r, src in enumerate(srcs):
        _, coef = rotor_sources(setup, r)
        for img, gain in image_points(setup, src):
            d = np.linalg.norm(mics[..., :, None, :] - img[..., None, :, :], axis=-1)  # (…, M, S)
            yield r, d, gain / (4 * math.pi * d), coef


def signals(
    setup: OracleSetup,
    pose: np.ndarray,
    phase_fn: PhaseFn | None = None,
    n_samples: int = WINDOW_SAMPLES,
    t0_s: float = 0.0,
) -> np.ndarray:
    """(M, n_samples) at the model rate: the direct sum, every source at its retarded time."""
    t = t0_s + np.arange(n_samples) / setup.model_rate_hz
    out = np.zeros((len(setup.mics_m), n_samples))
    omega, c = setup.shaft_rate_rad_s, setup.speed_of_sound_m_s
    for r, d, g, coef in path_terms(setup, pose):
        for m in range(d.shape[0]):
            te = t[None, :] - d[m][:, None] / c  # (S, T) emission times
            theta = omega * te + (0.0 if phase_fn is None else phase_fn(r, te))
            for k, h in enumerate(setup.harmonics):
                out[m] += (g[m] * np.abs(coef[:, k])) @ np.cos(2 * h * theta + np.angle(coef[:, k])[:, None])
    return out


def steady_amplitudes(setup: OracleSetup, pose: np.ndarray) -> np.ndarray:
    """φ = 0: complex amplitude A_mh with p_m(t) = Re Σ_h A_mh exp(i 2hΩ t), (…, M, H) for poses (…, 3)."""
    w = 2 * setup.harmonics * setup.shaft_rate_rad_s
    amp = 0
    for _, d, g, coef in path_terms(setup, pose):
        amp = amp + np.einsum(
            "...ms,sh,...msh->...mh", g, coef, np.exp(-1j * w * d[..., None] / setup.speed_of_sound_m_s)
        )
    return amp


def steady_signals(
    setup: OracleSetup, pose: np.ndarray, n_samples: int = WINDOW_SAMPLES, t0_s: float = 0.0
) -> np.ndarray:
    """(…, M, n_samples) for poses (…, 3): `signals` with φ = 0 in closed form."""
    t = t0_s + np.arange(n_samples) / setup.model_rate_hz
    w = 2 * setup.harmonics * setup.shaft_rate_rad_s
    return (steady_amplitudes(setup, pose) @ np.exp(1j * w[:, None] * t[None, :])).real


def sine_phases(
    setup: OracleSetup, peaks_rad: np.ndarray, cycles: np.ndarray, offsets_rad: np.ndarray | None = None
) -> PhaseFn:
    """φ_r(t) = peak_r sin(2π cycles_r t / T_p) + offset_r: paper §VI with one basis term per rotor."""
    offsets = np.zeros(len(peaks_rad)) if offsets_rad is None else offsets_rad

    def phi(r: int, t: np.ndarray) -> np.ndarray:
        return peaks_rad[r] * np.sin(2 * np.pi * cycles[r] * t / setup.period_s) + offsets[r]

    return phi


def grid_samples(setup: OracleSetup, phase_fn: PhaseFn, n_rotors: int) -> np.ndarray:
    """φ on the period grid t_n = n T_p / N, N = 128 × 8 (R, N): what the product takes as its phases."""
    n = SAMPLES_PER_REV * PERIOD_REVS
    t = np.arange(n) * setup.period_s / n
    return np.stack([phase_fn(r, t) for r in range(n_rotors)])


def sensor_noise(clean: np.ndarray, snr_db: float, rng: np.random.Generator) -> np.ndarray:
    """White Gaussian noise with σ² = mean(clean²) 10^(−SNR/10) over the window (REFERENCE's sensor SNR)."""
    sigma = math.sqrt(float(np.mean(clean**2)) * 10 ** (-snr_db / 10))
    return sigma * rng.standard_normal(clean.shape)


def fisher_fd(
    setup: OracleSetup,
    pose: np.ndarray,
    snr_db: float,
    phase_fn: PhaseFn | None = None,
    n_samples: int = SAMPLES_PER_REV * PERIOD_REVS,
    step_m: float = 1e-5,
) -> tuple[np.ndarray, np.ndarray]:
    """(F (…, 2, 2) in 1/m², σ² (…)) of the position over `n_samples` (default one period) at
    `snr_db` for poses (…, 3) (one pose when modulated): F = Σ ∂s ∂sᵀ / σ² over microphones and
    samples, central differences of the oracle's signal, σ² = mean(s²) 10^(−SNR/10)."""

    def sig(p: np.ndarray) -> np.ndarray:
        if phase_fn is None:
            out = steady_signals(setup, p, n_samples)
        else:
            out = signals(setup, p, phase_fn, n_samples)
        return out.reshape(*out.shape[:-2], -1)  # (…, M T)

    pose = np.asarray(pose, dtype=float)
    jac = np.stack([(sig(pose + step_m * e) - sig(pose - step_m * e)) / (2 * step_m) for e in np.eye(3)[:2]], -1)
    noise_var = np.mean(sig(pose) ** 2, axis=-1) * 10 ** (-snr_db / 10)
    return np.einsum("...ki,...kj->...ij", jac, jac) / noise_var[..., None, None], noise_var
