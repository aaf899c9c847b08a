"""A drone that moves within a window: the exact reference, and the fast path's quasi-static model.

A window's trajectory is the pose at the window's centre t_c plus constant rates (the flight
controller's velocity and yaw rate): pose(t) = pose_c + (t − t_c) · rate, rates over the
pose's position and yaw — (ẋ, ẏ, ψ̇) in 2-D, (ẋ, ẏ, ż, ψ̇) in 3-D (m/s, rad/s); roll and
pitch stay the window's static tilt.

Exact (`synthesize_reference_moving`): a microphone at time t, riding on the body at pose(t),
hears source s along image p as emitted at t_e, the root of t − t_e = ‖I_p(x_s(t_e)) − y_m(t)‖/c
(fixed-point iterations from t_e = t − d/c, contracting by |v|/c ≈ 1e-3 a step), with the
spreading 1/(4π d) of that path, the rotor phase θ_r(t_e) and the visibility of the window
centre's geometry. The direct path moves with the body too (its delay changes by v·d/c).

Fast (`synthesize_moving`): quasi-static — the periodic spectrum of the static pose, taken at
`nodes` instants across the window and interpolated in time (Lagrange, 2 = linear, 3 =
quadratic) sample by sample; it keeps the path lengths' change (the Doppler phase drift, the
dominant effect) and leaves out the emission-time shift of the source (O(v/c)). What each
costs is measured by `benchmarks/bench_motion.py` (benchmarks/RESULTS.md).
"""

from __future__ import annotations

import math

import torch
from rotorloc.sim.geometry import check_poses, rotation3
from rotorloc.sim.scene import Scene, SceneTensors
from rotorloc.sim.synthesis import reference_inputs, render, spectrum


def _rates(rate: torch.Tensor, dim: int, batch: int) -> torch.Tensor:
    """Rates as (B, 6) (3-D) or (B, 3) (2-D) over the pose's fields, tilt rates zero."""
    rate = torch.as_tensor(rate, dtype=torch.float64)
    rate = rate[None] if rate.dim() == 1 else rate
    want = 4 if dim == 3 else 3
    names = "(ẋ m/s, ẏ m/s, ż m/s, yaw rate rad/s)" if dim == 3 else "(ẋ m/s, ẏ m/s, yaw rate rad/s)"
    if rate.dim() != 2 or rate.shape[-1] != want or rate.shape[0] not in (1, batch):
        raise ValueError(f"rates must have shape (B, {want}) as {names}; got {tuple(rate.shape)}")
    if not torch.isfinite(rate).all():
        raise ValueError("rates contain NaN or inf")
    rate = rate.expand(batch, want)
    return torch.cat([rate, torch.zeros_like(rate[:, :2])], -1) if dim == 3 else rate


def poses_at(centre: torch.Tensor, rate: torch.Tensor, dt_s: torch.Tensor) -> torch.Tensor:
    """pose(t_c + dt) = pose_c + dt · rate: centre (B, K), rate (B, K), dt (T,) → (B, T, K)."""
    return centre[:, None, :] + dt_s[None, :, None].to(centre.dtype) * rate[:, None, :]


def synthesize_moving(
    scene: Scene | SceneTensors,
    centre: torch.Tensor,
    rate: torch.Tensor,
    phases: torch.Tensor | None = None,
    n_samples: int | None = None,
    t0_s: float = 0.0,
    t_centre_s: float | None = None,
    nodes: int = 3,
) -> torch.Tensor:
    """Quasi-static fast path (B, M, n_samples): the spectra at `nodes` poses along the window,
    interpolated in time. centre: poses at t_c (default the window's middle); rate: `_rates`."""
    from rotorloc.sim.constants import WINDOW_SAMPLES

    st = scene if isinstance(scene, SceneTensors) else scene.tensors(torch.float32)
    n_samples = WINDOW_SAMPLES if n_samples is None else n_samples
    centre = check_poses(torch.as_tensor(centre, dtype=st.dtype), st.dim)
    rate = _rates(rate, st.dim, centre.shape[0]).to(st.dtype)
    fs = st.scene.model_rate_hz
    t = t0_s + torch.arange(n_samples, dtype=torch.float64) / fs
    t_c = float(t[0] + t[-1]) / 2 if t_centre_s is None else t_centre_s
    half = (float(t[-1]) - float(t[0])) / 2
    if nodes < 1:
        raise ValueError(f"nodes = {nodes}: at least one (1 = the static pose at the window centre)")
    t_nodes = torch.tensor([t_c]) if nodes == 1 else torch.linspace(t_c - half, t_c + half, nodes, dtype=torch.float64)
    out = torch.zeros(centre.shape[0], st.mics_body.shape[0], n_samples, dtype=st.dtype, device=centre.device)
    for k in range(nodes):
        weight = torch.ones_like(t)
        for j in range(nodes):
            if j != k:
                weight = weight * (t - t_nodes[j]) / (t_nodes[k] - t_nodes[j])
        pose_k = centre + float(t_nodes[k] - t_c) * rate
        amp, bins = spectrum(st, pose_k, phases)
        out = out + render(amp, bins, st, n_samples, t0_s) * weight.to(st.dtype)
    return out


def synthesize_reference_moving(
    scene: Scene,
    centre: torch.Tensor,
    rate: torch.Tensor,
    phases: torch.Tensor | None = None,
    n_samples: int | None = None,
    t0_s: float = 0.0,
    t_centre_s: float | None = None,
    chunk_sources: int = 4,
    iterations: int = 3,
) -> torch.Tensor:
    """Exact reference for a drone on a constant-rate trajectory (module docstring), (B, M, T), float64."""
    from rotorloc.sim.constants import WINDOW_SAMPLES
    from rotorloc.sim.propagation import paths

    dtype = torch.float64
    st = scene.tensors(dtype, exact_images=True)
    n_samples = WINDOW_SAMPLES if n_samples is None else n_samples
    centre = check_poses(torch.as_tensor(centre, dtype=dtype), st.dim)
    batch = centre.shape[0]
    rate = _rates(rate, st.dim, batch)
    t = t0_s + torch.arange(n_samples, dtype=dtype) / scene.model_rate_hz
    t_c = float(t[0] + t[-1]) / 2 if t_centre_s is None else t_centre_s
    c_speed, omega = scene.speed_of_sound_m_s, scene.drone.shaft_rate_rad_s
    pa = paths(st, centre)  # the window centre's visibility (and every pose along it checked inside below)
    vis = (pa.gain > 0).to(dtype)  # (B, R, P, M, S)
    n_img = pa.gain.shape[2]
    mat, off = st.img_matrix, st.img_offset  # (P, D, D), (P, D)
    refl = pa.reflection if pa.reflection is not None else st.img_gain[:, None].expand(n_img, st.amp.shape[1])
    for edge in (t[0], t[-1]):  # the straight trajectory stays inside if both ends do
        paths(st, centre + float(edge - t_c) * rate)
    phi_fn, harm, alpha, psi = reference_inputs(st, phases, batch, dtype)

    # body = R_z(yaw(t)) · tilt · body point + origin(t): the tilt is static, so tilt · point once
    if st.dim == 3:
        tilt = rotation3(torch.cat([torch.zeros_like(centre[:, :4]), centre[:, 4:]], -1))  # (B, 3, 3)
    else:
        tilt = torch.eye(2, dtype=dtype).expand(batch, 2, 2)
    yaw_i = 3 if st.dim == 3 else 2

    def place(q: torch.Tensor, dt: torch.Tensor) -> list[torch.Tensor]:
        """World coordinates of tilted body points q (…, D) at t_c + dt (broadcast), as D tensors."""
        shape = (batch, *[1] * (dt.dim() - 1))
        yaw = centre[:, yaw_i].reshape(shape) + dt * rate[:, yaw_i].reshape(shape)
        c, s = torch.cos(yaw), torch.sin(yaw)
        xyz = [centre[:, i].reshape(shape) + dt * rate[:, i].reshape(shape) for i in range(st.dim)]
        out = [c * q[..., 0] - s * q[..., 1] + xyz[0], s * q[..., 0] + c * q[..., 1] + xyz[1]]
        return out + ([q[..., 2] + xyz[2]] if st.dim == 3 else [])

    dt_t = (t - t_c).expand(batch, 1, n_samples)  # (B, 1, T)
    q_mic = torch.einsum("bij,mj->bmi", tilt, st.mics_body)[:, :, None]  # (B, M, 1, D)
    mic = place(q_mic, dt_t)  # D × (B, M, T)
    rcv = [m[:, None, None, :, None, :] for m in mic]  # (B, 1, 1, M, 1, T)
    out = torch.zeros(batch, st.mics_body.shape[0], n_samples, dtype=dtype)
    n_src = st.src_body.shape[1]
    for s0 in range(0, n_src, chunk_sources):
        sl = slice(s0, s0 + chunk_sources)
        q_src = torch.einsum("bij,rsj->brsi", tilt, st.src_body[:, sl])[:, :, None, None, :, None]  # (B,R,1,1,Sc,1,D)
        te = (t - pa.dist[..., sl, None] / c_speed).expand(*pa.dist[..., sl].shape, n_samples).clone()
        for _ in range(iterations):
            src = place(q_src, te - t_c)  # D × (B, R, P, M, Sc, T)
            sq = 0.0
            for i in range(st.dim):
                img_i = sum(mat[:, i, j].reshape(-1, 1, 1, 1) * src[j] for j in range(st.dim))
                img_i = img_i + off[:, i].reshape(-1, 1, 1, 1)
                sq = sq + (img_i - rcv[i]) ** 2
            dist = torch.sqrt(sq)
            te = t - dist / c_speed
        theta = omega * te
        if phi_fn is not None:
            theta = theta + phi_fn(te.movedim(1, 0)).movedim(0, 1)
        g = vis[..., sl, None] / (4 * math.pi * dist)
        for k, h in enumerate(harm):
            gk = g * refl[:, k, None, None, None]
            out += (gk * alpha[sl, k][:, None] * torch.cos(2 * h * theta + psi[sl, k][:, None])).sum(dim=(1, 2, 4))
    return out
