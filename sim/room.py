"""Convex polygonal rooms and their image sources (paper §III-C).

A wall i runs from vertex i to vertex i+1 (counter-clockwise), with an amplitude
reflection coefficient γ_i. The image of a point across wall i is the affine map
x ↦ (I − 2 n nᵀ) x + 2 (v·n) n, with n the wall's outward unit normal and v a vertex on
it; an order-n image is the composition along a sequence of walls with no wall twice
in a row, and carries the gain Π γ. An image contributes to a receiver only if the
path, traced back from the receiver, meets every wall of its sequence on the wall's
segment (`path_visible`). Non-convex rooms are refused: the straight segments between
reflections would need occlusion tests that are not implemented.

In three dimensions (`floor_m`, `ceiling_m` given) the polygon is the floor plan, extruded
between the floor and the ceiling; every surface (walls 0 … W−1, floor W, ceiling W+1) has
its own `Material` (energy absorption per octave band, `sim.materials`), so a path's gain
Π √(1 − α_w(f)) depends on the frequency (`image_reflection`). The image maps act on
(x, y, z) (`sim.room3d`); a box (rectangular floor plan) is enumerated as pyroomacoustics'
lattice of distinct images, every one visible from every interior point (1 + 6 + 18 = 25 up
to order 2), any other room as wall sequences checked by `path_visible`. Without a floor and
a ceiling the room is the paper's 2-D room, unchanged.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import torch
from rotorloc.sim.inference import builds_cache
from rotorloc.sim.materials import Material


@dataclass(frozen=True)
class ImageMap:
    """One image source map: x_image = matrix @ x + offset, gain Π γ over `walls`."""

    walls: tuple[int, ...]  # surfaces in the order of reflection (3-D: walls, then W = floor, W+1 = ceiling)
    matrix: tuple[tuple[float, ...], ...]  # (2, 2), or (3, 3) in a 3-D room
    offset: tuple[float, ...]
    gain: float  # Π γ; with materials, an upper bound Π max_f √(1 − α_w(f)) (`Room.image_reflection`)

    @property
    def order(self) -> int:
        return len(self.walls)


def path_pairs(sources: torch.Tensor, receivers: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Sources (..., S, D) and receivers (..., M, D) broadcast to (..., S, 1, D) and (..., 1, M, D),
    and an all-True (..., S, M) mask: where both `path_visible`s (2-D, `sim.room3d`) start."""
    shape = torch.broadcast_shapes(sources.shape[:-2], receivers.shape[:-2])
    src = sources.expand(*shape, *sources.shape[-2:])[..., :, None, :]
    rcv = receivers.expand(*shape, *receivers.shape[-2:])[..., None, :, :]
    ok = torch.ones(torch.broadcast_shapes(src.shape[:-1], rcv.shape[:-1]), dtype=torch.bool, device=src.device)
    return src, rcv, ok


@dataclass(frozen=True)
class Room:
    vertices_m: tuple[tuple[float, float], ...]
    reflection: tuple[float, ...]  # amplitude reflection coefficient γ per wall
    max_order: int = 1
    name: str = "room"
    floor_m: float | None = None  # 3-D: the floor's height (z, m); None with `ceiling_m` = the 2-D room
    ceiling_m: float | None = None
    wall_materials: tuple[Material, ...] | None = None  # 3-D: per wall (default: flat, from `reflection`)
    floor_material: Material | None = None  # 3-D: required
    ceiling_material: Material | None = None  # 3-D: required

    def __post_init__(self) -> None:
        v = self.vertices_m
        if len(v) < 3:
            raise ValueError(f"room {self.name!r}: a polygon needs at least 3 vertices, got {len(v)}")
        for i, p in enumerate(v):
            if len(p) != 2 or not all(math.isfinite(c) for c in p):
                raise ValueError(f"room {self.name!r}: vertex {i} = {p!r} must be two finite numbers (x, y) in m")
        area2 = sum(v[i][0] * v[(i + 1) % len(v)][1] - v[(i + 1) % len(v)][0] * v[i][1] for i in range(len(v)))
        if area2 < 0:  # store counter-clockwise; keep each wall's γ with its wall
            verts = tuple(reversed(v))
            n = len(v)
            refl = self.reflection
            if len(refl) == n:
                # reversed wall j runs from old vertex n-1-j to n-2-j, i.e. old wall n-2-j (mod n)
                refl = tuple(refl[(n - 2 - j) % n] for j in range(n))
            object.__setattr__(self, "vertices_m", verts)
            object.__setattr__(self, "reflection", refl)
            wm = self.wall_materials
            if wm is not None and len(wm) == n:
                object.__setattr__(self, "wall_materials", tuple(wm[(n - 2 - j) % n] for j in range(n)))
            v = verts
        elif area2 == 0:
            raise ValueError(f"room {self.name!r}: polygon has zero area")
        n = len(v)
        if len(self.reflection) != n:
            raise ValueError(
                f"room {self.name!r}: {len(self.reflection)} reflection coefficients for {n} walls; give one γ per wall"
            )
        for i, g in enumerate(self.reflection):
            if not (0.0 <= g <= 1.0):
                raise ValueError(f"room {self.name!r}: reflection[{i}] = {g}: amplitude γ must be in [0, 1]")
        for i in range(n):
            a, b, c = v[i], v[(i + 1) % n], v[(i + 2) % n]
            cross = (b[0] - a[0]) * (c[1] - b[1]) - (b[1] - a[1]) * (c[0] - b[0])
            if cross <= 0:
                raise ValueError(
                    f"room {self.name!r}: polygon is not convex at vertex {(i + 1) % n} {b}; "
                    "image-source visibility is only implemented for convex rooms"
                )
        if not (isinstance(self.max_order, int) and self.max_order >= 0):
            raise ValueError(f"room {self.name!r}: max_order = {self.max_order!r} must be an integer ≥ 0")
        from rotorloc.sim.room3d import check_room3d

        check_room3d(self)

    # ---- constructors: the paper's robustness rooms -------------------------------------
    @classmethod
    def rectangle(
        cls,
        width_m: float = 5.0,
        height_m: float = 5.0,
        gamma: float = 0.5,
        max_order: int = 1,
        origin_m: tuple[float, float] = (0.0, 0.0),
        name: str = "rectangle",
    ) -> Room:
        x0, y0 = origin_m
        verts = ((x0, y0), (x0 + width_m, y0), (x0 + width_m, y0 + height_m), (x0, y0 + height_m))
        return cls(verts, (gamma,) * 4, max_order, name)

    @classmethod
    def scaled(cls, area_factor: float, side_m: float = 5.0, gamma: float = 0.5, max_order: int = 1) -> Room:
        """Square of area `area_factor`·side², scaled about the nominal room's centre."""
        s = side_m * math.sqrt(area_factor)
        c = side_m / 2
        return cls.rectangle(s, s, gamma, max_order, (c - s / 2, c - s / 2), f"scaled x{area_factor:g}")

    @classmethod
    def aspect(cls, ratio: float, side_m: float = 5.0, gamma: float = 0.5, max_order: int = 1) -> Room:
        """Rectangle of width/height = ratio at the nominal area, about the nominal centre."""
        w, h = side_m * math.sqrt(ratio), side_m / math.sqrt(ratio)
        c = side_m / 2
        return cls.rectangle(w, h, gamma, max_order, (c - w / 2, c - h / 2), f"aspect {ratio:g}")

    @classmethod
    def sheared(cls, angle_deg: float, side_m: float = 5.0, gamma: float = 0.5, max_order: int = 1) -> Room:
        """Parallelogram: the square sheared by (x, y) ↦ (x + (y − c) tan θ, y), area kept, about the centre."""
        t = math.tan(math.radians(angle_deg))
        c = side_m / 2
        verts = tuple((x + (y - c) * t, y) for x, y in ((0, 0), (side_m, 0), (side_m, side_m), (0, side_m)))
        return cls(verts, (gamma,) * 4, max_order, f"sheared {angle_deg:g} deg")

    def extruded(
        self,
        floor_m: float,
        ceiling_m: float,
        floor: Material | str,
        ceiling: Material | str,
        walls: Material | str | tuple[Material | str, ...] | None = None,
        max_order: int | None = None,
        name: str | None = None,
    ) -> Room:
        """This floor plan between a floor and a ceiling (heights in m); materials or their names
        (`sim.materials.NAMED_ABSORPTION`); walls default to flat materials of `reflection`."""

        def mat(m: Material | str) -> Material:
            return Material.named(m) if isinstance(m, str) else m

        if walls is not None:
            walls = tuple(mat(w) for w in walls) if isinstance(walls, tuple) else (mat(walls),) * self.n_walls
        return Room(
            self.vertices_m,
            self.reflection,
            self.max_order if max_order is None else max_order,
            self.name if name is None else name,
            floor_m,
            ceiling_m,
            walls,
            mat(floor),
            mat(ceiling),
        )

    # ---- geometry ------------------------------------------------------------------------
    @property
    def is_3d(self) -> bool:
        return self.floor_m is not None

    @property
    def dim(self) -> int:
        return 3 if self.is_3d else 2

    @property
    def is_box(self) -> bool:
        """A 3-D room with a rectangular floor plan (a shoebox, possibly turned about z)."""
        return self.is_3d and self.is_rectangle

    @property
    def all_paths_visible(self) -> bool:
        """Every map of `image_maps()` is a valid path between any two interior points."""
        return self.is_box or (not self.is_3d and self.is_rectangle and self.max_order <= 1)

    def surface_materials(self) -> tuple[Material, ...]:
        """3-D: a material per surface, walls 0 … W−1, floor W, ceiling W+1."""
        from rotorloc.sim.room3d import surface_materials

        return surface_materials(self)

    def image_reflection(self, maps: list[ImageMap], freq_hz) -> np.ndarray:
        """Π_w √(1 − α_w(f)) of each map at each frequency, (P, F); 2-D: Π γ_w, flat."""
        f = np.atleast_1d(np.asarray(freq_hz, dtype=np.float64))
        if not self.is_3d:
            return np.array([[m.gain] * len(f) for m in maps]).reshape(len(maps), len(f))
        per_surface = np.stack([m.reflection_at(f) for m in self.surface_materials()])  # (W+2, F)
        out = np.ones((len(maps), len(f)))
        for p, m in enumerate(maps):
            for w in m.walls:
                out[p] *= per_surface[w]
        return out

    @property
    def n_walls(self) -> int:
        return len(self.vertices_m)

    @property
    def is_rectangle(self) -> bool:
        v = self.vertices_m
        if len(v) != 4:
            return False
        for i in range(4):
            a, b, c = v[i], v[(i + 1) % 4], v[(i + 2) % 4]
            if abs((b[0] - a[0]) * (c[0] - b[0]) + (b[1] - a[1]) * (c[1] - b[1])) > 1e-12:
                return False
        return True

    @property
    def area_m2(self) -> float:
        v = self.vertices_m
        return 0.5 * sum(v[i][0] * v[(i + 1) % len(v)][1] - v[(i + 1) % len(v)][0] * v[i][1] for i in range(len(v)))

    def walls(self) -> list[tuple[tuple[float, float], tuple[float, float], tuple[float, float]]]:
        """(start, end, outward unit normal) per wall."""
        out = []
        v = self.vertices_m
        for i in range(len(v)):
            a, b = v[i], v[(i + 1) % len(v)]
            dx, dy = b[0] - a[0], b[1] - a[1]
            length = math.hypot(dx, dy)
            out.append((a, b, (dy / length, -dx / length)))
        return out

    def image_maps(self) -> list[ImageMap]:
        """All image maps up to `max_order`, the identity (direct path) first.

        2-D: every wall sequence (no wall twice in a row; `path_visible` decides which reach a
        receiver). 3-D: a box's lattice of distinct images (all visible), else the sequences."""
        if self.is_3d:
            from rotorloc.sim.room3d import box_image_maps, sequence_image_maps

            return box_image_maps(self) if self.is_box else sequence_image_maps(self)
        return self.sequence_image_maps()

    def sequence_image_maps(self) -> list[ImageMap]:
        """Every surface sequence up to `max_order` (the exact reference's images, with `path_visible`)."""
        if self.is_3d:
            from rotorloc.sim.room3d import sequence_image_maps

            return sequence_image_maps(self)
        walls = self.walls()
        maps = [ImageMap((), ((1.0, 0.0), (0.0, 1.0)), (0.0, 0.0), 1.0)]
        frontier = [maps[0]]
        for _ in range(self.max_order):
            nxt = []
            for m in frontier:
                for w, (a, _, n) in enumerate(walls):
                    if m.walls and m.walls[-1] == w:
                        continue
                    # reflection R x + t with R = I − 2nnᵀ, t = 2 (a·n) n; compose after m
                    r = ((1 - 2 * n[0] * n[0], -2 * n[0] * n[1]), (-2 * n[0] * n[1], 1 - 2 * n[1] * n[1]))
                    an = a[0] * n[0] + a[1] * n[1]
                    t = (2 * an * n[0], 2 * an * n[1])
                    mm, mo = m.matrix, m.offset
                    mat = tuple(tuple(sum(r[i][k] * mm[k][j] for k in range(2)) for j in range(2)) for i in range(2))
                    off = tuple(sum(r[i][k] * mo[k] for k in range(2)) + t[i] for i in range(2))
                    nxt.append(ImageMap(m.walls + (w,), mat, off, m.gain * self.reflection[w]))
            maps.extend(nxt)
            frontier = nxt
        return maps

    def contains(
        self, points: torch.Tensor, margin_m: float = 0.0, vertical_margin_m: float | None = None
    ) -> torch.Tensor:
        """True where points (..., 2) — (..., 3) in a 3-D room — lie inside the room at least
        `margin_m` from every wall (and `vertical_margin_m`, default `margin_m`, from floor and ceiling)."""
        if self.is_3d:
            vm = margin_m if vertical_margin_m is None else vertical_margin_m
            inside = self.in_plan(points[..., :2], margin_m)
            return inside & (points[..., 2] - self.floor_m > vm) & (self.ceiling_m - points[..., 2] > vm)
        return self.in_plan(points, margin_m)

    def in_plan(self, points: torch.Tensor, margin_m: float = 0.0) -> torch.Tensor:
        """True where floor-plan points (..., 2) lie at least `margin_m` inside every wall."""
        n, an = self._wall_planes(points.dtype, points.device)  # (2, W), (W,)
        # distance inside each wall: a·n − p·n (all walls in one product: the localizer asks
        # this hundreds of times a window)
        return ((an - points @ n) > margin_m).all(-1)

    @functools.lru_cache(maxsize=8)  # noqa: B019 (a frozen, hashable dataclass: its instances live as long as the scene)
    @builds_cache
    def _wall_planes(self, dtype: torch.dtype, device) -> tuple[torch.Tensor, torch.Tensor]:
        """(outward normals (2, W), a·n (W,)) of the walls, as tensors."""
        walls = self.walls()
        n = torch.tensor([w[2] for w in walls], dtype=dtype, device=device).T.contiguous()
        an = torch.tensor([w[0][0] * w[2][0] + w[0][1] * w[2][1] for w in walls], dtype=dtype, device=device)
        return n, an

    def path_visible(self, image: ImageMap, sources: torch.Tensor, receivers: torch.Tensor) -> torch.Tensor:
        """Whether the reflected path of `image` from each source to each receiver exists.

        sources (..., S, 2) real positions (not images), receivers (..., M, 2) → (..., S, M) bool.
        Traced back from the receiver: the segment to the current image meets the last wall
        of the sequence on its segment, that point becomes the new receiver, and so on.
        3-D rooms: (..., 3) points, the faces of `sim.room3d.path_visible`.
        """
        if self.is_3d:
            from rotorloc.sim.room3d import path_visible

            return path_visible(self, image, sources, receivers)
        src, rcv, ok = path_pairs(sources, receivers)
        if image.order == 0:
            return ok
        walls = self.walls()
        # images after each prefix of the wall sequence
        prefix_maps = [m for m in self.image_maps() if m.walls == image.walls[: m.order] and m.order <= image.order]
        by_order = {m.order: m for m in prefix_maps}
        point = rcv
        for k in range(image.order, 0, -1):
            m = by_order[k]
            mat = torch.tensor(m.matrix, dtype=src.dtype, device=src.device)
            off = torch.tensor(m.offset, dtype=src.dtype, device=src.device)
            img = src @ mat.T + off
            a, b, n = walls[image.walls[k - 1]]
            a_t = torch.tensor(a, dtype=src.dtype, device=src.device)
            b_t = torch.tensor(b, dtype=src.dtype, device=src.device)
            n_t = torch.tensor(n, dtype=src.dtype, device=src.device)
            s_p = ((point - a_t) * n_t).sum(-1)  # < 0: receiver side (inside)
            s_i = ((img - a_t) * n_t).sum(-1)  # > 0: image behind the wall
            ok &= (s_p < 0) & (s_i > 0)
            u = s_p / (s_p - s_i).clamp_max(-1e-300)  # < 0 on every valid path
            hit = point + u[..., None] * (img - point)
            wall_vec = b_t - a_t
            w = ((hit - a_t) * wall_vec).sum(-1) / (wall_vec * wall_vec).sum()
            ok &= (w >= 0) & (w <= 1)
            point = hit
        return ok
