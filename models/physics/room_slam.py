"""Joint room and position estimation from several windows (the paper's future work, SLAM).

A model-based localizer is biased when the room differs from its model. With K windows
(positions θ_k, known azimuths and phases) the room parameters ρ are shared, so they can be
estimated with the positions by maximum likelihood:

    (θ̂_1…θ̂_K, ρ̂) = argmin Σ_k C_k(θ_k; ρ),   C_k as in `ml_estimator` (rfft bins).

ρ = (area factor s, aspect ratio a, shear angle ψ, wall reflection γ) parametrise the
room about the nominal square's centre c (`sim.room.Room.scaled / aspect / sheared`):

    v' = c + Sh(ψ) · diag(√a, 1/√a) · √s · (v − c),   Sh(ψ) = [[1, tan ψ], [0, 1]],

and the air: κ = c_sound / c_model − 1 (`sound_speed_scale`; at 30 °C +1.7 % over the model's
343 m/s ≈ 20 °C). It is not free by default (`DEFAULT_ESTIMATE`); free, a flight at another
temperature is fitted instead of being misplaced.

Levenberg–Marquardt on the stacked residuals; the position columns of the Jacobian touch
only their own window, the room columns all windows (forward differences, the room rebuilt
per perturbation). Start: the positions of the nominal-room ML fit, ρ nominal.

The fit says whether it converged (a step below the tolerances, a relative decrease of the
cost below `rel_tol`, or a Gauss–Newton step that would gain less than `chi2_tol` of χ²: at
the minimum every damped trial is rejected), and its χ²/dof (the cost over the noise and the
real degrees of freedom): a room the model cannot explain — the speed of sound wrong (with
`sound_speed_scale` not free), a second-order room —
leaves χ²/dof > 1, and the standard errors are scaled by √(χ²/dof) so that they do not stay
as small as a matched model's.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import torch
from rotorloc.models.physics.ml_estimator import MaximumLikelihoodLocalizer, MLConfig
from rotorloc.models.physics.spectral_model import SpectralModel
from rotorloc.sim.room import Room
from rotorloc.sim.scene import Scene

ROOM_PARAMS = ("area_factor", "aspect", "shear_rad", "gamma", "sound_speed_scale")
DEFAULT_ESTIMATE = ("area_factor", "aspect", "shear_rad", "gamma")
SOUND_SPEED_RANGE = 0.1  # |κ| beyond 10 % is not the air (−40 … +50 °C is −8 … +6 %)


@dataclass(frozen=True)
class RoomParams:
    area_factor: float = 1.0
    aspect: float = 1.0
    shear_rad: float = 0.0
    gamma: float = 0.5
    sound_speed_scale: float = 0.0

    def vector(self) -> list[float]:
        return [getattr(self, k) for k in ROOM_PARAMS]

    @classmethod
    def from_vector(cls, v) -> RoomParams:
        return cls(**{k: float(x) for k, x in zip(ROOM_PARAMS, v, strict=True)})


def room_from_params(p: RoomParams, side_m: float = 5.0, max_order: int = 1) -> Room:
    """The nominal square of side `side_m`, scaled, stretched and sheared about its centre."""
    if p.area_factor <= 0 or p.aspect <= 0 or not 0 <= p.gamma <= 1 or abs(p.shear_rad) >= math.pi / 3:
        raise ValueError(f"room parameters out of range: {p} (need s > 0, a > 0, 0 ≤ γ ≤ 1, |ψ| < 60°)")
    c, k = side_m / 2, math.sqrt(p.area_factor)
    sx, sy, t = k * math.sqrt(p.aspect), k / math.sqrt(p.aspect), math.tan(p.shear_rad)
    verts = []
    for vx, vy in ((0.0, 0.0), (side_m, 0.0), (side_m, side_m), (0.0, side_m)):
        x, y = sx * (vx - c), sy * (vy - c)
        verts.append((c + x + t * y, c + y))
    return Room(tuple(verts), (p.gamma,) * 4, max_order, "slam")


def scene_from_params(scene: Scene, p: RoomParams) -> Scene:
    """`scene` in the room of `p` with the speed of sound c·(1 + κ)."""
    if not abs(p.sound_speed_scale) < SOUND_SPEED_RANGE:
        raise ValueError(f"sound_speed_scale = {p.sound_speed_scale}: out of range (|κ| < {SOUND_SPEED_RANGE:g})")
    c = scene.speed_of_sound_m_s * (1.0 + p.sound_speed_scale)
    return dataclasses.replace(scene, room=room_from_params(p), speed_of_sound_m_s=c)


@dataclass(frozen=True)
class SlamConfig:
    estimate: tuple[str, ...] = DEFAULT_ESTIMATE  # which room parameters are free (of `ROOM_PARAMS`)
    fd_rel: dict = field(
        default_factory=lambda: {
            "area_factor": 1e-3,
            "aspect": 1e-3,
            "shear_rad": 1e-3,
            "gamma": 1e-3,
            "sound_speed_scale": 1e-4,
        }
    )
    fd_step_m: float = 1e-3
    max_iterations: int = 15
    rel_tol: float = 1e-7  # converged: an accepted step that lowers the cost by less than this fraction
    chi2_tol: float = 1e-2  # … or a Gauss–Newton step that the linear model says gains less χ² than this
    lambda_init: float = 1e-3
    lambda_factor: float = 4.0
    search_margin_m: float = 0.92
    ml: MLConfig = field(default_factory=MLConfig)


@dataclass
class SlamResult:
    room: RoomParams
    positions_m: torch.Tensor  # (K, 2)
    initial_positions_m: torch.Tensor  # (K, 2) nominal-room ML fit
    cost: float
    iterations: int
    room_std: dict  # standard error of each free room parameter (inverse Fisher × √max(1, χ²/dof))
    converged: bool = False
    accepted_steps: int = 0
    chi2_per_dof: float = math.nan


class RoomSlam:
    def __init__(self, scene: Scene, cfg: SlamConfig = SlamConfig()) -> None:
        self.scene, self.cfg = scene, cfg
        self.free = [ROOM_PARAMS.index(k) for k in cfg.estimate]

    def _model(self, p: RoomParams) -> SpectralModel:
        return SpectralModel(scene_from_params(self.scene, p), self.cfg.ml.spectral)

    def _synth(self, model: SpectralModel, xy, az, mod, fold) -> torch.Tensor:
        poses = torch.cat([xy, az[:, None]], -1)[:, None]  # (K, 1, 3)
        return model.rfft_model(poses, mod, fold)[:, 0]  # (K, M, U)

    def fit(
        self, signals: torch.Tensor, phases: torch.Tensor, azimuth_rad: torch.Tensor, start: RoomParams = RoomParams()
    ) -> SlamResult:
        cfg, k = self.cfg, signals.shape[0]
        init = MaximumLikelihoodLocalizer(scene_from_params(self.scene, start), cfg.ml)
        xy0 = init.fit(signals, phases, azimuth_rad).position_m
        xy = xy0.clone()
        model = self._model(start)
        mod = model.modulation(phases.to(cfg.ml.spectral.dtype))
        fold = model.support(mod.n)
        w = fold[3]
        x, noise_var = model.measure(signals, fold[0])
        rho = torch.tensor(start.vector(), dtype=torch.float64)

        def residual(r: torch.Tensor, pos: torch.Tensor) -> torch.Tensor | None:
            try:
                m = self._model(RoomParams.from_vector(r))
                return x - self._synth(m, pos, azimuth_rad, mod, fold)  # (K, M, U)
            except ValueError:  # the body left the trial room, or ρ out of range
                return None

        res = residual(rho, xy)
        cost = float((w * res.abs() ** 2).sum()) / model.n_grid
        lam, n_free, iterations = cfg.lambda_init, len(self.free), 0
        accepted, converged = 0, False
        a = torch.eye(2 * k + n_free, dtype=torch.float64)
        for _ in range(cfg.max_iterations):
            iterations += 1
            cols = []
            for i in range(2):  # position columns: each touches its own window
                e = torch.zeros_like(xy)
                e[:, i] = cfg.fd_step_m
                r_i = residual(rho, xy + e)
                if r_i is None:
                    r_i, e = residual(rho, xy - e), -e
                d = (res - r_i) / cfg.fd_step_m * torch.sign(e[:, i])[:, None, None]  # ∂S/∂x_i (K, M, U)
                for j in range(k):
                    col = torch.zeros_like(res)
                    col[j] = d[j]
                    cols.append(col)
            for idx in self.free:
                h = cfg.fd_rel[ROOM_PARAMS[idx]]
                rp = rho.clone()
                rp[idx] += h
                r_p = residual(rp, xy)
                cols.append((res - r_p) / h if r_p is not None else torch.zeros_like(res))
            jac = torch.stack(cols, -1).reshape(-1, len(cols))  # (K·M·U, 2K + F)
            wv = w.expand(res.shape).reshape(-1, 1).to(torch.float64)
            jd = jac.to(torch.complex128)
            a = (jd.conj() * wv).T @ jd
            a = a.real / model.n_grid
            g = ((jd.conj() * wv).T @ res.reshape(-1, 1).to(torch.complex128)).real[:, 0] / model.n_grid
            # at the minimum every trial is rejected: what the undamped step would still gain, in χ²
            # (gᵀA⁻¹g over the noise), says whether there is anything left to find
            gain = float(g @ torch.linalg.lstsq(a, g[:, None]).solution[:, 0]) / float(noise_var.mean())
            if gain < cfg.chi2_tol:
                converged = True
                break
            step = torch.linalg.solve(a + lam * torch.diag(torch.diagonal(a)), g)
            new_xy = xy + step[: 2 * k].reshape(2, k).T.to(xy.dtype)
            new_rho = rho.clone()
            new_rho[self.free] += step[2 * k :]
            r_new = residual(new_rho, new_xy)
            c_new = math.inf if r_new is None else float((w * r_new.abs() ** 2).sum()) / model.n_grid
            if c_new < cost:
                decrease = (cost - c_new) / cost
                xy, rho, res, cost, lam = new_xy, new_rho, r_new, c_new, lam / cfg.lambda_factor
                accepted += 1
                tiny = float(step[: 2 * k].abs().max()) < 1e-6 and float(step[2 * k :].abs().max()) < 1e-7
                if tiny or decrease < cfg.rel_tol:
                    converged = True
                    break
            else:
                lam *= cfg.lambda_factor
        # real degrees of freedom: 2 per complex rfft bin, 1 at u = 0 and N/2 (= w_u), per window and mic
        dof = max(float(w.sum()) * res.shape[0] * res.shape[1] - (2 * k + n_free), 1.0)
        chi2 = cost / float(noise_var.mean()) / dof
        cov = float(noise_var.mean()) * max(chi2, 1.0) * torch.linalg.inv(a)
        std = {ROOM_PARAMS[i]: float(cov[2 * k + n, 2 * k + n].sqrt()) for n, i in enumerate(self.free)}
        room = RoomParams.from_vector(rho.tolist())
        return SlamResult(room, xy, xy0, cost, iterations, std, converged, accepted, chi2)
