"""The 3-D room's surfaces and image sources (`sim.room.Room` with a floor and a ceiling).

Surfaces: wall i (0 … W−1) is the vertical plane through floor-plan wall i, floor W the plane
z = floor_m (outward normal −z), ceiling W+1 the plane z = ceiling_m (+z). Reflecting across
a plane (a, n) is x ↦ (I − 2nnᵀ) x + 2 (a·n) n; an image of order k composes k of them.

* `sequence_image_maps`: every surface sequence with no surface twice in a row (paper
  §III-C's E^n), for any room; `path_visible` keeps the ones whose reflection points lie on
  their faces (the exact reference).
* `box_image_maps`: in a box, the distinct images only: per pair of parallel surfaces
  (opposite walls, floor and ceiling) the two alternating sequences of each length, combined
  over the three pairs with total order ≤ max_order — pyroomacoustics' lattice (its `ShoeBox`
  image source model), 1 + 6 + 18 = 25 up to order 2. Each is visible from every interior
  point (a box tiles space by its reflections), so no visibility test is needed.
"""

from __future__ import annotations

import itertools
import math

import torch
from rotorloc.sim.materials import Material
from rotorloc.sim.room import ImageMap, Room, path_pairs

Vec = tuple[float, ...]


def check_room3d(room: Room) -> None:
    """The 3-D fields of a Room: both heights or neither, floor below ceiling, materials per surface."""
    if (room.floor_m is None) != (room.ceiling_m is None):
        raise ValueError(f"room {room.name!r}: give both floor_m and ceiling_m (a 3-D room) or neither (2-D)")
    if room.floor_m is None:
        if room.wall_materials or room.floor_material or room.ceiling_material:
            raise ValueError(f"room {room.name!r}: materials need a 3-D room (floor_m and ceiling_m)")
        return
    f, c = room.floor_m, room.ceiling_m
    if not (math.isfinite(f) and math.isfinite(c)):
        raise ValueError(f"room {room.name!r}: floor_m = {f}, ceiling_m = {c} must be finite heights in m")
    if c <= f:
        raise ValueError(f"room {room.name!r}: ceiling_m = {c} is not above floor_m = {f}")
    for what, m in (("floor_material", room.floor_material), ("ceiling_material", room.ceiling_material)):
        if not isinstance(m, Material):
            raise ValueError(f"room {room.name!r}: {what} must be a sim.materials.Material, got {m!r}")
    if room.wall_materials is not None:
        if len(room.wall_materials) != room.n_walls:
            raise ValueError(f"room {room.name!r}: {len(room.wall_materials)} wall materials for {room.n_walls} walls")
        for i, m in enumerate(room.wall_materials):
            if not isinstance(m, Material):
                raise ValueError(f"room {room.name!r}: wall_materials[{i}] must be a Material, got {m!r}")


def surface_materials(room: Room) -> tuple[Material, ...]:
    walls = room.wall_materials or tuple(
        Material.from_reflection(g, name=f"wall {i} γ={g:g}") for i, g in enumerate(room.reflection)
    )
    return (*walls, room.floor_material, room.ceiling_material)


def surfaces(room: Room) -> list[tuple[Vec, Vec]]:
    """(a point on it, outward unit normal) per surface, 3-D."""
    out = [((a[0], a[1], room.floor_m), (n[0], n[1], 0.0)) for a, _, n in room.walls()]
    lo = room.vertices_m[0]
    out.append(((lo[0], lo[1], room.floor_m), (0.0, 0.0, -1.0)))
    out.append(((lo[0], lo[1], room.ceiling_m), (0.0, 0.0, 1.0)))
    return out


def _surface_gain(room: Room) -> list[float]:
    """Each surface's largest amplitude reflection over frequency (exact for flat materials)."""
    return [math.sqrt(1.0 - min(m.absorption)) for m in surface_materials(room)]


def _reflect(m: ImageMap, surface: int, plane: tuple[Vec, Vec], gain: float) -> ImageMap:
    """m followed by the reflection across `plane`."""
    a, n = plane
    d = len(n)
    r = [[(1.0 if i == j else 0.0) - 2 * n[i] * n[j] for j in range(d)] for i in range(d)]
    an = sum(a[i] * n[i] for i in range(d))
    mat = tuple(tuple(sum(r[i][k] * m.matrix[k][j] for k in range(d)) for j in range(d)) for i in range(d))
    off = tuple(sum(r[i][k] * m.offset[k] for k in range(d)) + 2 * an * n[i] for i in range(d))
    return ImageMap(m.walls + (surface,), mat, off, m.gain * gain)


IDENTITY_3D = ImageMap((), ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)), (0.0, 0.0, 0.0), 1.0)


def sequence_image_maps(room: Room) -> list[ImageMap]:
    planes, gains = surfaces(room), _surface_gain(room)
    maps, frontier = [IDENTITY_3D], [IDENTITY_3D]
    for _ in range(room.max_order):
        nxt = [
            _reflect(m, w, planes[w], gains[w]) for m in frontier for w in range(len(planes)) if m.walls[-1:] != (w,)
        ]
        maps.extend(nxt)
        frontier = nxt
    return maps


def box_image_maps(room: Room) -> list[ImageMap]:
    """The lattice of a box's distinct images up to max_order, the direct path first, by order."""
    planes, gains = surfaces(room), _surface_gain(room)
    w = room.n_walls
    pairs = [(0, 2), (1, 3), (w, w + 1)]  # opposite walls of the rectangle, floor and ceiling

    def along(pair: tuple[int, int], k: int) -> list[tuple[int, ...]]:
        if k == 0:
            return [()]
        p, q = pair
        return [tuple((p, q)[(i + s) % 2] for i in range(k)) for s in (0, 1)]

    maps = []
    for order in range(room.max_order + 1):
        for ks in itertools.product(range(order + 1), repeat=3):
            if sum(ks) != order:
                continue
            for seqs in itertools.product(*(along(pr, k) for pr, k in zip(pairs, ks, strict=True))):
                m = IDENTITY_3D
                for s in itertools.chain(*seqs):
                    m = _reflect(m, s, planes[s], gains[s])
                maps.append(m)
    return maps


def path_visible(room: Room, image: ImageMap, sources: torch.Tensor, receivers: torch.Tensor) -> torch.Tensor:
    """3-D `Room.path_visible`: sources (..., S, 3), receivers (..., M, 3) → (..., S, M) bool.

    Traced back from the receiver as in 2-D; a reflection point must lie on its face: within
    the wall's floor-plan segment and between floor and ceiling, or inside the floor plan."""
    src, rcv, ok = path_pairs(sources, receivers)
    if image.order == 0:
        return ok
    planes, walls2d = surfaces(room), room.walls()
    prefixes = [IDENTITY_3D]
    for s in image.walls:
        prefixes.append(_reflect(prefixes[-1], s, planes[s], 1.0))
    kw = {"dtype": src.dtype, "device": src.device}
    point = rcv
    for k in range(image.order, 0, -1):
        m, surface = prefixes[k], image.walls[k - 1]
        img = src @ torch.tensor(m.matrix, **kw).T + torch.tensor(m.offset, **kw)
        a_t, n_t = torch.tensor(planes[surface][0], **kw), torch.tensor(planes[surface][1], **kw)
        s_p = ((point - a_t) * n_t).sum(-1)  # < 0: receiver side (inside)
        s_i = ((img - a_t) * n_t).sum(-1)  # > 0: image behind the surface
        ok &= (s_p < 0) & (s_i > 0)
        u = s_p / (s_p - s_i).clamp_max(-1e-300)
        hit = point + u[..., None] * (img - point)
        if surface < room.n_walls:
            a, b, _ = walls2d[surface]
            wall_vec = torch.tensor((b[0] - a[0], b[1] - a[1]), **kw)
            w = ((hit[..., :2] - torch.tensor(a, **kw)) * wall_vec).sum(-1) / (wall_vec * wall_vec).sum()
            ok &= (w >= 0) & (w <= 1) & (hit[..., 2] >= room.floor_m) & (hit[..., 2] <= room.ceiling_m)
        else:
            n2, an = room._wall_planes(src.dtype, src.device)
            ok &= ((an - hit[..., :2] @ n2) >= 0).all(-1)
        point = hit
    return ok
