"""Setups described in small TOML files: drone, microphones, room, source model, medium.

`load_scene(path_or_name)` reads a file, or a shipped setup by name (`reference`,
`scaled-0.5`, … — see `shipped_setups()`). Every error names the offending field.
"""

from __future__ import annotations

import math
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

from rotorloc.sim.constants import MIC_COUNT, MIC_RING_RADIUS_M, SPEED_OF_SOUND_M_S
from rotorloc.sim.geometry import Drone, MicArray
from rotorloc.sim.room import Room
from rotorloc.sim.scene import Scene
from rotorloc.sim.sources import SourceModel, default_source_model, load_authors_npz

_SECTIONS = {"medium", "drone", "mics", "room", "sources", "name", "description"}


class ConfigError(ValueError):
    """A setup file is malformed; the message names the field."""


def shipped_setups() -> list[str]:
    root = resources.files("rotorloc.sim") / "data" / "setups"
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".toml"))


def _resolve(path_or_name: str | Path) -> Path:
    p = Path(path_or_name)
    if p.exists():
        return p
    if str(path_or_name) in shipped_setups():
        with resources.as_file(resources.files("rotorloc.sim") / "data" / "setups" / f"{path_or_name}.toml") as q:
            return Path(q)
    raise FileNotFoundError(
        f"setup {path_or_name!r}: no such file, and not a shipped setup ({', '.join(shipped_setups())})"
    )


def _get(table: dict, key: str, where: str, kind: type | tuple, default: Any = ...):
    if key not in table:
        if default is ...:
            raise ConfigError(f"{where}.{key}: missing (required)")
        return default
    value = table[key]
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if not isinstance(value, kind) or isinstance(value, bool) and kind is not bool:
        names = kind.__name__ if isinstance(kind, type) else " or ".join(k.__name__ for k in kind)
        raise ConfigError(f"{where}.{key}: expected {names}, got {type(value).__name__} {value!r}")
    if isinstance(value, float) and not math.isfinite(value):
        raise ConfigError(f"{where}.{key}: must be finite, got {value}")
    return value


def _points(value: Any, where: str) -> tuple[tuple[float, float], ...]:
    if not isinstance(value, list) or not value:
        raise ConfigError(f"{where}: expected a non-empty list of [x, y] pairs in m")
    out = []
    for i, p in enumerate(value):
        if not (
            isinstance(p, list)
            and len(p) == 2
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in p)
        ):
            raise ConfigError(f"{where}[{i}]: expected [x, y] (two numbers in m), got {p!r}")
        out.append((float(p[0]), float(p[1])))
    return tuple(out)


def _unknown(table: dict, allowed: set[str], where: str) -> None:
    extra = sorted(set(table) - allowed)
    if extra:
        raise ConfigError(f"{where}: unknown field(s) {extra}; allowed: {sorted(allowed)}")


_ROOM_3D = {"floor_m", "ceiling_m", "floor_material", "ceiling_material", "wall_material"}


def room_from_table(t: dict, where: str = "room") -> Room:
    """A room from its table; `floor_m` and `ceiling_m` (with `floor_material`, `ceiling_material`
    and optionally `wall_material`, see `sim.materials.material_from_spec`) extrude it to 3-D."""
    room = _plan_from_table({k: v for k, v in t.items() if k not in _ROOM_3D}, where)
    if not any(k in t for k in _ROOM_3D):
        return room
    from rotorloc.sim.materials import material_from_spec

    try:
        for key in ("floor_m", "ceiling_m", "floor_material", "ceiling_material"):
            if key not in t:
                raise ConfigError(f"{where}.{key}: missing (a 3-D room needs floor_m, ceiling_m and both materials)")
        walls = t.get("wall_material")
        if isinstance(walls, list) and walls and not isinstance(walls[0], (int, float)):
            walls = tuple(material_from_spec(w, f"{where}.wall_material[{i}]") for i, w in enumerate(walls))
        elif walls is not None:
            walls = material_from_spec(walls, f"{where}.wall_material")
        return room.extruded(
            _get(t, "floor_m", where, float),
            _get(t, "ceiling_m", where, float),
            material_from_spec(t["floor_material"], f"{where}.floor_material"),
            material_from_spec(t["ceiling_material"], f"{where}.ceiling_material"),
            walls,
        )
    except ConfigError:
        raise
    except ValueError as exc:
        raise ConfigError(f"{where}: {exc}") from exc


def _plan_from_table(t: dict, where: str) -> Room:
    kind = _get(t, "kind", where, str, "rectangle")
    gamma = _get(t, "gamma", where, float, 0.5)
    order = _get(t, "max_order", where, int, 1)
    common = {"kind", "gamma", "max_order", "name"}
    try:
        if kind == "rectangle":
            _unknown(t, common | {"width_m", "height_m"}, where)
            return Room.rectangle(
                _get(t, "width_m", where, float, 5.0), _get(t, "height_m", where, float, 5.0), gamma, order
            )
        if kind == "scaled":
            _unknown(t, common | {"area_factor", "side_m"}, where)
            return Room.scaled(_get(t, "area_factor", where, float), _get(t, "side_m", where, float, 5.0), gamma, order)
        if kind == "aspect":
            _unknown(t, common | {"ratio", "side_m"}, where)
            return Room.aspect(_get(t, "ratio", where, float), _get(t, "side_m", where, float, 5.0), gamma, order)
        if kind == "sheared":
            _unknown(t, common | {"angle_deg", "side_m"}, where)
            return Room.sheared(_get(t, "angle_deg", where, float), _get(t, "side_m", where, float, 5.0), gamma, order)
        if kind == "polygon":
            _unknown(t, common | {"vertices_m", "reflection"}, where)
            verts = _points(_get(t, "vertices_m", where, list), f"{where}.vertices_m")
            refl = t.get("reflection", [gamma] * len(verts))
            if not isinstance(refl, list) or not all(isinstance(v, (int, float)) for v in refl):
                raise ConfigError(f"{where}.reflection: expected a list of numbers (one γ per wall)")
            return Room(verts, tuple(float(v) for v in refl), order, _get(t, "name", where, str, "polygon"))
    except ConfigError:
        raise
    except ValueError as exc:
        raise ConfigError(f"{where}: {exc}") from exc
    raise ConfigError(f"{where}.kind: {kind!r} is not one of rectangle, scaled, aspect, sheared, polygon")


def scene_from_dict(d: dict, base_dir: Path | None = None) -> Scene:
    _unknown(d, _SECTIONS, "setup")
    for sec in ("medium", "drone", "mics", "room", "sources"):
        if sec in d and not isinstance(d[sec], dict):
            raise ConfigError(f"{sec}: expected a table [{sec}]")
    medium = d.get("medium", {})
    _unknown(medium, {"speed_of_sound_m_s"}, "medium")
    c = _get(medium, "speed_of_sound_m_s", "medium", float, SPEED_OF_SOUND_M_S)

    dt = d.get("drone", {})
    _unknown(dt, {"rotor_centres_m", "spin", "shaft_rate_rad_s", "rotor_radius_m"}, "drone")
    ref = Drone()
    try:
        drone = Drone(
            rotor_centres_m=_points(dt["rotor_centres_m"], "drone.rotor_centres_m")
            if "rotor_centres_m" in dt
            else ref.rotor_centres_m,
            spin=tuple(_get(dt, "spin", "drone", list, list(ref.spin))),
            shaft_rate_rad_s=_get(dt, "shaft_rate_rad_s", "drone", float, ref.shaft_rate_rad_s),
            rotor_radius_m=_get(dt, "rotor_radius_m", "drone", float, ref.rotor_radius_m),
        )
    except ConfigError:
        raise
    except ValueError as exc:
        raise ConfigError(str(exc)) from exc

    mt = d.get("mics", {})
    _unknown(mt, {"count", "radius_m", "offset_deg", "positions_m", "height_above_rotors_m"}, "mics")
    height = _get(mt, "height_above_rotors_m", "mics", float, 0.0)
    if "positions_m" in mt:
        mics = MicArray(_points(mt["positions_m"], "mics.positions_m"), height)
    else:
        count = _get(mt, "count", "mics", int, MIC_COUNT)
        if count < 1:
            raise ConfigError(f"mics.count: must be ≥ 1, got {count}")
        mics = MicArray.ring(
            count,
            _get(mt, "radius_m", "mics", float, MIC_RING_RADIUS_M),
            math.radians(_get(mt, "offset_deg", "mics", float, 0.0)),
            height,
        )

    room = room_from_table(d.get("room", {}))

    sv = d.get("sources", {})
    _unknown(sv, {"model", "path"}, "sources")
    kind = _get(sv, "model", "sources", str, "default")
    if kind == "default":
        sources = default_source_model()
    elif kind in ("authors_npz", "file"):
        raw = Path(_get(sv, "path", "sources", str))
        path = raw if raw.is_absolute() or base_dir is None else base_dir / raw
        try:
            sources = load_authors_npz(path) if kind == "authors_npz" else SourceModel.load(path)
        except (ValueError, FileNotFoundError) as exc:
            raise ConfigError(f"sources.path: {exc}") from exc
    else:
        raise ConfigError(f"sources.model: {kind!r} is not one of default, authors_npz, file")
    try:
        return Scene(drone=drone, mics=mics, room=room, sources=sources, speed_of_sound_m_s=c)
    except ValueError as exc:
        raise ConfigError(str(exc)) from exc


def load_scene(path_or_name: str | Path | None = None) -> Scene:
    """A Scene from a TOML file or shipped setup name; None = the reference setup."""
    if path_or_name is None:
        path_or_name = "reference"
    path = _resolve(path_or_name)
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from exc
    try:
        return scene_from_dict(data, path.parent)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from exc


def scene_to_dict(scene: Scene) -> dict:
    """A JSON/TOML-ready description of a Scene (the inverse of `scene_from_dict`, except
    that the source model is described by name and provenance, not by its arrays)."""
    room = scene.room
    room_d = {
        "kind": "polygon",
        "name": room.name,
        "vertices_m": [list(v) for v in room.vertices_m],
        "reflection": list(room.reflection),
        "max_order": room.max_order,
    }
    if room.is_3d:
        mats = room.surface_materials()
        room_d.update(
            floor_m=room.floor_m,
            ceiling_m=room.ceiling_m,
            wall_material=[list(m.absorption) for m in mats[: room.n_walls]],
            floor_material=list(mats[-2].absorption),
            ceiling_material=list(mats[-1].absorption),
        )
    mics_d = {"positions_m": [list(p) for p in scene.mics.positions_m]}
    if scene.mics.height_above_rotors_m:
        mics_d["height_above_rotors_m"] = scene.mics.height_above_rotors_m
    return {
        "medium": {"speed_of_sound_m_s": scene.speed_of_sound_m_s},
        "drone": {
            "rotor_centres_m": [list(c) for c in scene.drone.rotor_centres_m],
            "spin": list(scene.drone.spin),
            "shaft_rate_rad_s": scene.drone.shaft_rate_rad_s,
            "rotor_radius_m": scene.drone.rotor_radius_m,
        },
        "mics": mics_d,
        "room": room_d,
        "sources": {"name": scene.sources.name, "provenance": scene.sources.provenance},
        "sampling": {"samples_per_rev": scene.samples_per_rev, "period_revs": scene.period_revs},
    }
