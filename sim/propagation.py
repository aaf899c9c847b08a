"""Image-source propagation paths for a batch of poses (paper §III-C, §III-D).

For every rotor r, image p, source s and receiver m: the distance d of the path and its
amplitude factor g = Π γ · visible / (4π d) (spherical spreading in the plane, REFERENCE.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from sim.geometry import body_to_world, check_poses
from sim.scene import SceneTensors


@dataclass
class Paths:
    dist: torch.Tensor  # (B, R, P, S, M) metres
    gain: torch.Tensor  # (B, R, P, S, M) Π γ · visible / (4π d), 1/m
    centre_dist: torch.Tensor  # (B, R, P, M) distance from the rotor-centre image


def world_points(st: SceneTensors, poses: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Sources (B, R, S, 2), rotor centres (B, R, 2) and microphones (B, M, 2) in the room."""
    b = poses.shape[0]
    src = body_to_world(st.src_body.reshape(-1, 2), poses).reshape(b, *st.src_body.shape)
    centres = body_to_world(st.centre_body, poses)
    mics = body_to_world(st.mics_body, poses)
    return src, centres, mics


def check_inside(st: SceneTensors, poses: torch.Tensor, src: torch.Tensor, mics: torch.Tensor) -> None:
    """Raise if any source point or microphone of a pose lies outside the room."""
    room = st.scene.room
    bad_src = ~room.contains(src.reshape(src.shape[0], -1, 2)).all(-1)
    bad_mic = ~room.contains(mics).all(-1)
    bad = bad_src | bad_mic
    if bad.any():
        i = int(torch.nonzero(bad)[0])
        what = "rotor source ring" if bad_src[i] else "microphone"
        raise ValueError(
            f"pose {i} {[round(v, 4) for v in poses[i].tolist()]}: a {what} lies outside room "
            f"{room.name!r}; the whole body (rotor discs and microphones) must be inside"
        )


def paths(st: SceneTensors, poses: torch.Tensor, receivers: torch.Tensor | None = None) -> Paths:
    """All propagation paths for poses (B, 3); receivers (B, M, 2) in the room, default the array."""
    poses = check_poses(poses).to(st.dtype)
    src, centres, mics = world_points(st, poses)
    rcv = mics if receivers is None else receivers.to(st.dtype)
    check_inside(st, poses, src, mics if receivers is None else rcv[:, :0])
    if receivers is not None and not st.scene.room.contains(rcv).all():
        raise ValueError("a field point lies outside the room")
    # image positions (B, R, P, S, 2)
    img = torch.einsum("pij,brsj->brpsi", st.img_matrix, src) + st.img_offset[None, None, :, None, :]
    img_c = torch.einsum("pij,brj->brpi", st.img_matrix, centres) + st.img_offset[None, None, :, :]
    dist = torch.linalg.vector_norm(img[..., :, None, :] - rcv[:, None, None, None, :, :], dim=-1)
    centre_dist = torch.linalg.vector_norm(img_c[..., None, :] - rcv[:, None, None, :, :], dim=-1)
    gain = st.img_gain[None, None, :, None, None] / (4 * math.pi * dist)
    if not st.all_visible:
        vis = torch.stack(
            [st.scene.room.path_visible(m, src, rcv[:, None]) for m in st.image_maps], dim=2
        )  # (B, R, P, S, M)
        gain = gain * vis.to(gain.dtype)
    return Paths(dist=dist, gain=gain, centre_dist=centre_dist)
