"""The paper's pose grid as HDF5 datasets: sharded, resumable, mergeable, readable.

Layout of a dataset file (and of each shard):
  signals (N, M, T) float32/64   microphone signals at the model rate
  poses   (N, 3)    float64      x_m, y_m, azimuth_rad
  phases  (R, Np)   float64      rotor phase samples over one period (the modulation)
  source/{positions_m, amplitude, phase_rad, harmonics}  the source model used
  attrs: config (JSON of the scene), modulation, grid, created, rotorloc_version
Shards are written as `<out>.shards/shard-KKKKK-of-NNNNN.h5` via a temporary file and an
atomic rename, so a shard file exists only when complete: an interrupted run restarts
where it stopped, and independent workers (one per `torchrun` rank or batch-array task,
`--rank/--world-size` or $RANK/$WORLD_SIZE) take shards k ≡ rank (mod world size).

A full disk (h5py's errno 28 ended in a segfault) is a `DatasetWriteError`
naming the file: a shard is built in memory and written with plain file I/O (fsync, then
the rename), so a failed write is an ordinary OSError and its temporary file is removed;
the merge checks the free space first. Temporary files of killed writers
(`*.tmp<pid>` whose process is gone) are removed when a writer starts.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np
import torch
from rotorloc.sim.scene import Scene
from rotorloc.sim.synthesis import synthesize

DATASET_FORMAT = "rotorloc-poses-1"


@dataclass(frozen=True)
class GridSpec:
    n_side: int = 63
    n_azimuth: int = 64
    margin_m: float = 0.93  # keep-out from the walls (paper §VIII-B)


def pose_grid(scene: Scene, spec: GridSpec) -> np.ndarray:
    """(N, 3) poses: positions on an n_side² grid inside the room's bounding box at
    `margin_m` from its edges, position-major, azimuths 2πj/n_azimuth; positions whose
    body would leave the room are dropped (in a 3-D room: its floor plan, no height)."""
    v = np.array(scene.room.vertices_m)
    lo, hi = v.min(0) + spec.margin_m, v.max(0) - spec.margin_m
    if (hi <= lo).any():
        raise ValueError(f"margin {spec.margin_m} m leaves no room for positions in {scene.room.name!r}")
    xs, ys = np.linspace(lo[0], hi[0], spec.n_side), np.linspace(lo[1], hi[1], spec.n_side)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    pos = np.stack([gx.ravel(), gy.ravel()], -1)
    pos = pos[scene.room.in_plan(torch.tensor(pos), margin_m=spec.margin_m - 1e-9).numpy()]  # keep the border
    az = 2 * np.pi * np.arange(spec.n_azimuth) / spec.n_azimuth
    poses = np.concatenate([np.repeat(pos, len(az), 0), np.tile(az, len(pos))[:, None]], -1)
    return poses


class DatasetWriteError(RuntimeError):
    """A dataset file could not be written (disk full, permissions); nothing partial is left."""


def _failed(path: Path, tmp: Path, exc: OSError) -> DatasetWriteError:
    tmp.unlink(missing_ok=True)
    return DatasetWriteError(f"cannot write {path}: {exc.strerror or exc} (errno {exc.errno}); nothing was left")


def remove_stale_tmp(directory: Path) -> list[Path]:
    """Remove `*.tmp<pid>` files in `directory` whose writer process no longer exists."""
    removed = []
    for p in directory.glob("*.tmp*"):
        pid = p.name.rsplit(".tmp", 1)[1]
        if not pid.isdigit() or int(pid) == os.getpid():
            continue
        try:
            os.kill(int(pid), 0)
        except ProcessLookupError:
            p.unlink(missing_ok=True)
            removed.append(p)
        except PermissionError:  # alive, another user's
            pass
    return removed


def _write(
    path: Path, signals: np.ndarray, poses: np.ndarray, phases: np.ndarray | None, scene: Scene, meta: dict
) -> None:
    from rotorloc.sim.config import scene_to_dict

    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    buf = io.BytesIO()
    with h5py.File(buf, "w") as f:
        f.create_dataset("signals", data=signals, chunks=(min(256, max(1, len(signals))), *signals.shape[1:]))
        f.create_dataset("poses", data=poses)
        f.create_dataset(
            "phases", data=np.zeros((scene.drone.n_rotors, scene.period_samples)) if phases is None else phases
        )
        src = f.create_group("source")
        src.create_dataset("positions_m", data=scene.sources.positions_m)
        src.create_dataset("amplitude", data=scene.sources.amplitude)
        src.create_dataset("phase_rad", data=scene.sources.phase_rad)
        src.create_dataset("harmonics", data=np.asarray(scene.sources.harmonics))
        f.attrs["format"] = DATASET_FORMAT
        f.attrs["config"] = json.dumps(scene_to_dict(scene))
        for k, v in meta.items():
            f.attrs[k] = v if isinstance(v, (str, int, float)) else json.dumps(v)
    try:
        with tmp.open("wb") as out:
            out.write(buf.getbuffer())
            out.flush()
            os.fsync(out.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        raise _failed(path, tmp, exc) from None


def shard_paths(out: Path, n_shards: int) -> list[Path]:
    d = out.with_name(out.name + ".shards")
    return [d / f"shard-{k:05d}-of-{n_shards:05d}.h5" for k in range(n_shards)]


def write_shards(
    scene: Scene,
    poses: np.ndarray,
    out: Path,
    phases: torch.Tensor | None = None,
    shard_size: int = 4096,
    rank: int = 0,
    world_size: int = 1,
    dtype=torch.float32,
    meta: dict | None = None,
    progress: bool = True,
    compiled: bool = False,
    grid: GridSpec | None = None,
) -> list[Path]:
    """Write this worker's missing shards; returns the paths it wrote (`compiled`: see `Scene.tensors`).

    With `grid` (the poses are `pose_grid(scene, grid)`) in a rectangular first-order room,
    the signals come from `sim.grid_synthesis.GridSynthesizer` (the same sums, separated by wall).
    """
    from tqdm import tqdm

    if not (0 <= rank < world_size):
        raise ValueError(f"rank {rank} must be in [0, world_size = {world_size})")
    n_shards = -(-len(poses) // shard_size)
    paths = shard_paths(out, n_shards)
    paths[0].parent.mkdir(parents=True, exist_ok=True)
    remove_stale_tmp(paths[0].parent)
    mine = [k for k in range(n_shards) if k % world_size == rank and not paths[k].exists()]
    st = scene.tensors(dtype, compiled=compiled)
    ph = None if phases is None else phases.to(dtype)
    separable = None
    if grid is not None and scene.room.is_rectangle and scene.room.max_order == 1 and mine:
        from rotorloc.sim.grid_synthesis import GridSynthesizer

        xs, ys, az = (np.unique(poses[:, i]) for i in range(3))
        if len(xs) * len(ys) * len(az) == len(poses):
            separable = GridSynthesizer(scene, xs, ys, az, ph, dtype, compiled)
    written = []
    for k in tqdm(mine, desc=f"shards (rank {rank})", disable=not progress, unit="shard"):
        sl = slice(k * shard_size, (k + 1) * shard_size)
        with torch.no_grad():
            if separable is not None:
                sig = separable.signals(*separable.indices_of(np.arange(len(poses))[sl]))
            else:
                sig = synthesize(st, torch.as_tensor(poses[sl], dtype=dtype), ph, chunk=128)
        _write(
            paths[k],
            sig.numpy(),
            poses[sl],
            None if phases is None else phases.double().numpy(),
            scene,
            {**(meta or {}), "shard": k, "n_shards": n_shards},
        )
        written.append(paths[k])
    return written


def merge_shards(out: Path, n_shards: int) -> Path:
    """Concatenate complete shards into `out` (error listing the missing ones)."""
    paths = shard_paths(out, n_shards)
    missing = [p.name for p in paths if not p.exists()]
    if missing:
        raise FileNotFoundError(f"cannot merge {out}: {len(missing)} shard(s) missing, e.g. {missing[:3]}")
    with h5py.File(paths[0], "r") as f0:
        m, t = f0["signals"].shape[1:]
        dt = f0["signals"].dtype
        attrs = dict(f0.attrs)
        phases = f0["phases"][()]
        src = {k: f0["source"][k][()] for k in f0["source"]}
    total = 0
    for p in paths:
        with h5py.File(p, "r") as f:
            total += f["poses"].shape[0]
    tmp = out.with_name(out.name + f".tmp{os.getpid()}")
    out.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_tmp(out.parent)
    need = sum(p.stat().st_size for p in paths)
    free = shutil.disk_usage(out.parent).free
    if free < need:
        raise DatasetWriteError(f"cannot write {out}: {free / 1e6:.0f} MB free, the merge needs {need / 1e6:.0f} MB")
    try:
        _merge_into(tmp, paths, total, m, t, dt, phases, src, attrs)
        os.replace(tmp, out)
    except OSError as exc:
        raise _failed(out, tmp, exc) from None
    return out


def _merge_into(tmp: Path, paths: list[Path], total: int, m: int, t: int, dt, phases, src: dict, attrs: dict) -> None:
    with h5py.File(tmp, "w") as g:
        sig = g.create_dataset("signals", (total, m, t), dtype=dt, chunks=(min(256, total), m, t))
        pos = g.create_dataset("poses", (total, 3), dtype=np.float64)
        g.create_dataset("phases", data=phases)
        sg = g.create_group("source")
        for k, v in src.items():
            sg.create_dataset(k, data=v)
        i = 0
        for p in paths:
            with h5py.File(p, "r") as f:
                n = f["poses"].shape[0]
                sig[i : i + n] = f["signals"][()]
                pos[i : i + n] = f["poses"][()]
                i += n
        for k, v in attrs.items():
            if k not in ("shard", "n_shards"):
                g.attrs[k] = v


class PoseDataset(torch.utils.data.Dataset):
    """Read a merged dataset (or one shard): item i → (signals (M, T), pose (3,))."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        if not self.path.exists():
            raise FileNotFoundError(f"dataset {self.path} does not exist")
        try:
            with h5py.File(self.path, "r") as f:
                if f.attrs.get("format") != DATASET_FORMAT:
                    raise ValueError(
                        f"{self.path}: not a rotorloc pose dataset (format attr {f.attrs.get('format')!r})"
                    )
                self.poses = f["poses"][()]
                self.phases = f["phases"][()]
                self.config = json.loads(f.attrs["config"])
                self.meta = {k: f.attrs[k] for k in f.attrs if k not in ("config",)}
        except OSError as exc:
            raise ValueError(f"{self.path}: not a readable HDF5 file ({exc})") from exc
        self._file = None

    def __len__(self) -> int:
        return len(self.poses)

    def __getitem__(self, i):
        if self._file is None:  # opened lazily, once per worker process
            self._file = h5py.File(self.path, "r")
        return torch.from_numpy(self._file["signals"][i]), torch.from_numpy(self.poses[i])


def dataset_command(args: argparse.Namespace) -> int:
    from rotorloc.sim.config import load_scene

    scene = load_scene(args.config)
    spec = GridSpec(n_side=args.grid, n_azimuth=args.azimuths)
    poses = pose_grid(scene, spec)
    out = Path(args.out)
    n_shards = -(-len(poses) // args.shard_size)
    if args.merge:
        try:
            merge_shards(out, n_shards)
        except DatasetWriteError as exc:
            print(f"rotorloc sim dataset: error: {exc}", file=sys.stderr)
            return 1
        print(f"merged {n_shards} shards into {out}")
        return 0
    rank = args.rank if args.rank is not None else int(os.environ.get("RANK", 0))
    world = args.world_size if args.world_size is not None else int(os.environ.get("WORLD_SIZE", 1))
    phases = modulation_phases(args.modulation, scene)
    t0 = time.perf_counter()
    dtype = torch.float32 if args.dtype == "float32" else torch.float64
    meta = {
        "modulation": args.modulation,
        "grid": {"n_side": spec.n_side, "n_azimuth": spec.n_azimuth, "margin_m": spec.margin_m},
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    try:
        written = write_shards(
            scene, poses, out, phases, args.shard_size, rank, world, dtype, meta, compiled=args.compile, grid=spec
        )
    except DatasetWriteError as exc:
        print(f"rotorloc sim dataset: error: {exc}", file=sys.stderr)
        return 1
    print(f"rank {rank}/{world}: wrote {len(written)} shard(s) of {n_shards} in {time.perf_counter() - t0:.1f} s")
    if world == 1:
        try:
            merge_shards(out, n_shards)
        except DatasetWriteError as exc:
            print(f"rotorloc sim dataset: error: {exc}", file=sys.stderr)
            return 1
        print(f"wrote {out}: {len(poses)} poses")
    return 0


def modulation_phases(name: str, scene: Scene) -> torch.Tensor | None:
    """Rotor phase samples (R, N) for a modulation preset name or plan file; None = constant."""
    if name in ("constant", "none"):
        return None
    from rotorloc.sim.phase_plan import PhasePlan
    from rotorloc.sim.presets import PRESETS, preset

    if name in PRESETS:
        return preset(name).phase_samples(scene.period_samples)
    if Path(name).exists():
        return PhasePlan.load(name).phase_samples(scene.period_samples)
    raise ValueError(f"modulation {name!r} is neither a preset ({', '.join(sorted(PRESETS))}) nor a plan file")
