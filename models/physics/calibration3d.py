"""The 3-D calibration's first stage: the body with the floor's and the ceiling's images, at each window's height.

In the plane the direct path is ≈ 33 dB above the walls' reflections, so a calibration's first
stage can fit the body's nuisances from it alone (`calibration`, stage 1). In the 3-D room a
direct-path-only stage leaves more in its residual (measured, χ²/dof 6.3–6.5, not converged;
benchmarks/RESULTS.md, calib3d and cal3d): the floor's and ceiling's images together are
−35 dB against the direct path, the walls' images of order 1 and 2 −25 dB at 1.6 m from two
walls and −35 dB in the middle of the 5 m room (`benchmarks/path_levels_3d.py`). Every path
that reflects only off the floor and the ceiling depends on the window's height z alone (a
level body: the images move with x, y as the drone does), so this stage fits, by
Levenberg–Marquardt on the whitened spectrum residual of every window,

- the body's nuisances (`CalibrationConfig.body_groups`: microphone gains, phases and positions
  in x, y, z, shaft phases, the source model),
- the floor's and the ceiling's energy absorption at 125 and 250 Hz, the room's height,
- each window's height z, from the flight controller's (barometric: biased by ≈ 0.2 m, a few cm
  of noise; `sim.mock_fc.baro`) as the start and a prior of `HEIGHT_PRIOR_STD_M`,

with the model of the direct path and the images off the floor and ceiling alone
(`vertical_images`: floor, ceiling, and to order 2 floor-ceiling and ceiling-floor; 5 paths of
the box's 25, so the stage is cheap), the walls' images left in the residual. Where the walls'
images are weak this finds the body and each window's height within its bound
(`tests/test_calibration_height_stage.py`); with every tolerance drawn and the spots 1.6 m from
two walls it does not converge (the microphones' offsets absorb the walls' images): it is
`CalibrationConfig.height_stage`, off by default.

What a 3-D calibration flight must contain (Fisher information, `rotorloc eval nuisance --scene
room3d-5x5x3 --azimuths 2 --heights …`; benchmarks/RESULTS.md, cal3d): no hover at the room's
mid-height, where the floor's and the ceiling's images are equally long and their absorption
trades (at 1.5 m in the 3 m room: σ 0.26–0.64); at 1.2 m σ 0.09–0.41, at 1.2 and 1.8 m
0.08–0.33 (the floor's 250 Hz band the least determined: the rotor harmonics lie below it).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import torch
from rotorloc.models.physics.nuisance_bound import ROOM_STEP, nuisance_jacobian, stretched_room
from rotorloc.models.physics.spectral_model import SpectralModel
from rotorloc.sim.scene import Scene

# the flight controller's height as a prior: its barometric bias (≈ 0.2 m) and wander, with room
HEIGHT_PRIOR_STD_M = 0.3
HEIGHT_SCAN_M = 0.3  # each window's start: the best height within ± this of the prior …
HEIGHT_SCAN_STEP_M = 0.05  # … on this grid (the floor's image repeats the cost every ≈ 0.3 m)
ROOM_HEIGHT_AXIS = 2  # `Calibration.room_scale`'s z


def vertical_images(scene: Scene) -> list[int]:
    """The reflected images (indices of `SceneTensors.image_maps`, ≥ 1) off the floor and the ceiling only."""
    st = scene.tensors(torch.float64)
    floor_ceiling = {scene.room.n_walls, scene.room.n_walls + 1}
    return [i for i, m in enumerate(st.image_maps) if i and set(m.walls) <= floor_ceiling]


def stage_columns(names: list[str], n_walls: int) -> np.ndarray:
    """Which of the nuisance columns `names` this stage moves: not the walls' absorption, not the room's plan."""
    keep = []
    for n in names:
        group, idx = n.split("[")[0], n.split("[")[1].rstrip("]").split(",")
        if group == "surface_absorption":
            keep.append(int(idx[0]) >= n_walls)
        elif group == "room_scale":
            keep.append(int(idx[0]) == ROOM_HEIGHT_AXIS)
        else:
            keep.append(True)
    return np.asarray(keep, dtype=bool)


def _height_columns(scene: Scene, poses: torch.Tensor, phases: torch.Tensor, images: list[int], cfg):
    """∂S/∂z of each window (B, M, U) and ∂S/∂(room height scale), central differences over `images`."""
    model = SpectralModel(scene, cfg.crb.spectral)
    mod = model.modulation(phases)
    support = model.support(mod.n)
    h = cfg.crb.fd_step_m
    dz = torch.zeros(poses.shape[-1], dtype=poses.dtype)
    dz[2] = h
    up, down = (model.rfft_model((poses + sign * dz)[:, None], mod, support, images=images)[:, 0] for sign in (1, -1))
    ds = np.zeros(scene.room.dim)
    ds[ROOM_HEIGHT_AXIS] = ROOM_STEP
    stretched = []
    for sign in (1, -1):
        room = stretched_room(scene.room, sign * ds)
        model_s = SpectralModel(dataclasses.replace(scene, room=room), cfg.crb.spectral)
        stretched.append(model_s.rfft_model(poses[:, None], mod, support, images=images, direct=False)[:, 0])
    return (up - down) / (2 * h), (stretched[0] - stretched[1]) / (2 * ROOM_STEP)


def _poses(scene: Scene, z: torch.Tensor, az: torch.Tensor) -> torch.Tensor:
    """(B, 4) at the plan's centroid: the vertical images and the direct path do not depend on x, y."""
    xy = np.asarray(scene.room.vertices_m, dtype=float).mean(0)
    b = len(z)
    return torch.stack(
        [torch.full((b,), xy[0], dtype=torch.float64), torch.full((b,), xy[1], dtype=torch.float64), z, az], -1
    )


def _cost(base, cal, phases, poses, images, x, noise_var, n_grid_cfg) -> torch.Tensor:
    """Each window's whitened cost (B,) of the body + vertical images model."""
    ph = phases + torch.as_tensor(cal.rotor_phase_rad, dtype=phases.dtype)[:, None]
    model = SpectralModel(cal.scene_for(base), n_grid_cfg)
    mod = model.modulation(ph)
    support = model.support(mod.n)
    s = model.rfft_model(poses[:, None], mod, support, images=images)[:, 0]
    gains = torch.as_tensor(cal.mic_gains(), dtype=torch.complex128)
    scale = support.weights / (noise_var[:, None, None] * model.n_grid)
    return ((x - gains[None, :, None] * s).abs() ** 2 * scale).sum((-2, -1))


def _prior_cost(z: torch.Tensor, prior: torch.Tensor) -> float:
    return float((((z - prior) / HEIGHT_PRIOR_STD_M) ** 2).sum())


def scanned_heights(base, cal, phases, az, prior, x, noise_var, cfg) -> torch.Tensor:
    """Each window's height on a line around its prior (`HEIGHT_SCAN_M`): the least cost + prior."""
    images = vertical_images(base)
    offsets = torch.arange(-HEIGHT_SCAN_M, HEIGHT_SCAN_M + 1e-9, HEIGHT_SCAN_STEP_M, dtype=torch.float64)
    lo, hi = base.room.floor_m + 0.2, base.room.ceiling_m - 0.2
    costs = []
    for off in offsets:
        z = (prior + off).clamp(lo, hi)
        c = _cost(base, cal, phases, _poses(base, z, az), images, x, noise_var, cfg.crb.spectral)
        costs.append(c + ((z - prior) / HEIGHT_PRIOR_STD_M) ** 2)
    best = torch.stack(costs).argmin(0)
    return (prior + offsets[best]).clamp(lo, hi)


def height_stage(
    base: Scene,
    cal,
    phases: torch.Tensor,
    azimuths_rad: torch.Tensor,
    heights_m: torch.Tensor,
    x: torch.Tensor,
    noise_var: torch.Tensor,
    cfg,
):
    """Stage 1 in a 3-D room (module docstring): (calibration, heights z (B,), fit status dict).

    `heights_m` (B,): the flight controller's height of each window (the prior and the start);
    x, noise_var: the windows' measured support spectra and noise (`calibration._measure`)."""
    if "sound_speed" in cfg.body_groups:  # (its place in the vector is after the room's scale)
        raise ValueError("the height stage keeps the speed of sound at the scene's: free it in the joint stage")
    groups = (*cfg.body_groups, "surface_absorption", "room_scale")  # the vector's order, the room's last
    images = vertical_images(base)
    prior = torch.as_tensor(heights_m, dtype=torch.float64).reshape(-1)
    az = torch.as_tensor(azimuths_rad, dtype=torch.float64)
    n_win = len(prior)
    z = scanned_heights(base, cal, phases, az, prior, x, noise_var, cfg)
    lam, it, converged = cfg.lm_lambda, 0, False
    cost = math.inf
    while it < cfg.body_iterations:
        it += 1
        ph = phases + torch.as_tensor(cal.rotor_phase_rad, dtype=phases.dtype)[:, None]
        scene, poses = cal.scene_for(base), _poses(base, z, az)
        # the height's and the room height's columns by central differences here (the plan's
        # axes, zero for these paths, are not evaluated), the rest from the nuisance Jacobian
        jac = nuisance_jacobian(scene, poses, ph, groups[:-1], cfg.crb, images=images, positions=False)
        cols = jac.columns(groups)
        names = [jac.names[i] for i in cols[jac.n_pos :]]
        free = stage_columns(names, base.room.n_walls)
        d_z, d_height = _height_columns(scene, poses, ph, images, cfg)
        gains = torch.as_tensor(cal.mic_gains(), dtype=torch.complex128)
        scale = torch.sqrt(jac.weights / (noise_var[:, None, None] * jac.n_grid))
        r = (x - gains[None, :, None] * jac.spectrum) * scale  # (B, M, U)
        a = gains[None, :, None, None] * jac.jac[..., cols] * scale[..., None]  # (B, M, U, 3 + K)
        a_z = gains[None, :, None] * d_z * scale  # each window's height: its own rows only
        a_height = (gains[None, :, None] * d_height * scale)[..., None]
        a_nu = torch.cat([a[..., 3:][..., torch.as_tensor(free)], a_height], -1)  # the room's height last
        k = a_nu.shape[-1]
        # the real system over (z_1 … z_B, ν): block-arrow, built dense (B ≲ 20, K ≲ 100)
        rows_z = torch.cat([a_z.real.reshape(n_win, -1), a_z.imag.reshape(n_win, -1)], 1)  # (B, D)
        rows_nu = torch.cat([a_nu.real.reshape(n_win, -1, k), a_nu.imag.reshape(n_win, -1, k)], 1)  # (B, D, K)
        rr = torch.cat([r.real.reshape(n_win, -1), r.imag.reshape(n_win, -1)], 1)  # (B, D)
        jtj = torch.zeros(n_win + k, n_win + k, dtype=torch.float64)
        jtr = torch.zeros(n_win + k, dtype=torch.float64)
        jtj[:n_win, :n_win] = torch.diag((rows_z**2).sum(1) + HEIGHT_PRIOR_STD_M**-2)
        cross = torch.einsum("bd,bdk->bk", rows_z, rows_nu)
        jtj[:n_win, n_win:], jtj[n_win:, :n_win] = cross, cross.T
        jtj[n_win:, n_win:] = torch.einsum("bdk,bdl->kl", rows_nu, rows_nu)
        jtr[:n_win] = (rows_z * rr).sum(1) - (z - prior) / HEIGHT_PRIOR_STD_M**2
        jtr[n_win:] = torch.einsum("bdk,bd->k", rows_nu, rr)
        cost = float((rr**2).sum()) + _prior_cost(z, prior)
        decrease = 0.0
        while True:
            step = torch.linalg.solve(jtj + lam * torch.diag(torch.diag(jtj).clamp_min(1e-30)), jtr)
            nu = np.zeros(len(free) + len(cal.room_scale))
            nu[: len(free)][free] = step[n_win:-1].numpy()
            nu[len(free) + ROOM_HEIGHT_AXIS] = float(step[-1])
            trial, trial_z = cal.moved(nu, groups), z + step[:n_win]
            try:
                trial_poses = _poses(base, trial_z, az)
                t_cost = float(_cost(base, trial, phases, trial_poses, images, x, noise_var, cfg.crb.spectral).sum())
                t_cost += _prior_cost(trial_z, prior)
            except ValueError:  # the step put the body through the floor or the ceiling
                t_cost = math.inf
            if t_cost < cost:
                decrease = (cost - t_cost) / cost if cost - t_cost >= cfg.chi2_tol else 0.0
                cal, z, cost = trial, trial_z, t_cost
                lam = max(lam / 3, 1e-9)
                break
            lam *= 4
            if lam > 1e8:  # no step decreases the cost: stalled, not converged
                break
        if lam > 1e8:
            break
        if decrease < cfg.rel_tol:
            converged = True
            break
    dof = 2 * x.numel() - n_win - int(free.sum()) - 1
    status = {"iterations": it, "converged": converged, "chi2_per_dof": cost / max(dof, 1)}
    return cal, z, status | {"heights_m": z.tolist()}
