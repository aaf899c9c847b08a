"""The drone, its microphone array and its pose in the room (paper §III-B, §III-D).

Frames: the room (world) frame has x, y in metres; the body frame is centred on the
drone with x forward. A pose is (x, y, azimuth α), α counter-clockwise from world +x.
The whole body rotates with α: rotor centres, source rings and microphones alike
(REFERENCE.md: the authors' code rotated rings and microphones but not rotor centres).

In a 3-D room a pose is (x, y, z, yaw) or (x, y, z, yaw, roll, pitch) (m, rad): z the height
of the body origin, which is the centre of the rotor plane; the rotors and their sources lie
in the body's z = 0 plane, horizontal when roll = pitch = 0, and the microphones
`MicArray.height_above_rotors_m` above it (negative: below the arms). Body to world is
R = R_z(yaw) R_y(pitch) R_x(roll) (aerospace z-y-x order, here with z up) then the offset.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch
from rotorloc.sim.constants import HOVER_SHAFT_RATE_RAD_S, MIC_COUNT, MIC_RING_RADIUS_M

REFERENCE_ROTOR_CENTRES_M = (
    (-0.3429, +0.3429),
    (-0.3429, -0.3429),
    (+0.3429, +0.3429),
    (+0.3429, -0.3429),
)
CLOCKWISE, COUNTER_CLOCKWISE = -1, +1


@dataclass(frozen=True)
class Drone:
    """Rotor layout of a multi-rotor (REFERENCE.md reference drone by default).

    `spin[r]` is +1 for a counter-clockwise rotor, −1 for a clockwise one. A clockwise
    rotor radiates the mirror image of the counter-clockwise source model (see
    `sim.sources.SourceModel.mirrored`).
    """

    rotor_centres_m: tuple[tuple[float, float], ...] = REFERENCE_ROTOR_CENTRES_M
    spin: tuple[int, ...] = (CLOCKWISE, COUNTER_CLOCKWISE, COUNTER_CLOCKWISE, CLOCKWISE)
    shaft_rate_rad_s: float = HOVER_SHAFT_RATE_RAD_S
    rotor_radius_m: float = 0.2286  # blade tip radius (18-inch rotor): the physical disc

    def __post_init__(self) -> None:
        if len(self.rotor_centres_m) != len(self.spin):
            raise ValueError(
                f"drone: {len(self.rotor_centres_m)} rotor centres but {len(self.spin)} spin "
                "directions; give one spin (+1 counter-clockwise, -1 clockwise) per rotor"
            )
        for r, s in enumerate(self.spin):
            if s not in (CLOCKWISE, COUNTER_CLOCKWISE):
                raise ValueError(f"drone.spin[{r}] = {s!r}: must be +1 (counter-clockwise) or -1 (clockwise)")
        for r, c in enumerate(self.rotor_centres_m):
            if len(c) != 2 or not all(math.isfinite(v) for v in c):
                raise ValueError(f"drone.rotor_centres_m[{r}] = {c!r}: must be two finite numbers (x, y) in m")
        if not (self.shaft_rate_rad_s > 0 and math.isfinite(self.shaft_rate_rad_s)):
            raise ValueError(f"drone.shaft_rate_rad_s = {self.shaft_rate_rad_s}: must be a positive number")

    @property
    def n_rotors(self) -> int:
        return len(self.spin)

    def centres(self, dtype: torch.dtype = torch.float64, device=None) -> torch.Tensor:
        return torch.tensor(self.rotor_centres_m, dtype=dtype, device=device)  # (R, 2)


@dataclass(frozen=True)
class MicArray:
    """Microphone positions in the body frame, metres (default: the reference ring, `MIC_RING_RADIUS_M`)."""

    positions_m: tuple[tuple[float, float], ...] = field(
        default_factory=lambda: MicArray.ring_positions(MIC_COUNT, MIC_RING_RADIUS_M)
    )
    height_above_rotors_m: float = 0.0  # 3-D rooms: the microphones' height over the rotor plane (body z)
    # 3-D rooms: microphone m's height less `height_above_rotors_m` (a calibration's fitted offsets); () = none
    z_offsets_m: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        if not math.isfinite(self.height_above_rotors_m):
            raise ValueError(f"mic_array.height_above_rotors_m = {self.height_above_rotors_m}: must be finite (m)")
        if self.z_offsets_m and (
            len(self.z_offsets_m) != len(self.positions_m) or not all(math.isfinite(v) for v in self.z_offsets_m)
        ):
            raise ValueError(
                f"mic_array.z_offsets_m: {len(self.z_offsets_m)} values for {len(self.positions_m)} microphones "
                "(one finite height offset in m per microphone, or none)"
            )
        if len(self.positions_m) == 0:
            raise ValueError("mic_array.positions_m is empty: give at least one microphone (x, y) in m")
        for m, p in enumerate(self.positions_m):
            if len(p) != 2 or not all(math.isfinite(v) for v in p):
                raise ValueError(f"mic_array.positions_m[{m}] = {p!r}: must be two finite numbers (x, y) in m")

    @staticmethod
    def ring_positions(n: int, radius_m: float, offset_rad: float = 0.0) -> tuple[tuple[float, float], ...]:
        return tuple(
            (
                radius_m * math.cos(offset_rad + 2 * math.pi * k / n),
                radius_m * math.sin(offset_rad + 2 * math.pi * k / n),
            )
            for k in range(n)
        )

    @classmethod
    def ring(cls, n: int, radius_m: float, offset_rad: float = 0.0, height_above_rotors_m: float = 0.0) -> MicArray:
        return cls(cls.ring_positions(n, radius_m, offset_rad), height_above_rotors_m)

    @property
    def n_mics(self) -> int:
        return len(self.positions_m)

    def positions(self, dtype: torch.dtype = torch.float64, device=None, dim: int = 2) -> torch.Tensor:
        """(M, 2), or (M, 3) with the height over the rotor plane for `dim` = 3."""
        xy = torch.tensor(self.positions_m, dtype=dtype, device=device)
        if dim == 2:
            return xy
        z = torch.full_like(xy[:, :1], self.height_above_rotors_m)
        if self.z_offsets_m:
            z = z + torch.tensor(self.z_offsets_m, dtype=dtype, device=device)[:, None]
        return torch.cat([xy, z], -1)


def rotation(azimuth_rad: torch.Tensor) -> torch.Tensor:
    """Rotation matrices R(α), (...,) → (..., 2, 2), counter-clockwise."""
    c, s = torch.cos(azimuth_rad), torch.sin(azimuth_rad)
    return torch.stack([torch.stack([c, -s], -1), torch.stack([s, c], -1)], -2)


def rotation3(poses6: torch.Tensor) -> torch.Tensor:
    """R = R_z(yaw) R_y(pitch) R_x(roll) of poses (B, 6) (x, y, z, yaw, roll, pitch) → (B, 3, 3)."""
    cy, sy = torch.cos(poses6[:, 3]), torch.sin(poses6[:, 3])
    cr, sr = torch.cos(poses6[:, 4]), torch.sin(poses6[:, 4])
    cp, sp = torch.cos(poses6[:, 5]), torch.sin(poses6[:, 5])
    rows = [
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ]
    return torch.stack([torch.stack(r, -1) for r in rows], -2)


def body_to_world(points_body: torch.Tensor, poses: torch.Tensor) -> torch.Tensor:
    """World coordinates of body-frame points: R(α) p + (x, y).

    points_body (..., P, 2) or (P, 2); poses (B, 3) as (x_m, y_m, azimuth_rad) → (B, ..., P, 2).
    3-D: points (..., P, 3) and poses (B, 6) of `check_poses(…, dim=3)` → (B, ..., P, 3).
    """
    if poses.shape[-1] == 6:
        rot = rotation3(poses)  # (B, 3, 3)
        extra = points_body.dim() - 1
        rot = rot.reshape(rot.shape[0], *([1] * (extra - 1)), 3, 3) if extra > 1 else rot
        out = torch.einsum("...ij,...pj->...pi", rot, points_body.expand(poses.shape[0], *points_body.shape))
        return out + poses[:, :3].reshape(poses.shape[0], *([1] * extra), 3)
    rot = rotation(poses[:, 2])  # (B, 2, 2)
    extra = points_body.dim() - 1
    rot = rot.reshape(rot.shape[0], *([1] * (extra - 1)), 2, 2) if extra > 1 else rot
    out = torch.einsum("...ij,...pj->...pi", rot, points_body.expand(poses.shape[0], *points_body.shape))
    return out + poses[:, :2].reshape(poses.shape[0], *([1] * extra), 2)


POSE_3D_FIELDS = ("x_m", "y_m", "z_m", "yaw_rad", "roll_rad", "pitch_rad")


def check_poses(poses: torch.Tensor, dim: int = 2) -> torch.Tensor:
    """Validate a pose batch: (B, 3) finite (x_m, y_m, azimuth_rad); (3,) is promoted to (1, 3).

    dim = 3 (a 3-D room): (B, 4) (x, y, z, yaw) or (B, 6) (… , roll, pitch), returned as (B, 6)
    (roll = pitch = 0 appended; differentiable)."""
    if not isinstance(poses, torch.Tensor):
        poses = torch.as_tensor(poses, dtype=torch.float64)
    if poses.dim() == 1:
        poses = poses[None]
    if dim == 3:
        if poses.dim() != 2 or poses.shape[-1] not in (4, 6):
            raise ValueError(
                "poses in a 3-D room must have shape (B, 4) as (x_m, y_m, z_m, yaw_rad) or (B, 6) with "
                f"roll_rad, pitch_rad; got {tuple(poses.shape)}"
            )
        if poses.shape[-1] == 4:
            poses = torch.cat([poses, torch.zeros_like(poses[:, :2])], -1)
    elif poses.dim() != 2 or poses.shape[-1] != 3:
        raise ValueError(f"poses must have shape (B, 3) as (x_m, y_m, azimuth_rad); got {tuple(poses.shape)}")
    bad = ~torch.isfinite(poses).all(-1)
    if bad.any():
        i = int(torch.nonzero(bad)[0])
        raise ValueError(f"pose {i} is not finite: {poses[i].tolist()}")
    return poses
