"""In-situ calibration: the airframe's and the room's nuisances fitted from a short flight.

The localizer's model is exact only for the nominal airframe; a real one differs in every
microphone's complex gain, every rotor's shaft phase constant (encoder offset), the rotors'
radiation, the walls' reflection, the microphones' positions to a few mm and the room's
dimensions to survey precision (`nuisance_bound`: each of these, unknown, costs position
information; all of them are identifiable from a flight with the gauges fixed). The fit:

1. the direct path alone — it rides on the body, so it does not depend on where the drone
   is, and it is ≈ 33 dB above the reflections: Levenberg–Marquardt on the nuisances of the
   body (microphone gains, phases and positions, shaft phases, the source model's complex
   scale per ring and harmonic; the speed of sound where asked) with the reflections left in the residual,
   and, with `CalibrationConfig.clock_offsets`, each window's audio-to-telemetry clock offset
   (`calibration_clock`: stages 1 and 3 carry it like a window's position; without it a loaded
   machine's 40–130 µs land on the encoders, ≈ 1°);
2. each window's position by the maximum-likelihood localizer on the scene calibrated so far;
3. everything jointly — every window's position and every nuisance, the walls' γ (in a
   3-D room: each surface's absorption at 125 and 250 Hz, floor and ceiling included), the
   room's dimensions (and height) included, and the speed of sound where asked
   (`CalibrationConfig`) —
   by Levenberg–Marquardt on the whitened spectrum residual of all windows.

Every stage sees the room's other sources as the localizer does (`room_noise.cleaned`, one
path with `robust_bins`): the residual is whitened by the noise's PSD read off the bins without
rotor signal (a fan's coloured noise), and stage 3 fits the room's tones to its own residual,
subtracts them and refits while their bins change (`_joint`). Each stage's `fit` entry says
whether it converged, or `stalled`: no step lowered the cost while the linearization still
promised a decrease (a derivative that disagrees with the cost, or a parameter at its limit).

In a 3-D room a window's position is (x, y, z) and a microphone's offset (x, y, z), and the
flight controller's height of each window (`heights_m`: barometric) is stage 2's height prior;
`CalibrationConfig.height_stage` replaces stage 1 by `calibration3d.height_stage` (the floor's
and ceiling's images and each window's height fitted too). The calibration flight in a 3-D
room: no hover at the room's mid-height (there the floor's and the ceiling's absorption trade),
best at two heights (1.2 and 1.8 m in the 3 m room), a yaw turn at each spot (`calibration3d`
has the Fisher numbers). What stage 1 leaves in its residual there is mostly the walls' images
(−25 dB at 1.6 m from two walls, −35 dB in the middle of the 5 m room, the floor's and
ceiling's −35 dB: benchmarks/path_levels_3d.py); benchmarks/RESULTS.md "cal3d" says what the
3-D fit achieves so far.

`Calibration.apply` then gives what a localizer needs: the calibrated scene (sources and
walls) and a correction of each window's signals (÷ the microphones' complex gains, in the
frequency domain of the period) and phases (+ the shaft phase constants). Its JSON file is
what `rotorloc calibrate` writes and `rotorloc localize --calibration` reads. The fit's own
uncertainty enters every later window's covariance (`calibration_covariance`: the nuisances'
covariance through the position's sensitivity to them, `Calibration.position_variance_m2`).
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from rotorloc.models.harness import estimate_keywords
from rotorloc.models.physics import calibration_clock as clock
from rotorloc.models.physics.calibration3d import height_stage
from rotorloc.models.physics.calibration_covariance import nuisance_covariance, position_variance_m2
from rotorloc.models.physics.crb import CRBConfig
from rotorloc.models.physics.lm_solver import FitStatus
from rotorloc.models.physics.nuisance_bound import (
    GROUPS,
    NuisanceJacobian,
    absorbed_room,
    nuisance_jacobian,
    shifted_mics,
    stretched_room,
    surface_absorption,
    with_sound_speed,
)
from rotorloc.models.physics.room_noise import RoomNoiseConfig, cleaned
from rotorloc.models.physics.spectral_model import SpectralModel
from rotorloc.sim.scene import Scene
from rotorloc.sim.sources import SOURCES_PER_RING

NP_PER_DB = math.log(10) / 20
# 2: mic_offset_m, room_scale; 3: surface_absorption, sound_speed_scale, mic_offset_m (M, 3) in 3-D,
# position_variance_m2 (an older file reads with the fields it lacks nominal, and v = 0: the fit's
# covariance alone, as then)
VERSION = 3
READABLE = (1, 2, 3)
BODY = ("mic_gain", "mic_phase", "rotor_phase", "source", "mic_position")
GAMMA_RANGE = (0.01, 0.999)  # a fitted wall's amplitude reflection
ABSORPTION_RANGE = (0.0, 0.99)  # a fitted surface's energy absorption per band
ROOM_SCALE_LIMIT = 0.2  # a fitted stretch of the room beyond ±20 % is not a survey error
MIC_OFFSET_LIMIT_M = 0.05  # nor a microphone 5 cm from where the airframe puts it
SOUND_SPEED_LIMIT = 0.1  # nor c 10 % off the model's (343 m/s: −40 … +50 °C is −8 … +6 %)
MAX_DAMPING = 1e8  # Levenberg–Marquardt: a step refused up to this damping (× diag JᵀJ) stalls the fit
# the ML fit's refusal for a residual above the noise (`ml_estimator.refusals` names it so)
RESIDUAL_REFUSAL = FitStatus.RESIDUAL_MISMATCH.name.lower()


class CalibrationError(ValueError):
    """A calibration file that cannot be used; the message names the file and the field."""


@dataclass
class Calibration:
    mic_gain_db: np.ndarray  # (M,) microphone m's gain relative to the model (mic 0: the reference, 0)
    mic_phase_rad: np.ndarray  # (M,)
    rotor_phase_rad: np.ndarray  # (R,) added to the measured shaft phases (rotor 0: the reference, 0)
    source_gain_db: np.ndarray  # (rings, H) the source model's scale per ring and harmonic
    source_phase_rad: np.ndarray  # (rings, H)
    wall_gamma: np.ndarray  # (W,) amplitude reflection per wall (2-D; a 3-D room: (0,))
    mic_offset_m: np.ndarray  # (M, D) microphone m's body-frame (x, y[, z]) position less the airframe's
    room_scale: np.ndarray  # (D,) the room's dimensions' fractional error along x, y (and z in 3-D)
    # (W+2, 2) 3-D: each surface's (walls, floor, ceiling) energy absorption at 125 and 250 Hz
    # (`nuisance_bound.ABSORPTION_BANDS_HZ`: they set it at every rotor harmonic); 2-D: (0, 2)
    surface_absorption: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    sound_speed_scale: np.ndarray = field(default_factory=lambda: np.zeros(1))  # (1,) c / c_model − 1
    scene: str = "reference"
    fit: dict = field(default_factory=dict)  # body, joint: converged, iterations, chi2_per_dof; nuisance_std
    # the calibration's own uncertainty in a later window's position, per coordinate (m²; `calibration_covariance`)
    position_variance_m2: float = 0.0

    @classmethod
    def nominal(cls, scene: Scene, scene_name: str = "reference") -> Calibration:
        n_mic = scene.mics.positions(torch.float64).shape[0]
        rings = -(-scene.sources.amplitude.shape[0] // SOURCES_PER_RING)
        h = len(scene.sources.harmonics)
        d = scene.room.dim
        return cls(
            np.zeros(n_mic),
            np.zeros(n_mic),
            np.zeros(scene.drone.n_rotors),
            np.zeros((rings, h)),
            np.zeros((rings, h)),
            np.asarray(() if scene.room.is_3d else scene.room.reflection, dtype=float),
            np.zeros((n_mic, d)),
            np.zeros(d),
            surface_absorption(scene.room),
            np.zeros(1),
            scene_name,
        )

    # --- the vector the fit moves (gauges out) ----------------------------------------------

    def vector(self, groups: tuple[str, ...]) -> np.ndarray:
        parts = []
        if "mic_gain" in groups:
            parts.append(self.mic_gain_db[1:] * NP_PER_DB)
        if "mic_phase" in groups:
            parts.append(self.mic_phase_rad[1:])
        if "rotor_phase" in groups:
            parts.append(self.rotor_phase_rad[1:])
        if "source" in groups:
            parts.append(np.stack([self.source_gain_db * NP_PER_DB, self.source_phase_rad], -1).reshape(-1))
        if "wall_gamma" in groups:
            parts.append(self.wall_gamma)
        # the order of `nuisance_jacobian`'s columns: the fit's step is read in it
        if "surface_absorption" in groups:
            parts.append(self.surface_absorption.reshape(-1))
        if "mic_position" in groups:
            parts.append(self.mic_offset_m.reshape(-1))
        if "room_scale" in groups:
            parts.append(self.room_scale)
        if "sound_speed" in groups:
            parts.append(self.sound_speed_scale)
        return np.concatenate(parts)

    def moved(self, step: np.ndarray, groups: tuple[str, ...]) -> Calibration:
        c = dataclasses.replace(self, fit=dict(self.fit))
        v = self.vector(groups) + step
        k = 0

        def take(n: int) -> np.ndarray:
            nonlocal k
            k += n
            return v[k - n : k]

        m, r = len(self.mic_gain_db), len(self.rotor_phase_rad)
        if "mic_gain" in groups:
            c.mic_gain_db = np.concatenate([[0.0], take(m - 1) / NP_PER_DB])
        if "mic_phase" in groups:
            c.mic_phase_rad = np.concatenate([[0.0], take(m - 1)])
        if "rotor_phase" in groups:
            c.rotor_phase_rad = np.concatenate([[0.0], take(r - 1)])
        if "source" in groups:
            src = take(self.source_gain_db.size * 2).reshape(*self.source_gain_db.shape, 2)
            c.source_gain_db, c.source_phase_rad = src[..., 0] / NP_PER_DB, src[..., 1]
        if "wall_gamma" in groups:
            # inside (0, 1): a wall that reflects nothing has no derivative to follow back
            c.wall_gamma = np.clip(take(len(self.wall_gamma)), GAMMA_RANGE[0], GAMMA_RANGE[1])
        if "surface_absorption" in groups:
            a = take(self.surface_absorption.size).reshape(self.surface_absorption.shape)
            c.surface_absorption = np.clip(a, *ABSORPTION_RANGE)
        if "mic_position" in groups:
            off = take(self.mic_offset_m.size).reshape(self.mic_offset_m.shape)
            c.mic_offset_m = np.clip(off, -MIC_OFFSET_LIMIT_M, MIC_OFFSET_LIMIT_M)
        if "room_scale" in groups:
            c.room_scale = np.clip(take(len(self.room_scale)), -ROOM_SCALE_LIMIT, ROOM_SCALE_LIMIT)
        if "sound_speed" in groups:
            c.sound_speed_scale = np.clip(take(1), -SOUND_SPEED_LIMIT, SOUND_SPEED_LIMIT)
        return c

    # --- applying it ------------------------------------------------------------------------

    def scene_for(self, base: Scene) -> Scene:
        """The base scene with the calibrated source model, microphone positions, room and air."""
        ring = np.arange(base.sources.amplitude.shape[0]) // SOURCES_PER_RING
        amp = base.sources.amplitude * 10.0 ** (self.source_gain_db[ring] / 20)
        phase = base.sources.phase_rad + self.source_phase_rad[ring]
        src = dataclasses.replace(base.sources, amplitude=amp, phase_rad=phase)
        room = base.room
        if base.room.is_3d:
            if not np.array_equal(self.surface_absorption, surface_absorption(room)):
                room = absorbed_room(room, self.surface_absorption)
        else:
            room = dataclasses.replace(room, reflection=tuple(float(g) for g in self.wall_gamma))
        if np.any(self.room_scale):
            room = stretched_room(room, self.room_scale)
        scene = dataclasses.replace(base, sources=src, room=room)
        if np.any(self.sound_speed_scale):
            scene = with_sound_speed(scene, float(self.sound_speed_scale[0]))
        return shifted_mics(scene, self.mic_offset_m) if np.any(self.mic_offset_m) else scene

    @property
    def speed_of_sound_factor(self) -> float:
        """c / c_model."""
        return 1.0 + float(self.sound_speed_scale[0])

    def mic_gains(self) -> np.ndarray:
        """Complex gain g_m of each microphone (M,)."""
        return 10.0 ** (self.mic_gain_db / 20) * np.exp(1j * self.mic_phase_rad)

    def correct(self, signals: torch.Tensor, phases: torch.Tensor, n_grid: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Signals (…, M, T ≥ N) ÷ the microphones' gains over one period N (periodic, so exact),
        phases (…, R, N) + the shaft phase constants."""
        x = torch.fft.rfft(signals[..., :n_grid].double(), dim=-1)
        g = torch.as_tensor(self.mic_gains(), dtype=torch.complex128)[:, None]
        nyquist = x[..., -1] / g[:, 0].abs()  # a real bin: the amplitude only
        x = x / g
        x[..., -1] = nyquist
        y = torch.fft.irfft(x, n=n_grid, dim=-1)
        if signals.shape[-1] > n_grid:
            y = torch.cat([y, y[..., : signals.shape[-1] - n_grid]], -1)
        out = phases.double() + torch.as_tensor(self.rotor_phase_rad, dtype=torch.float64)[:, None]
        return y.to(signals.dtype), out.to(phases.dtype)

    # --- file -------------------------------------------------------------------------------

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        data = {"format": "rotorloc-calibration", "version": VERSION, "scene": self.scene}
        for f in dataclasses.fields(self):
            if f.name not in ("scene", "fit", "position_variance_m2"):
                data[f.name] = np.asarray(getattr(self, f.name)).tolist()
        data["position_variance_m2"] = float(self.position_variance_m2)
        data["fit"] = self.fit
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(data, indent=1, allow_nan=False) + "\n")
        return path

    @classmethod
    def load(cls, path: str | Path, scene: Scene | None = None) -> Calibration:
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except FileNotFoundError:
            raise CalibrationError(f"calibration {path}: no such file") from None
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise CalibrationError(f"calibration {path}: not JSON ({exc})") from None
        if not isinstance(data, dict) or data.get("format") != "rotorloc-calibration":
            raise CalibrationError(f"calibration {path}: not a rotorloc calibration file")
        version = data.get("version")
        if version not in READABLE:
            raise CalibrationError(
                f"calibration {path}: version {version!r}, readable: {', '.join(map(str, READABLE))}"
            )
        if version == 1:  # before the microphones' positions and the room's dimensions were fitted
            n_mic = len(data.get("mic_gain_db", ()))
            dim = scene.room.dim if scene is not None else 2
            data = {**data, "mic_offset_m": np.zeros((n_mic, dim)).tolist(), "room_scale": [0.0] * dim}
        if version in (1, 2):  # before the 3-D surfaces and the speed of sound were fitted: nominal
            data = {**data, **_upgraded(data, scene)}
        var = 0.0 if version < 3 else data.get("position_variance_m2")
        if isinstance(var, bool) or not isinstance(var, (int, float)) or not (math.isfinite(var) and var >= 0):
            raise CalibrationError(f"calibration {path}: position_variance_m2 must be a finite number ≥ 0, got {var!r}")
        arrays = {}
        for f in dataclasses.fields(cls):
            if f.name in ("scene", "fit", "position_variance_m2"):
                continue
            try:
                a = np.asarray(data[f.name], dtype=float)
                if f.name == "surface_absorption" and a.size == 0:
                    a = a.reshape(0, 2)
            except KeyError:
                raise CalibrationError(f"calibration {path}: {f.name} is missing") from None
            except (TypeError, ValueError):
                raise CalibrationError(f"calibration {path}: {f.name} is not an array of numbers") from None
            if not np.all(np.isfinite(a)):
                raise CalibrationError(f"calibration {path}: {f.name} has non-finite values")
            arrays[f.name] = a
        cal = cls(**arrays, scene=str(data.get("scene", "reference")), fit=dict(data.get("fit", {})))
        cal.position_variance_m2 = float(var)
        if scene is not None:
            want = cls.nominal(scene)
            for name, a in arrays.items():
                if a.shape != getattr(want, name).shape:
                    raise CalibrationError(
                        f"calibration {path}: {name} has shape {a.shape}, the scene needs {getattr(want, name).shape}"
                    )
        if np.any((cal.wall_gamma < 0) | (cal.wall_gamma >= 1)):
            raise CalibrationError(f"calibration {path}: wall_gamma must lie in [0, 1)")
        if cal.mic_offset_m.ndim != 2 or cal.mic_offset_m.shape[-1] not in (2, 3):
            raise CalibrationError(
                f"calibration {path}: mic_offset_m must be one (x, y) per microphone (M, 2), "
                "or one (x, y, z) in a 3-D room (M, 3)"
            )
        if np.any(np.abs(cal.room_scale) > ROOM_SCALE_LIMIT):
            raise CalibrationError(f"calibration {path}: room_scale must lie within ±{ROOM_SCALE_LIMIT:g}")
        a = cal.surface_absorption
        if a.ndim != 2 or a.shape[-1] != 2 or np.any((a < 0) | (a > 1)):
            raise CalibrationError(
                f"calibration {path}: surface_absorption must be (surfaces, 2) energy absorptions in [0, 1]"
            )
        if cal.sound_speed_scale.shape != (1,) or abs(float(cal.sound_speed_scale[0])) > SOUND_SPEED_LIMIT:
            raise CalibrationError(
                f"calibration {path}: sound_speed_scale must be one fraction c/c_model − 1 "
                f"within ±{SOUND_SPEED_LIMIT:g}"
            )
        return cal


def _upgraded(data: dict, scene: Scene | None) -> dict:
    """A version-1/2 file's fields in version 3: the speed of sound nominal; in a 3-D room the
    walls' γ become their flat absorption 1 − γ², floor and ceiling nominal, the microphones'
    offsets (x, y) get z = 0."""
    out = {"sound_speed_scale": [0.0], "surface_absorption": np.zeros((0, 2)).tolist()}
    if scene is None or not scene.room.is_3d:
        return out
    absorption = surface_absorption(scene.room)
    try:
        gamma = np.asarray(data.get("wall_gamma", ()), dtype=float)
        off = np.asarray(data.get("mic_offset_m", ()), dtype=float)
    except (TypeError, ValueError):
        return out  # the field checks name what is wrong
    if gamma.shape == (scene.room.n_walls,):
        absorption[: len(gamma)] = (1.0 - gamma**2)[:, None]
    if off.ndim == 2 and off.shape[-1] == 2:
        out["mic_offset_m"] = np.concatenate([off, np.zeros((len(off), 1))], -1).tolist()
    return out | {"surface_absorption": absorption.tolist(), "wall_gamma": []}


# --- the fit -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class CalibrationConfig:
    body_iterations: int = 15  # stage 1 (direct path)
    joint_iterations: int = 15  # stage 3
    # what stages 1 and 3 fit (of `nuisance_bound.ALL_GROUPS`). The speed of sound is not free by
    # default: with the room's dimensions free it is nearly their common scale (a 2-spot ×
    # 3-azimuth flight: room σ 0.38 % → 0.70 %, c σ 0.68 %, a later window's bound 2.3 → 3.2 cm;
    # benchmarks/RESULTS.md); free it (add "sound_speed" to both) where the air's temperature is
    # unknown and the room surveyed, or the flight long.
    body_groups: tuple[str, ...] = BODY
    joint_groups: tuple[str, ...] = GROUPS
    rel_tol: float = 1e-7  # stop when the cost decreases by less than this fraction
    chi2_tol: float = 1e-2  # … or by less than this much χ² (the cost is χ²: its spread is √(2D))
    lm_lambda: float = 1e-3  # initial Levenberg–Marquardt damping (relative to diag JᵀJ)
    # 3-D rooms with the flight controller's heights: stage 1 with the floor's and ceiling's images
    # and each window's height (`calibration3d`) instead of the direct path alone
    height_stage: bool = False
    crb: CRBConfig = field(default_factory=CRBConfig)
    # the room's tones and coloured noise, as the localizer sees them (`room_noise.cleaned`), and
    # stage 3's rounds of fitting the tones to its residual and refitting (`_joint`)
    noise: RoomNoiseConfig = field(default_factory=RoomNoiseConfig)
    noise_rounds: int = 3
    # each window's audio-to-telemetry clock offset fitted with it in stages 1 and 3
    # (`calibration_clock`: left out, a loaded machine's 40–130 µs land on the encoders, ≈ 1°).
    # Where the source model is not fitted the offsets are absolute, and their median, the
    # capture's own latency, is filed (`fit["capture_delay_us"]`): the live localizer starts its
    # alignment there (`capture_delay_s`). Without that start, the 3-D demo with the encoders right
    # published 0 windows where the old fit (the lateness in the encoders) published 69
    # (benchmarks/RESULTS.md, "clock offsets").
    clock_offsets: bool = True


def _whitened(
    jac: NuisanceJacobian,
    x: torch.Tensor,
    gains: torch.Tensor,
    noise_var: torch.Tensor,
    cols: list[int],
    beta: torch.Tensor | None = None,
    period_s: float | None = None,
):
    """(residual r (D,), Jacobian A (D, P)) real, whitened: cost = ‖r‖², for the model g_m S;
    β (B, U) the room's per-bin weights (`_room`; None: white noise, every bin 1); with the
    period T_p (s) A's column n_pos is each window's clock offset's (`calibration_clock`)."""
    s = gains[None, :, None] * jac.spectrum  # (B, M, U)
    w = jac.weights if beta is None else jac.weights * beta[:, None]
    scale = torch.sqrt(w / (noise_var[:, None, None] * jac.n_grid))  # (B, 1, U)
    r = (x - s) * scale
    a = gains[None, :, None, None] * jac.jac[..., cols] * scale[..., None]  # (B, M, U, P)
    if period_s is not None:  # (B, M, U, P + 1): position, clock offset, nuisances
        a_clock = clock.clock_column(s, jac.support, period_s) * scale
        a = torch.cat([a[..., : jac.n_pos], a_clock[..., None], a[..., jac.n_pos :]], -1)
    return torch.cat([r.real.reshape(-1), r.imag.reshape(-1)]), a


def _measure(scene: Scene, signals: torch.Tensor, phases: torch.Tensor, cfg: CalibrationConfig):
    model = SpectralModel(scene, cfg.crb.spectral)
    mod = model.modulation(phases)
    u = model.support(mod.n)[0]
    return model.measure(signals, u)


def _cost_and_system(base, cal, signals, phases, poses, groups, direct_only, cfg, x, noise_var, beta, delays=None):
    """(cost, r, A, columns) at the windows' clock offsets `delays` (B,) s (None: not fitted, no column)."""
    ph = phases + torch.as_tensor(cal.rotor_phase_rad, dtype=phases.dtype)[:, None]  # gains: on the model side
    # central differences: with forward ones (half the evaluations) the 6-window fit of
    # tests/test_offline_localize.py no longer converged within its 15 iterations
    jac = nuisance_jacobian(cal.scene_for(base), poses, ph, groups, cfg.crb, direct_only)
    cols = jac.columns(groups)
    gains = torch.as_tensor(cal.mic_gains(), dtype=torch.complex128)
    x = clock.advanced(x, jac.support, delays, base.period_s)
    period = None if delays is None else base.period_s
    r, a = _whitened(jac, x, gains, noise_var, cols, beta, period)
    return float(r @ r), r, a, cols


def _model_spectrum(base, cal, phases, poses, direct_only, cfg) -> tuple[torch.Tensor, SpectralModel, object]:
    """(g_m S (B, M, U) of the calibrated scene at poses (B, P), its model, its support)."""
    ph = phases + torch.as_tensor(cal.rotor_phase_rad, dtype=phases.dtype)[:, None]
    model = SpectralModel(cal.scene_for(base), cfg.crb.spectral)
    mod = model.modulation(ph)
    support = model.support(mod.n)
    s = model.rfft_model(poses[:, None], mod, support, images=[] if direct_only else None)[:, 0]
    gains = torch.as_tensor(cal.mic_gains(), dtype=torch.complex128)
    return gains[None, :, None] * s, model, support


def _cost_only(base, cal, phases, poses, direct_only, cfg, x, noise_var, beta=None, delays=None) -> float:
    """The whitened cost of `_cost_and_system` without the Jacobian (a trial step's); β as `_whitened`."""
    s, model, support = _model_spectrum(base, cal, phases, poses, direct_only, cfg)
    x = clock.advanced(x, support.bins, delays, base.period_s)
    w = support.weights if beta is None else support.weights * beta[:, None]
    scale = w / (noise_var[:, None, None] * model.n_grid)
    return float(((x - s).abs() ** 2 * scale).sum())


def _room(base, cal, phases, poses, cfg, x_full, noise_var, delays=None) -> tuple[torch.Tensor, ...]:
    """(X − T on the support (B, M, U), β (B, U), σ̂² (B,)): the room's coloured noise weighted out
    and, at poses (B, P) (None: before a joint fit), its tones fitted to the full model's residual
    and subtracted, and σ̂² read again without them (a tone's leakage into the bins it is read
    from raised it: χ²/dof 0.885 with a −20 dB tone between bins) — the localizer's path
    (`room_noise.cleaned`, `robust_bins`). Not before: a model
    with the walls or the body not yet fitted errs most at the strongest harmonic's bins and
    their sidebands, which a tone's fit takes for a tone's leakage (measured: a "tone" at bin 15.8,
    next to the blade pass's 16, in a room with none, which biased the gains by 15 σ). The model
    is compared in the raw windows' frame: delayed by each window's clock offset (`delays`)."""
    model = SpectralModel(base, cfg.crb.spectral)
    u = model.support(model.modulation(phases).n).bins
    s = None if poses is None else _model_spectrum(base, cal, phases, poses, False, cfg)[0]
    if s is not None:
        s = clock.delayed_model(s, u, delays, base.period_s)
    clean, beta, _, noise_var = cleaned(x_full, s, u, noise_var, cfg.noise, lambda c: model.noise_variance(c, u))
    return clean, beta.double(), noise_var


def _solve(
    base,
    cal,
    signals,
    phases,
    poses,
    groups,
    fit_positions,
    direct_only,
    iterations,
    cfg,
    x,
    noise_var,
    beta,
    delays=None,
):
    """Levenberg–Marquardt on the nuisances `groups`, each window's position where `fit_positions`
    and its clock offset where `delays` (B,) s is given (`calibration_clock`; None: not fitted).
    Returns (calibration, poses, fit status, each window's information (B, d [+ 1] + K, …), delays)."""
    lam = cfg.lm_lambda
    data = (cfg, x, noise_var, beta)
    cost, r, a, _ = _cost_and_system(base, cal, signals, phases, poses, groups, direct_only, *data, delays)
    n_win, d = poses.shape[0], base.room.dim  # a window's position: x, y (and z in 3-D)
    timed = delays is not None
    own = (list(range(d)) if fit_positions else []) + ([d] if timed else [])  # each window's own columns
    first_nu = d + int(timed)
    n_own = len(own) * n_win
    # the columns of the system that move: the first window's clock offset is pinned where the
    # source model's phases take the common one (`calibration_clock.delay_gauge`)
    free = torch.ones(n_own + a.shape[-1] - first_nu, dtype=torch.bool)
    if timed and clock.delay_gauge(groups):
        free[len(own) - 1] = False
    it = 0
    # stale: r, a are those of an earlier point; stalled: no step lowers the cost even at the
    # largest damping — not a minimum it can vouch for (the gradient there is not small)
    converged, stale, stalled = False, False, False
    while it < iterations:
        it += 1
        if stale:
            cost, r, a, _ = _cost_and_system(base, cal, signals, phases, poses, groups, direct_only, *data, delays)
        # (B, M, U, P) → a real (rows, n_own + K) system; each window's own columns touch only its own rows
        rows = torch.cat([a.real.reshape(n_win, -1, a.shape[-1]), a.imag.reshape(n_win, -1, a.shape[-1])], 1)
        d_per = rows.shape[1]
        big = torch.zeros(n_win * d_per, n_own + a.shape[-1] - first_nu, dtype=torch.float64)
        for j in range(n_win):
            big[j * d_per : (j + 1) * d_per, len(own) * j : len(own) * (j + 1)] = rows[j][:, own]
            big[j * d_per : (j + 1) * d_per, n_own:] = rows[j, :, first_nu:]
        # residual in the same (window, re/im, m, u) order as `big`'s rows
        rr = torch.cat([r[: r.numel() // 2].reshape(n_win, -1), r[r.numel() // 2 :].reshape(n_win, -1)], 1).reshape(-1)
        big = big[:, free]
        jtj, jtr = big.T @ big, big.T @ rr
        while True:
            step = torch.zeros(len(free), dtype=torch.float64)
            step[free] = torch.linalg.solve(jtj + lam * torch.diag(torch.diag(jtj).clamp_min(1e-30)), jtr)
            per = step[:n_own].reshape(n_win, len(own))
            trial = cal.moved(step[n_own:].numpy(), groups)
            trial_poses, trial_delays = poses.clone(), None if delays is None else delays + per[:, -1]
            if fit_positions:
                trial_poses[:, :d] += per[:, :d]
            try:
                trial_args = (direct_only, cfg, x, noise_var, beta, trial_delays)
                t_cost = _cost_only(base, trial, phases, trial_poses, *trial_args)
            except ValueError:  # the step put a body outside the room: as good as a worse cost
                t_cost = math.inf
            if t_cost < cost:
                decrease = (cost - t_cost) / cost if cost - t_cost >= cfg.chi2_tol else 0.0
                cal, poses, delays, cost, stale = trial, trial_poses, trial_delays, t_cost, True
                lam = max(lam / 3, 1e-9)
                break
            lam *= 4
            if lam > MAX_DAMPING:
                # at a minimum only if the undamped step promises less than the tolerance: else the
                # linearization disagrees with the cost (a wrong derivative), not converged
                gn = torch.linalg.solve(jtj + 1e-9 * torch.diag(torch.diag(jtj).clamp_min(1e-30)), jtr)
                stalled = float(jtr @ gn) >= cfg.chi2_tol
                decrease = 0.0
                break
        if stalled:
            break
        if decrease < cfg.rel_tol:
            converged = True
            break
    # a bin of weight 0 (a tone's nearest) is no measurement: its 2M residuals are 0
    excised = 2 * x.shape[1] * int((beta == 0).sum())
    dof = r.numel() - excised - int(free.sum())
    info = rows.transpose(1, 2) @ rows  # (B, d [+ 1] + K, …): each window's whitened information, last linearization
    if timed and clock.delay_gauge(groups):  # the pinned offset: known, coupled to nothing
        info[0, d, :], info[0, :, d] = 0.0, 0.0
        info[0, d, d] = 1.0
    fit = {"iterations": it, "converged": converged, "stalled": stalled, "chi2_per_dof": cost / max(dof, 1)}
    return cal, poses, fit, info, delays


def _joint(base, cal, signals, phases, poses, cfg, x_full, noise_var, delays=None):
    """Stage 3 in rounds: fit (the first without tones), fit the room's tones to that fit's residual
    (`_room`), refit from there while the tones' bins change (at most `CalibrationConfig.noise_rounds`
    fits; a room without tones: one); `_solve`'s results, iterations summed over the rounds."""
    x, beta, noise_var = _room(base, cal, phases, None, cfg, x_full, noise_var)
    its = 0
    for k in range(cfg.noise_rounds):
        args = (cfg.joint_groups, True, False, cfg.joint_iterations, cfg, x, noise_var, beta, delays)
        cal, poses, joint, info, delays = _solve(base, cal, signals, phases, poses, *args)
        its += joint["iterations"]
        x_next, beta_next, var_next = _room(base, cal, phases, poses, cfg, x_full, noise_var, delays)
        # the same tones' bins: from the second round on, tones refitted to a residual that barely moved
        if torch.equal(beta_next == 0, beta == 0) and (k > 0 or torch.equal(x_next, x)):
            break
        x, beta, noise_var = x_next, beta_next, var_next
    return cal, poses, joint | {"iterations": its}, info, delays


def calibrate(
    base: Scene,
    signals: torch.Tensor,
    phases: torch.Tensor,
    azimuths_rad: torch.Tensor,
    localizer: object,
    scene_name: str = "reference",
    cfg: CalibrationConfig = CalibrationConfig(),
    heights_m: torch.Tensor | None = None,
) -> tuple[Calibration, torch.Tensor]:
    """Fit the nuisances from calibration windows (B, M, T), phases (B, R, N), azimuths (B,);
    `localizer(scene) → estimator` builds the position fit of stage 2 (an estimator with
    `estimate(signals, phases, azimuths)`, and `height_prior_m=` in a 3-D room). Returns the
    calibration and the windows' positions (B, 2), or (B, 3) in a 3-D room.

    `heights_m` (B,), 3-D rooms: the flight controller's height of each window (barometric, a
    bias of ≈ 0.2 m: `sim.mock_fc.baro`), stage 2's height prior; `CalibrationConfig.height_stage`
    makes it the start and prior of a first stage with the floor's and ceiling's images
    (`calibration3d`). A 3-D flight hovers at two heights, neither the room's middle (`calibration3d`)."""
    signals, phases = signals.double(), phases.double()
    az = torch.as_tensor(azimuths_rad, dtype=torch.float64)
    d = base.room.dim
    prior = None if d < 3 or heights_m is None else torch.as_tensor(heights_m, dtype=torch.float64).reshape(-1)
    if prior is not None and (len(prior) != len(az) or not bool(torch.isfinite(prior).all())):
        raise ValueError(f"calibrate: heights_m must be {len(az)} finite heights (one a window), got {len(prior)}")
    cal = Calibration.nominal(base, scene_name)
    _, noise_var = _measure(base, signals, phases, cfg)
    x_full = torch.fft.rfft(signals[..., : base.period_samples], dim=-1)
    # stage 1's poses: the direct path does not depend on them (a level body), only their yaw
    poses = torch.cat([torch.zeros(len(az), d, dtype=torch.float64), az[:, None]], -1)
    x, beta, _ = _room(base, cal, phases, None, cfg, x_full, noise_var)
    # each window's clock offset (`calibration_clock`), fitted in stages 1 and 3, and the windows
    # stage 2 places advanced by stage 1's
    delays = torch.zeros(len(az), dtype=torch.float64) if cfg.clock_offsets else None
    if prior is not None and cfg.height_stage:
        cal, prior, body = height_stage(base, cal, phases, az, prior, x, noise_var, cfg)
    else:
        body_args = (cfg.body_groups, False, True, cfg.body_iterations, cfg, x, noise_var, beta, delays)
        cal, _, body, _, delays = _solve(base, cal, signals, phases, poses, *body_args)
    sig, ph = cal.correct(signals, phases, base.period_samples)
    if delays is not None:
        sig = clock.advanced_signals(sig, delays, base.period_samples, base.period_s)
    kw = {} if prior is None else {"height_prior_m": prior.float()}
    est = localizer(cal.scene_for(base)).estimate(sig.float(), ph.float(), az.float(), **kw)
    poses = torch.cat([torch.as_tensor(est.position_m, dtype=torch.float64), az[:, None]], -1)
    # The joint fit starts from the windows the localizer placed: accepted, or refused only because
    # the residual is larger than the noise (what the walls and the body's reflections not yet
    # fitted leave: the joint fit is there to remove it). A fit that failed otherwise has no start.
    st = base.tensors(torch.float64)
    body_m = float(max(st.mics_body.norm(dim=-1).max(), st.src_body.norm(dim=-1).max()))
    why = est.why or ("",) * len(poses)
    placed = [bool(ok) or w.startswith(RESIDUAL_REFUSAL) for ok, w in zip(np.asarray(est.ok), why, strict=True)]
    used = torch.as_tensor(placed) & torch.isfinite(poses).all(-1)
    used &= base.room.contains(poses[:, :d].nan_to_num(), margin_m=body_m, vertical_margin_m=0.0)
    if int(used.sum()) < 2:
        raise ValueError(
            f"calibration: the localizer accepted {int(used.sum())} of {len(used)} windows after the "
            "direct-path fit; a joint fit needs at least 2 (fly the calibration at more spots and azimuths)"
        )
    flight = (signals[used], phases[used], poses[used], cfg, x_full[used], noise_var[used])
    cal, fitted, joint, info, delays = _joint(base, cal, *flight, None if delays is None else delays[used])
    poses[used] = fitted
    # the window's own parameters (its position and clock offset) eliminated; a later window's
    # position sensitivity to the nuisances with its offset known (the localizer measures it)
    nu_cov = nuisance_covariance(info, joint["chi2_per_dof"], d + int(delays is not None))
    keep = [i for i in range(info.shape[-1]) if delays is None or i != d]
    cal.position_variance_m2 = position_variance_m2(info[:, keep][:, :, keep], nu_cov, d)
    cal.fit = {
        "body": body,
        "joint": joint,
        "windows": int(signals.shape[0]),
        "joint_windows": int(used.sum()),
        "speed_of_sound_m_s": base.speed_of_sound_m_s * cal.speed_of_sound_factor,
        # in the order of `vector(cfg.joint_groups)`
        "nuisance_std": np.sqrt(np.clip(np.diag(nu_cov.numpy()), 0, None)).tolist(),
    }
    if delays is not None:  # the joint fit's windows' audio-to-telemetry offsets (µs)
        cal.fit["clock_offsets_us"] = [round(float(v) * 1e6, 2) for v in delays]
        if not clock.delay_gauge(cfg.joint_groups):  # absolute offsets: the capture's own latency
            cal.fit["capture_delay_us"] = round(float(delays.median()) * 1e6, 2)
    return cal, poses[:, :d]


def capture_delay_s(path: str | Path | None) -> float:
    """The audio capture's latency behind the telemetry (s) a calibration file measured on its
    flight (`fit["capture_delay_us"]`, with `CalibrationConfig.clock_offsets`); 0 without one."""
    if path is None:
        return 0.0
    v = Calibration.load(path).fit.get("capture_delay_us", 0.0)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise CalibrationError(f"calibration {path}: fit.capture_delay_us must be a number, got {v!r}")
    return float(v) * 1e-6


class CalibratedEstimator:
    """An estimator of the calibrated scene that corrects each window before it sees it
    (the same `estimate`, and `fit` where the inner estimator tracks); its covariance is the
    inner one's + the calibration's own uncertainty (`Calibration.position_variance_m2` I)."""

    def __init__(self, factory: object, base: Scene, cal: Calibration) -> None:
        self.cal, self.n_grid = cal, base.period_samples
        self.scene = cal.scene_for(base)
        self.inner = factory(self.scene)
        self.name = f"{getattr(self.inner, 'name', 'estimator')}+calibration"
        self._tensors: dict[torch.dtype, object] = {}  # the calibrated scene's, by dtype (`model_window`)
        if hasattr(self.inner, "fit"):
            self.fit = self._fit

    def estimate(
        self,
        signals: torch.Tensor,
        phases: torch.Tensor,
        azimuth_rad: torch.Tensor,
        height_prior_m: torch.Tensor | None = None,
        height_prior_std_m: torch.Tensor | float | None = None,
    ):
        """The inner estimate of the corrected window; the flight controller's height prior goes
        to an inner estimator that takes one (in a 3-D room the search needs it: without it the
        calibrated search fell into the floor/ceiling twin, 0.5 m off the barometer)."""
        s, p = self.cal.correct(signals, phases, self.n_grid)
        given = {"height_prior_m": height_prior_m, "height_prior_std_m": height_prior_std_m}
        kw = {k: v for k, v in given.items() if v is not None and k in estimate_keywords(self.inner)}
        est = self.inner.estimate(s, p, azimuth_rad, **kw)
        return est._replace(covariance_m2=self._widened(est.covariance_m2))

    def model_window(self, signals: np.ndarray, phases: np.ndarray, dtype: torch.dtype):
        """(the calibrated scene's tensors in `dtype`, the window (M, T) and phases (R, N) corrected):
        one window as this estimator's model has it, for a measurement made against that model
        (the companion's audio alignment: the raw window against the nominal model put the
        encoders' offsets into its δ̂ — the 3-D airframe, calibrated to 0.14°, flew 34 cm off)."""
        if dtype not in self._tensors:
            self._tensors[dtype] = self.scene.tensors(dtype)
        s, p = self.cal.correct(torch.as_tensor(signals)[None], torch.as_tensor(phases)[None], self.n_grid)
        return self._tensors[dtype], s[0].numpy(), p[0].numpy()

    def _fit(self, signals: torch.Tensor, phases: torch.Tensor, azimuth_rad: torch.Tensor, initial_m=None):
        s, p = self.cal.correct(signals, phases, self.n_grid)
        r = self.inner.fit(s, p, azimuth_rad, initial_m=initial_m)
        return dataclasses.replace(r, covariance_m2=self._widened(r.covariance_m2))

    def _widened(self, cov: torch.Tensor | None) -> torch.Tensor | None:
        """Σ + v I over the position's coordinates (x, y, and z in a 3-D room, where v is their mean
        per coordinate: `calibrate`): the calibration's uncertainty (m²)."""
        if cov is None or not self.cal.position_variance_m2:
            return cov
        eye = torch.zeros(cov.shape[-1], cov.shape[-1], dtype=cov.dtype, device=cov.device)
        d = min(self.scene.room.dim, cov.shape[-1])
        eye[range(d), range(d)] = 1.0
        return cov + self.cal.position_variance_m2 * eye
