"""The Cramér–Rao bound with nuisance parameters: what calibration must determine, and whether it can.

The localizer assumes the airframe exactly: microphone gains and phases, the rotors' shaft
phase constants (encoder offsets), the rotor source model, the walls' reflection. Each of
these is a nuisance vector ν next to the position θ = (x, y). With the window's Fisher
information (the same model and noise as `crb`, rfft bins u of the support)

    F = (1/(σ² N)) Σ_{m,u} w_u Re(∂S̄_mu ∂S_muᵀ) over (θ, ν),

a window with ν unknown bounds the position by the Schur complement
(F_θθ − F_θν F_νν⁻¹ F_νθ)⁻¹, and a calibration flight of J windows at unknown positions
θ_1…θ_J sharing one ν bounds ν by the Schur complement of the positions in the joint
information (block-arrow: each window couples only its own θ_j to ν).

The Jacobians are exact where the model is linear in the nuisance:
- microphone m's complex gain g_m = e^{a_m + iφ_m}: ∂S_m/∂a_m = S_m, ∂S_m/∂φ_m = i S_m;
- rotor r's phase constant δ_r (its angle θ_r + δ_r): harmonic h of the rotor's field
  turns by 2hδ_r, ∂P_rmq/∂δ_r = i 2h_q P_rmq;
- the source model's complex scale per ring k and harmonic h, e^{b_kh + iψ_kh}: the part
  of S radiated by ring k at harmonic h (S is linear in the source amplitudes);
- wall w's reflection γ_w (2-D): an image path's gain is Π γ over its walls, so
  ∂S/∂γ_w = Σ_p (count of w in p) S_p / γ_w;
- surface s's energy absorption (3-D: walls, floor W, ceiling W+1) at the octave bands
  `ABSORPTION_BANDS_HZ` (125, 250 Hz): every rotor harmonic lies below 250 Hz, where a
  material's α(f) is the line through those two bands in log₂ f (`sim.materials`), so the two
  determine the surface at every harmonic. Path p's amplitude at f_h is Π_s √(1 − α_s(f_h)),
  α_s(f_h) = (1 − t_h) α_s,125 + t_h α_s,250, t_h = log₂(f_h / 125 Hz):
  ∂S/∂α_s,b = Σ_p (count of s in p) · (−½ / (1 − α_s(f_h))) · ∂α_s(f_h)/∂α_s,b · S_p,h
  (zero where α_s(f_h) is clipped to [0, 1]);
- the speed of sound c (the air's temperature), as the fraction c/c_model − 1: every path's
  delay and wavenumber, the direct path's included.
The position's (x, y; and z in a 3-D room), the microphones' positions (body-frame offsets,
x, y, and z in 3-D; microphone m's signal depends on its own position only, so one shifted
array per axis gives every microphone's column), the room's dimensions (a stretch of the room
by 1 + s_i along axis i about the position frame's origin: the direct path does not move) and
the speed of sound by central differences.

Gauges: scaling every microphone gain by e^ε and every source amplitude by e^{−ε} changes
nothing, nor does turning every microphone phase by ε and every source phase by −ε, nor a
common shaft phase δ against the source phases 2hδ. These directions are unidentifiable by
construction and are fixed by convention: microphone 0 is the gain and phase reference
and rotor 0 the shaft phase reference (`GAUGE`).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import torch
from rotorloc.models.physics.crb import CRBConfig
from rotorloc.models.physics.spectral_model import SpectralModel
from rotorloc.sim.materials import Material
from rotorloc.sim.room import Room
from rotorloc.sim.scene import Scene
from rotorloc.sim.sources import SOURCES_PER_RING

# what `calibrate` fits by default; `ALL_GROUPS` adds the speed of sound (the air's temperature)
GROUPS = (
    "mic_gain",
    "mic_phase",
    "rotor_phase",
    "source",
    "wall_gamma",
    "surface_absorption",
    "mic_position",
    "room_scale",
)
ALL_GROUPS = (*GROUPS, "sound_speed")
MIC_STEP_M = 1e-4  # central-difference step of a microphone's position
ROOM_STEP = 1e-4  # central-difference step of a room stretch (relative)
SOUND_STEP = 1e-4  # central-difference step of the speed of sound (relative)
ABSORPTION_BANDS_HZ = (125.0, 250.0)  # the octave bands that set a surface below 250 Hz (`sim.materials`)
AXES = "xyz"
GAUGE = {"mic_gain": [0], "mic_phase": [0], "rotor_phase": [0]}  # parameters fixed by convention


@dataclass(frozen=True)
class NuisanceJacobian:
    """∂S/∂(θ, ν) of a batch of windows: (B, M, U, D + K), with each column's name; θ the
    position, D = 2 (x, y), or 3 (x, y, z) in a 3-D room."""

    jac: torch.Tensor
    names: list[str]
    weights: torch.Tensor  # w_u (U,)
    power: torch.Tensor  # (B,) mean-square signal (Pa²), the SNR's reference
    n_grid: int
    spectrum: torch.Tensor  # S (B, M, U) at the point the Jacobian was taken
    support: torch.Tensor  # u (U,): the rfft bins of S
    n_pos: int = 2  # D: the position's columns come first

    def information_per_noise(self) -> torch.Tensor:
        """σ² F (B, D+K, D+K)."""
        j = self.jac
        return torch.einsum("bmui,bmuj->bij", (self.weights[:, None] * j).conj(), j).real / self.n_grid

    def fisher(self, snr_db: float) -> torch.Tensor:
        return self.information_per_noise() / (self.power * 10.0 ** (-snr_db / 10.0))[:, None, None]

    def columns(self, groups: tuple[str, ...]) -> list[int]:
        """Indices of the position (0 … D−1) and of the free parameters of `groups` (gauges removed)."""
        keep = list(range(self.n_pos))
        for i, n in enumerate(self.names[self.n_pos :], start=self.n_pos):
            group, idx = n.split("[")[0], n.split("[")[1].rstrip("]").split(",")[0]
            group = "source" if group.startswith("source_") else group
            if group in groups and not (group in GAUGE and int(idx) in GAUGE[group]):
                keep.append(i)
        return keep


def stretched_room(room: Room, scale) -> Room:
    """The room stretched by 1 + scale[i] along axis i about the origin (x, y; z: the ceiling
    over the floor in a 3-D room): its dimensions off by the fractions `scale`."""
    f = 1.0 + np.asarray(scale, dtype=float)
    verts = tuple((float(x * f[0]), float(y * f[1])) for x, y in room.vertices_m)
    kw = {}
    if room.is_3d and len(f) > 2:
        kw["ceiling_m"] = float(room.floor_m + (room.ceiling_m - room.floor_m) * f[2])
    return dataclasses.replace(room, vertices_m=verts, **kw)


def shifted_mics(scene: Scene, offset_m) -> Scene:
    """The scene with microphone m moved by offset_m[m] (M, 2), or (M, 3) with body z, in the body frame."""
    off = np.asarray(offset_m, dtype=float)
    off = off.reshape(len(scene.mics.positions_m), -1)
    pos = tuple(
        (float(x + dx), float(y + dy)) for (x, y), (dx, dy) in zip(scene.mics.positions_m, off[:, :2], strict=True)
    )
    kw = {}
    if off.shape[1] > 2:
        z = np.asarray(scene.mics.z_offsets_m or np.zeros(len(pos))) + off[:, 2]
        kw["z_offsets_m"] = tuple(float(v) for v in z)
    return dataclasses.replace(scene, mics=dataclasses.replace(scene.mics, positions_m=pos, **kw))


def surface_absorption(room: Room) -> np.ndarray:
    """(W+2, 2): each surface's energy absorption at `ABSORPTION_BANDS_HZ` (3-D; 2-D: (0, 2))."""
    if not room.is_3d:
        return np.zeros((0, len(ABSORPTION_BANDS_HZ)))
    return np.stack([m.absorption_at(ABSORPTION_BANDS_HZ) for m in room.surface_materials()])


def absorbed_room(room: Room, absorption) -> Room:
    """The 3-D room with surface s of energy absorption absorption[s] (2,) at `ABSORPTION_BANDS_HZ`."""
    a = np.asarray(absorption, dtype=float)
    mats = [Material(tuple(float(v) for v in row), ABSORPTION_BANDS_HZ, f"surface {i}") for i, row in enumerate(a)]
    w = room.n_walls
    walls = tuple(mats[:w])
    return dataclasses.replace(room, wall_materials=walls, floor_material=mats[w], ceiling_material=mats[w + 1])


def with_sound_speed(scene: Scene, scale: float) -> Scene:
    """The scene with the speed of sound c·(1 + scale)."""
    return dataclasses.replace(scene, speed_of_sound_m_s=scene.speed_of_sound_m_s * (1.0 + float(scale)))


def _absorption_factors(room: Room, freqs_hz) -> np.ndarray:
    """∂ log(√(1 − α_s(f_h)))/∂α_s,b: (S, 2 bands, H); zero where α_s(f_h) is clipped."""
    a = surface_absorption(room)  # (S, 2)
    lo, hi = np.log2(ABSORPTION_BANDS_HZ)
    t = (np.log2(np.asarray(freqs_hz)) - lo) / (hi - lo)  # (H,)
    raw = a[:, :1] + t[None] * (a[:, 1:] - a[:, :1])  # (S, H)
    inside = (raw > 0) & (raw < 1)
    dlog = np.where(inside, -0.5 / np.clip(1 - raw, 1e-12, None), 0.0)
    return np.stack([dlog * (1 - t)[None], dlog * t[None]], 1)


def _with_sources(scene: Scene, mask: np.ndarray) -> Scene:
    src = dataclasses.replace(scene.sources, amplitude=scene.sources.amplitude * mask)
    return dataclasses.replace(scene, sources=src)


def nuisance_jacobian(
    scene: Scene,
    poses: torch.Tensor,
    phases: torch.Tensor,
    groups: tuple[str, ...] = GROUPS,
    cfg: CRBConfig | None = None,
    direct_only: bool = False,
    central: bool = True,
    images: list[int] | None = None,
    positions: bool = True,
) -> NuisanceJacobian:
    """Jacobian of the windows' support spectra at poses (B, 3) — (B, 4) in a 3-D room — with
    phases (R, N) | (B, R, N).

    `direct_only`: the model of the direct path alone (position-free: the position and wall
    columns are zero), what a calibration can fit before it knows where the windows were.
    `central=False`: forward instead of central differences (half the model evaluations, a
    relative error ≈ the step over the wavelength: what a Levenberg–Marquardt step needs).
    `images`: the model of the direct path and these reflected images only (indices of
    `SceneTensors.image_maps`, ≥ 1): a 3-D calibration's first stage takes the floor's and the
    ceiling's (`calibration3d.vertical_images`), which depend on the height alone.
    `positions=False`: the position's columns zero, not evaluated (a caller that differentiates
    the one axis it needs itself)."""
    cfg = cfg or CRBConfig()
    for g in groups:
        if g not in ALL_GROUPS:
            raise ValueError(f"unknown nuisance group {g!r} (known: {', '.join(ALL_GROUPS)})")
    model = SpectralModel(scene, cfg.spectral)
    poses = torch.as_tensor(poses, dtype=cfg.spectral.dtype)
    b = poses.shape[0]
    phases = torch.as_tensor(phases, dtype=cfg.spectral.dtype)
    if phases.dim() == 2:
        phases = phases.expand(b, *phases.shape)
    mod = model.modulation(phases)
    support = model.support(mod.n)
    u, fold, fold_conj, w = support
    n = model.n_grid

    def spectrum(amp: torch.Tensor) -> torch.Tensor:  # P (…, M, Q) → S (…, M, U)
        return amp @ fold + amp.conj() @ fold_conj

    # harmonic number h (blade-pass units) of each bin q = (h, n), h-major as in `amplitudes`
    h_q = torch.repeat_interleave(torch.tensor(scene.sources.harmonics, dtype=poses.dtype), len(mod.n))
    g = poses[:, None, :]
    if direct_only:
        images = []
    reflected = list(range(1, len(model.st.image_maps))) if images is None else list(images)
    rotor_amp = model.rotor_amplitudes(g, mod, images)[:, 0]  # (B, R, M, Q)
    # S as the model evaluates it (`calibration._cost_only` compares its cost to this one's bit for bit)
    s = spectrum(rotor_amp.sum(1))  # (B, M, U)
    # a first-order rectangle (`SpectralModel.separable_images`): an x-wall's image moves with x
    # alone, a y-wall's with y, the direct path with neither, so a position's difference moves only
    # the images of its own walls (each image's spectrum at the pose is evaluated once)
    separable = None if images is not None else model.separable_images()
    per_image: dict[int, torch.Tensor] = {}  # image i's spectrum S_i (B, M, U) at the pose

    def image_spectrum(i: int) -> torch.Tensor:
        if i not in per_image:
            per_image[i] = model.rfft_model(g, mod, support, images=[i], direct=False)[:, 0]
        return per_image[i]

    def difference(evaluate, h: float, base: torch.Tensor) -> torch.Tensor:
        """∂/∂p of evaluate(sign) (the spectrum at p + sign·h); `base` = evaluate(0)."""
        if central:
            return (evaluate(1) - evaluate(-1)) / (2 * h)
        return (evaluate(1) - base) / h

    cols: list[torch.Tensor] = []
    names: list[str] = []
    step = cfg.fd_step_m
    dim = scene.room.dim
    for axis, label in enumerate(AXES[:dim]):
        if direct_only or not positions:
            cols.append(torch.zeros_like(s))
            names.append(label)
            continue
        d = torch.zeros(poses.shape[-1], dtype=poses.dtype)
        d[axis] = step
        if separable is not None and central:  # both steps of the axis' own images in one call
            moved = torch.stack([poses + d, poses - d], 1)  # (B, 2, D)
            both = model.rfft_model(moved, mod, support, images=separable[axis], direct=False)
            cols.append((both[:, 0] - both[:, 1]) / (2 * step))
            names.append(label)
            continue
        moving = None if separable is None else separable[axis]  # None: every path, the direct one too

        def moved_pose(sign: int, d=d, moving=moving) -> torch.Tensor:
            only = images if moving is None else moving
            return model.rfft_model((poses + sign * d)[:, None], mod, support, images=only, direct=moving is None)[:, 0]

        at_pose = s if moving is None else sum((image_spectrum(i) for i in moving), torch.zeros_like(s))
        cols.append(difference(moved_pose, step, at_pose))
        names.append(label)
    n_mic = s.shape[1]
    eye = torch.eye(n_mic, dtype=poses.dtype)
    if "mic_gain" in groups:
        cols += [s * eye[m][:, None] for m in range(n_mic)]
        names += [f"mic_gain[{m}]" for m in range(n_mic)]
    if "mic_phase" in groups:
        cols += [1j * s * eye[m][:, None] for m in range(n_mic)]
        names += [f"mic_phase[{m}]" for m in range(n_mic)]
    if "rotor_phase" in groups:
        turn = 1j * 2 * h_q.to(rotor_amp.real.dtype)
        cols += [spectrum(rotor_amp[:, r] * turn) for r in range(rotor_amp.shape[1])]
        names += [f"rotor_phase[{r}]" for r in range(rotor_amp.shape[1])]
    if "source" in groups:
        n_src, n_h = scene.sources.amplitude.shape
        ring = np.arange(n_src) // SOURCES_PER_RING
        for k in range(int(ring.max()) + 1):
            part = SpectralModel(_with_sources(scene, (ring == k)[:, None] * np.ones((1, n_h))), cfg.spectral)
            amp_k = part.amplitudes(g, part.modulation(phases), images)[:, 0]  # (B, M, Q)
            for hi in range(n_h):
                only = torch.zeros(n_h, len(mod.n), dtype=poses.dtype)
                only[hi] = 1.0
                sk = spectrum(amp_k * only.reshape(-1))
                cols += [sk, 1j * sk]
                names += [f"source_amp[{k},{hi}]", f"source_phase[{k},{hi}]"]
    if "wall_gamma" in groups and not direct_only and not scene.room.is_3d:
        maps = model.st.image_maps
        gammas = scene.room.reflection
        for wall, gamma in enumerate(gammas):
            touching = [i for i in reflected if wall in maps[i].walls]
            if not touching or gamma <= 0:
                continue
            d = torch.zeros_like(s)
            for i in touching:
                d = d + maps[i].walls.count(wall) / gamma * image_spectrum(i)
            cols.append(d)
            names.append(f"wall_gamma[{wall}]")
    if "surface_absorption" in groups and not direct_only and scene.room.is_3d:
        maps = model.st.image_maps
        fac = torch.as_tensor(_absorption_factors(scene.room, scene.harmonic_freqs_hz), dtype=poses.dtype)
        fac_q = torch.repeat_interleave(fac, len(mod.n), dim=-1)  # (S, 2, Q), h-major as `amplitudes`
        per_image = {i: model.amplitudes(g, mod, [i], direct=False)[:, 0] for i in reflected}
        for surf in range(scene.room.n_walls + 2):
            for band, hz in enumerate(ABSORPTION_BANDS_HZ):
                amp = sum(maps[i].walls.count(surf) * p for i, p in per_image.items() if surf in maps[i].walls)
                cols.append(spectrum(amp * fac_q[surf, band]) if torch.is_tensor(amp) else torch.zeros_like(s))
                names.append(f"surface_absorption[{surf},{hz:g}Hz]")
    if "mic_position" in groups:
        per_axis = []
        for axis in range(dim):
            off = np.zeros((n_mic, dim))
            off[:, axis] = MIC_STEP_M

            def moved(sign: int, off=off) -> torch.Tensor:
                return SpectralModel(shifted_mics(scene, sign * off), cfg.spectral).rfft_model(
                    g, mod, support, images=images
                )[:, 0]

            per_axis.append(difference(moved, MIC_STEP_M, s))
        for m in range(n_mic):
            for axis, label in enumerate(AXES[:dim]):
                cols.append(per_axis[axis] * eye[m][:, None])
                names.append(f"mic_position[{m},{label}]")
    if "room_scale" in groups and not direct_only:
        without = None if central else s - model.rfft_model(g, mod, support, images=[])[:, 0]
        for axis in range(dim):
            ds = np.zeros(dim)
            ds[axis] = ROOM_STEP

            def stretched(sign: int, ds=ds) -> torch.Tensor:
                room = stretched_room(scene.room, sign * ds)
                model_s = SpectralModel(dataclasses.replace(scene, room=room), cfg.spectral)
                return model_s.rfft_model(g, mod, support, images=images, direct=False)[:, 0]

            cols.append(difference(stretched, ROOM_STEP, without))
            names.append(f"room_scale[{axis}]")
    if "sound_speed" in groups:

        def air(sign: int) -> torch.Tensor:
            model_c = SpectralModel(with_sound_speed(scene, sign * SOUND_STEP), cfg.spectral)
            return model_c.rfft_model(g, mod, support, images=images)[:, 0]

        cols.append(difference(air, SOUND_STEP, s))
        names.append("sound_speed[0]")
    jac = torch.stack(cols, -1)  # (B, M, U, D+K)
    power = (w * s.abs() ** 2).sum((-2, -1)) / (n * n * n_mic)
    return NuisanceJacobian(jac, names, w, power, n, s, u, dim)


def position_bound_m(fisher: torch.Tensor, keep: list[int], n_pos: int = 2) -> torch.Tensor:
    """√tr of the position block of F⁻¹ over the parameters `keep` (the n_pos position's first), (B,)."""
    f = fisher[..., keep, :][..., :, keep]
    cov = torch.linalg.pinv(f, hermitian=True)
    return torch.sqrt(cov[..., :n_pos, :n_pos].diagonal(dim1=-2, dim2=-1).sum(-1))


def calibration_information(fisher: torch.Tensor, keep: list[int], n_pos: int = 2) -> torch.Tensor:
    """Information on the shared nuisances (K, K) after J windows at unknown positions.

    fisher (J, P, P) per window over (θ_j, ν); each window's own position is eliminated by
    its Schur complement, and the windows' remaining information on ν adds up."""
    f = fisher[:, keep][:, :, keep]
    d = n_pos
    f_tt, f_tn, f_nn = f[:, :d, :d], f[:, :d, d:], f[:, d:, d:]
    return (f_nn - f_tn.transpose(1, 2) @ torch.linalg.solve(f_tt, f_tn)).sum(0)


def hybrid_position_bound_m(
    fisher: torch.Tensor, keep: list[int], prior_info: torch.Tensor, n_pos: int = 2
) -> torch.Tensor:
    """√tr position bound of a window when ν is known only to the calibration's information
    `prior_info` (K, K): F_θθ − F_θν (F_νν + prior)⁻¹ F_νθ."""
    f = fisher[:, keep][:, :, keep]
    d = n_pos
    f_tt, f_tn, f_nn = f[:, :d, :d], f[:, :d, d:], f[:, d:, d:]
    eff = f_tt - f_tn @ torch.linalg.solve(f_nn + prior_info, f_tn.transpose(1, 2))
    cov = torch.linalg.inv(eff)
    return torch.sqrt(cov.diagonal(dim1=-2, dim2=-1).sum(-1))


def identifiability(info: torch.Tensor, names: list[str], rel_tol: float = 1e-10) -> dict:
    """Eigen-analysis of a calibration's information: its rank and the least-determined direction."""
    vals, vecs = torch.linalg.eigh(info)
    top = float(vals[-1])
    weakest = vecs[:, 0].abs()
    order = torch.argsort(weakest, descending=True)[:3]
    return {
        "parameters": len(names),
        "rank": int((vals > rel_tol * top).sum()),
        "condition": float(top / max(float(vals[0]), 1e-300)),
        "weakest_direction": {names[int(i)]: round(float(vecs[int(i), 0]), 3) for i in order},
    }


def std_of(info: torch.Tensor, names: list[str]) -> dict[str, float]:
    """Bound on each nuisance's standard deviation from an information matrix (units: the
    parameter's — log-amplitude (Np), rad, or reflection coefficient)."""
    cov = torch.linalg.inv(info)
    return {n: float(math.sqrt(max(float(cov[i, i]), 0.0))) for i, n in enumerate(names)}
