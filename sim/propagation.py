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


INSIDE_SLACK_M = 1e-5  # `body_surely_inside` keeps this far inside: the float32 rounding of the body's points
SURELY_INSIDE_MAX_POSES = 64  # … for batches up to this size (Python floats; larger ones: the tensor test)


def body_surely_inside(st: SceneTensors, poses: torch.Tensor) -> bool:
    """A sufficient condition for `check_inside` from the poses (B, 3) or (B, 6) alone: each level body's
    plan position at least its plan radius (rotor discs and microphones) inside every wall, its height
    clear of the floor and the ceiling by its vertical extent, `INSIDE_SLACK_M` to spare. In Python
    floats: the ML fit's forward calls are a few poses each, where the exact test's tensor operations
    were a sixth of a call's (it still decides every pose this one cannot)."""
    if poses.shape[0] > SURELY_INSIDE_MAX_POSES:
        return False
    if "_body_extent" not in st.__dict__:
        st.__dict__["_body_extent"] = _body_extent(st)
    walls, radius, z_lo, z_hi = st.__dict__["_body_extent"]
    for pose in poses.detach().tolist():
        if len(pose) == 6 and (pose[4] != 0 or pose[5] != 0):
            return False  # tilted: the exact test
        x, y = pose[0], pose[1]
        if any(an - x * nx - y * ny <= radius for nx, ny, an in walls):
            return False
        if z_lo is not None and not (z_lo < pose[2] < z_hi):
            return False
    return True


def _body_extent(st: SceneTensors) -> tuple[list[tuple[float, float, float]], float, float | None, float | None]:
    """(walls' (n_x, n_y, a·n), the plan radius + slack, the allowed range of the body centre's height or
    None in 2-D) of `body_surely_inside`."""
    room, rotor = st.scene.room, st.scene.drone.rotor_radius_m
    walls = [(n[0], n[1], a[0] * n[0] + a[1] * n[1]) for a, _, n in room.walls()]
    rotors = torch.linalg.vector_norm(st.centre_body[:, :2].double(), dim=-1) + rotor
    mics = torch.linalg.vector_norm(st.mics_body[:, :2].double(), dim=-1)
    radius = max(float(rotors.max()), float(mics.max())) + INSIDE_SLACK_M
    if not room.is_3d:
        return walls, radius, None, None
    z = torch.cat([st.centre_body[:, 2], st.mics_body[:, 2]]).double()
    z_lo, z_hi = room.floor_m - float(z.min()) + INSIDE_SLACK_M, room.ceiling_m - float(z.max()) - INSIDE_SLACK_M
    return walls, radius, z_lo, z_hi


def check_inside(st: SceneTensors, poses: torch.Tensor, centres: torch.Tensor, mics: torch.Tensor) -> None:
    """Raise if a microphone or a rotor disc (centre + blade tip radius) leaves the room.

    The equivalent point sources on the outer 0.51 m ring are not physical and may reach
    a little past a wall at the paper's 0.93 m grid margin (rotor centre 0.485 m from the
    body centre): they are not checked.
    """
    if not body_surely_inside(st, poses):
        check_inside_exact(st, poses, centres, mics)


def check_inside_exact(st: SceneTensors, poses: torch.Tensor, centres: torch.Tensor, mics: torch.Tensor) -> None:
    """`check_inside` point by point: the rotor centres (B, R, D) and microphones (B, M, D) in the room."""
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
