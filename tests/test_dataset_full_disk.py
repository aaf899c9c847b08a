"""The dataset writer on a full disk and after a kill. The full disk is a
file-size limit (RLIMIT_FSIZE) on a real `rotorloc sim dataset` process: writes past it
fail with EFBIG as they would with ENOSPC."""

from __future__ import annotations

import resource
import signal
import subprocess
import sys

import h5py
import numpy as np
import torch
from rotorloc.sim.config import load_scene
from rotorloc.sim.dataset import GridSpec, pose_grid, remove_stale_tmp, write_shards

LIMIT_BYTES = 200_000  # a shard of 16 windows × 8 mics × 1025 float32 is 525 kB


def _limited() -> None:
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # an OSError instead of the signal's kill
    resource.setrlimit(resource.RLIMIT_FSIZE, (LIMIT_BYTES, LIMIT_BYTES))


def test_a_full_disk_is_a_clear_error_and_a_non_zero_exit_not_a_crash(tmp_path):
    out = tmp_path / "ds.h5"
    cmd = [sys.executable, "-m", "rotorloc.companion.cli", "sim", "dataset", "--out", str(out)]
    cmd += ["--grid", "2", "--azimuths", "4", "--shard-size", "16"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, preexec_fn=_limited)
    assert proc.returncode == 1, (proc.returncode, proc.stderr[-2000:])  # not 139 (SIGSEGV)
    assert "cannot write" in proc.stderr and "shard-00000-of-00001.h5" in proc.stderr
    assert "File too large" in proc.stderr or "No space left" in proc.stderr
    left = sorted(p.name for p in tmp_path.rglob("*") if p.is_file())
    assert left == [], left  # no partial shard, no temporary file, no dataset


def test_temporary_files_of_killed_writers_are_removed(tmp_path):
    scene = load_scene(None)
    poses = pose_grid(scene, GridSpec(n_side=2, n_azimuth=1))
    out = tmp_path / "ds.h5"
    shards = out.with_name("ds.h5.shards")
    shards.mkdir()
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = shards / f"shard-00000-of-00001.h5.tmp{dead.pid}"
    stale.write_bytes(b"half a shard")
    (shards / "notes.tmpfile").write_text("not ours")  # no pid: left alone
    written = write_shards(scene, poses, out, None, shard_size=16, dtype=torch.float32, progress=False)
    assert not stale.exists() and (shards / "notes.tmpfile").exists()
    assert [p.name for p in written] == ["shard-00000-of-00001.h5"]
    assert remove_stale_tmp(shards) == []
    with h5py.File(written[0], "r") as f:
        assert f["signals"].shape == (4, 8, 1025) and np.all(np.isfinite(f["signals"][()]))
