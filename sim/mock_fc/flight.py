"""A scriptable simulated flight inside the room: the true pose as a function of world time.

Room frame (as in sim/geometry, REFERENCE.md): x, y in metres on the floor plan, z up,
azimuth α counter-clockwise from +x. The flight controller reports PX4's local NED frame
with its origin at the room's corner (0, 0, floor): north = +y, east = +x, down = −z, and
yaw ψ = π/2 − α (clockwise from north), wrapped to (−π, π].

A script is a list of segments flown in order and then repeated; each segment blends from
where the previous one ended with a smooth-step profile s(u) = 3u² − 2u³ (zero velocity at
both ends, so hover → sweep → move needs no impulse):

    hover:DURATION            stay
    yaw:TO_DEG:DURATION       turn to azimuth TO_DEG (may exceed 360 for a full sweep)
    move:X,Y,Z:DURATION       fly to (X, Y, Z)

e.g. "hover:2;yaw:360:12;move:1.5,3.5,1.2:4;yaw:0:8;move:2.5,2.5,1.2:4".
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from rotorloc.sim.room import Room

DEFAULT_SCRIPT = "hover:2;yaw:360:12;move:1.5,3.5,1.2:4;yaw:0:8;move:2.5,2.5,1.2:4"
DEFAULT_START = (2.5, 2.5, 1.2, 0.0)  # x, y, z (m), azimuth (deg): room centre, 1.2 m up
WALL_MARGIN_M = 0.93  # REFERENCE.md grid margin: the body never comes closer to a wall


@dataclass(frozen=True)
class Pose:
    t: float  # world time (s)
    x_m: float
    y_m: float
    z_m: float  # height above the floor
    azimuth_rad: float  # counter-clockwise from +x
    vx_m_s: float = 0.0
    vy_m_s: float = 0.0
    vz_m_s: float = 0.0
    yaw_rate_rad_s: float = 0.0  # dα/dt

    @property
    def ned_m(self) -> tuple[float, float, float]:
        return self.y_m, self.x_m, -self.z_m

    @property
    def ned_velocity_m_s(self) -> tuple[float, float, float]:
        return self.vy_m_s, self.vx_m_s, -self.vz_m_s

    @property
    def yaw_ned_rad(self) -> float:
        return wrap_pi(math.pi / 2 - self.azimuth_rad)


def _turned(p: Pose, turn_rad: float) -> Pose:
    if turn_rad == 0.0:
        return p
    return Pose(
        p.t,
        p.x_m,
        p.y_m,
        p.z_m,
        p.azimuth_rad + turn_rad,
        p.vx_m_s,
        p.vy_m_s,
        p.vz_m_s,
        p.yaw_rate_rad_s,
    )


def wrap_pi(a: float) -> float:
    """Wrap to (−π, π]."""
    w = math.remainder(a, 2 * math.pi)
    return math.pi if w == -math.pi else w


@dataclass(frozen=True)
class _Segment:
    kind: str
    duration_s: float
    target: tuple[float, ...]  # (x, y, z) for move, (azimuth_rad,) for yaw, () for hover


def _smooth(u: float) -> tuple[float, float]:
    """s(u) = 3u² − 2u³ and ds/du."""
    u = min(max(u, 0.0), 1.0)
    return u * u * (3 - 2 * u), 6 * u * (1 - u)


class FlightScript:
    """True pose at world time t; repeats the segment list forever."""

    def __init__(
        self,
        script: str = DEFAULT_SCRIPT,
        start: tuple[float, float, float, float] = DEFAULT_START,
        room: Room | None = None,
        margin_m: float = WALL_MARGIN_M,
    ):
        self.room = room or Room.rectangle()
        self.margin_m = margin_m
        self.segments = parse_script(script)
        x, y, z, az_deg = start
        self._check_inside((x, y, z), "start")
        # Waypoints: the state at the start of each segment, computed once.
        self._starts: list[tuple[float, float, float, float]] = []
        state = (x, y, z, math.radians(az_deg))
        for i, seg in enumerate(self.segments):
            self._starts.append(state)
            if seg.kind == "move":
                self._check_inside(seg.target[:3], f"segment {i + 1} (move)")
                state = (*seg.target, state[3])
            elif seg.kind == "yaw":
                state = (*state[:3], seg.target[0])
        self._end = state
        self.period_s = sum(s.duration_s for s in self.segments)
        if self._end[:3] != tuple(self._starts[0][:3]) or not math.isclose(
            math.remainder(self._end[3] - self._starts[0][3], 2 * math.pi), 0.0, abs_tol=1e-9
        ):
            # Close the loop so repeating it is continuous.
            self.segments.append(_Segment("move", 2.0, self._starts[0][:3]))
            self._starts.append(self._end)
            self.segments.append(
                _Segment(
                    "yaw",
                    2.0,
                    (self._starts[0][3] + 2 * math.pi * round((self._end[3] - self._starts[0][3]) / (2 * math.pi)),),
                )
            )
            self._starts.append((*self._starts[0][:3], self._end[3]))
            self.period_s += 4.0
        # Net turn per repeat: the last segment ends at the start azimuth + 2πn.
        last = self.segments[-1]
        self._end_azimuth = last.target[0] if last.kind == "yaw" else self._starts[-1][3]

    def _check_inside(self, xyz: tuple[float, ...], what: str) -> None:
        """In the plan `margin_m` from every wall; in a 3-D room also between floor and ceiling."""
        point = list(xyz[:3]) if self.room.is_3d else list(xyz[:2])
        inside = bool(self.room.contains(torch.tensor([point], dtype=torch.float64), self.margin_m, 0.0)[0])
        if not inside:
            where = ", ".join(f"{v:.3g}" for v in point)
            between = " and between floor and ceiling" if self.room.is_3d else ""
            raise ValueError(
                f"flight script {what}: ({where}) m is not inside the room "
                f"with a {self.margin_m} m margin from every wall{between}"
            )

    def pose(self, t: float) -> Pose:
        """True pose at world time t; azimuth is unwrapped across repeats (continuous)."""
        if t < 0:
            raise ValueError(f"world time must be ≥ 0, got {t}")
        cycles = math.floor(t / self.period_s)
        tau = t - cycles * self.period_s
        turn = cycles * (self._end_azimuth - self._starts[0][3])
        for seg, start in zip(self.segments, self._starts, strict=True):
            if tau <= seg.duration_s:
                return _turned(self._in_segment(t, seg, start, tau), turn)
            tau -= seg.duration_s
        last = self._in_segment(t, self.segments[-1], self._starts[-1], self.segments[-1].duration_s)
        return _turned(last, turn)

    @staticmethod
    def _in_segment(t: float, seg: _Segment, start: tuple[float, float, float, float], tau: float) -> Pose:
        s, ds = _smooth(tau / seg.duration_s)
        rate = ds / seg.duration_s
        x, y, z, az = start
        if seg.kind == "move":
            tx, ty, tz = seg.target
            return Pose(
                t,
                x + s * (tx - x),
                y + s * (ty - y),
                z + s * (tz - z),
                az,
                rate * (tx - x),
                rate * (ty - y),
                rate * (tz - z),
                0.0,
            )
        if seg.kind == "yaw":
            (ta,) = seg.target
            return Pose(t, x, y, z, az + s * (ta - az), yaw_rate_rad_s=rate * (ta - az))
        return Pose(t, x, y, z, az)


def parse_script(script: str) -> list[_Segment]:
    """Parse the segment language above; ValueError names the bad segment."""
    segments = []
    for i, part in enumerate(p.strip() for p in script.split(";") if p.strip()):
        fields = part.split(":")
        kind = fields[0]
        try:
            if kind == "hover" and len(fields) == 2:
                seg = _Segment("hover", float(fields[1]), ())
            elif kind == "yaw" and len(fields) == 3:
                seg = _Segment("yaw", float(fields[2]), (math.radians(float(fields[1])),))
            elif kind == "move" and len(fields) == 3:
                xyz = tuple(float(v) for v in fields[1].split(","))
                if len(xyz) != 3:
                    raise ValueError
                seg = _Segment("move", float(fields[2]), xyz)
            else:
                raise ValueError
        except ValueError:
            raise ValueError(
                f"flight script segment {i + 1} {part!r}: expected hover:DURATION, "
                f"yaw:TO_DEG:DURATION "
                f"or move:X,Y,Z:DURATION"
            ) from None
        if not (math.isfinite(seg.duration_s) and seg.duration_s > 0):
            raise ValueError(f"flight script segment {i + 1} {part!r}: duration must be > 0 s")
        segments.append(seg)
    if not segments:
        raise ValueError("flight script is empty; e.g. " + DEFAULT_SCRIPT)
    return segments
