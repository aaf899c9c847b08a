"""Image-source propagation paths for a batch of poses (paper §III-C, §III-D).

For every rotor r, image p, source s and receiver m: the distance d of the path and its
amplitude factor g = Π γ · visible / (4π d) (spherical spreading in the plane, REFERENCE.md).
In a 3-D room the points are (x, y, z) and g = visible / (4π d): the reflection depends on the
frequency, Π_w √(1 − α_w(f_h)) per image and harmonic (`Paths.reflection`), and multiplies
the source moments (`sim.synthesis.source_moments`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from rotorloc.sim.geometry import body_to_world, check_poses
from rotorloc.sim.scene import SceneTensors


@dataclass
class Paths:
    dist: torch.Tensor  # (B, R, P, M, S) metres
    gain: torch.Tensor  # (B, R, P, M, S) Π γ · visible / (4π d), 1/m
    centre_dist: torch.Tensor  # (B, R, P, M) distance from the rotor-centre image
    reflection: torch.Tensor | None = None  # (P, H) per-harmonic reflection (3-D rooms), not in `gain`


def _distance(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """‖a − b‖ over a last axis of size 2 or 3 (explicit: far faster than vector_norm there)."""
    d = a - b
    if d.shape[-1] == 3:
        return torch.sqrt(d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1] + d[..., 2] * d[..., 2])
    return torch.sqrt(d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1])


def world_points(st: SceneTensors, poses: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Sources (B, R, S, D), rotor centres (B, R, D) and microphones (B, M, D) in the room."""
    b = poses.shape[0]
    src = body_to_world(st.src_body.reshape(-1, st.dim), poses).reshape(b, *st.src_body.shape)
    centres = body_to_world(st.centre_body, poses)
    mics = body_to_world(st.mics_body, poses)
    return src, centres, mics


def check_inside(st: SceneTensors, poses: torch.Tensor, centres: torch.Tensor, mics: torch.Tensor) -> None:
    """Raise if a microphone or a rotor disc (centre + blade tip radius) leaves the room.

    The equivalent point sources on the outer 0.51 m ring are not physical and may reach
    a little past a wall at the paper's 0.93 m grid margin (rotor centre 0.485 m from the
    body centre): they are not checked.
    """
    room = st.scene.room
    kw = {"vertical_margin_m": 0.0} if room.is_3d else {}
    bad_rotor = ~room.contains(centres, margin_m=st.scene.drone.rotor_radius_m, **kw).all(-1)
    bad_mic = ~room.contains(mics).all(-1)
    bad = bad_rotor | bad_mic
    if bad.any():
        i = int(torch.nonzero(bad)[0])
        what = "rotor disc" if bad_rotor[i] else "microphone"
        if room.is_3d:
            pts = centres[i] if bad_rotor[i] else mics[i]
            z = float(pts[..., 2].min()) if bool((pts[..., 2] <= room.floor_m).any()) else float(pts[..., 2].max())
            where = (
                f"below the floor (z = {z:.4g} m ≤ floor_m = {room.floor_m:g})"
                if z <= room.floor_m
                else f"above the ceiling (z = {z:.4g} m ≥ ceiling_m = {room.ceiling_m:g})"
                if z >= room.ceiling_m
                else "outside the walls"
            )
            raise ValueError(
                f"pose {i} {[round(v, 4) for v in poses[i].tolist()]}: a {what} lies {where} of room "
                f"{room.name!r}; the body (rotor discs and microphones) must be inside"
            )
        raise ValueError(
            f"pose {i} {[round(v, 4) for v in poses[i].tolist()]}: a {what} lies outside room "
            f"{room.name!r}; the body (rotor discs and microphones) must be inside"
        )


def direct_paths(st: SceneTensors) -> Paths:
    """The direct path of the on-board array, in the body frame: the same for every pose (B = 1)."""
    d0 = _distance(st.src_body[:, None, :, :], st.mics_body[None, :, None, :])  # (R, M, S)
    c0 = _distance(st.centre_body[:, None, :], st.mics_body[None, :, :])  # (R, M)
    return Paths(dist=d0[None, :, None], gain=(1 / (4 * math.pi * d0))[None, :, None], centre_dist=c0[None, :, None])


def paths(
    st: SceneTensors, poses: torch.Tensor, receivers: torch.Tensor | None = None, include_direct: bool = True
) -> Paths:
    """All propagation paths for poses (B, 3) (3-D: (B, 4) or (B, 6)); receivers (B, M, D), default the array.

    With the on-board array, `include_direct=False` leaves out the direct path (see
    `direct_paths`), for callers that compute it once."""
    poses = check_poses(poses, st.dim).to(device=st.src_body.device, dtype=st.dtype)
    src, centres, mics = world_points(st, poses)
    rcv = mics if receivers is None else receivers.to(st.dtype)
    check_inside(st, poses, centres, mics)
    if receivers is not None and not st.scene.room.contains(rcv).all():
        raise ValueError("a field point lies outside the room")
    b = poses.shape[0]
    direct = st.img_matrix.shape[0] and receivers is None
    first = 1 if direct else 0  # the direct path rides on the body: the same for every pose
    mat, off, gains = st.img_matrix[first:], st.img_offset[first:], st.img_gain[first:]
    img = torch.einsum("pij,brsj->brpsi", mat, src) + off[None, None, :, None, :]  # (B, R, P', S, 2)
    img_c = torch.einsum("pij,brj->brpi", mat, centres) + off[None, None, :, :]  # (B, R, P', 2)
    dist = _distance(img[:, :, :, None, :, :], rcv[:, None, None, :, None, :])  # (B, R, P', M, S)
    centre_dist = _distance(img_c[..., None, :], rcv[:, None, None, :, :])  # (B, R, P', M)
    gain = gains[None, None, :, None, None] / (4 * math.pi * dist)
    refl = None if st.img_refl is None else st.img_refl[first:]
    if not st.all_visible and len(gains):
        vis = torch.stack(
            [st.scene.room.path_visible(m, src, rcv[:, None]) for m in st.image_maps[first:]], dim=2
        )  # (B, R, P', S, M)
        gain = gain * vis.transpose(-1, -2).to(gain.dtype)
    if direct and include_direct:
        dp = direct_paths(st)
        dist = torch.cat([dp.dist.expand(b, -1, -1, -1, -1), dist], 2)
        gain = torch.cat([dp.gain.expand(b, -1, -1, -1, -1), gain], 2)
        centre_dist = torch.cat([dp.centre_dist.expand(b, -1, -1, -1), centre_dist], 2)
        if refl is not None:
            refl = torch.cat([torch.ones_like(refl[:1]), refl])
    return Paths(dist=dist, gain=gain, centre_dist=centre_dist, reflection=refl)
