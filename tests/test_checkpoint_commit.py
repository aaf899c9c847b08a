"""Checkpoints on a crash or a full disk: a kill at any step of the commit
leaves the previous or the new checkpoint complete; a full disk is a clear error that
leaves the previous one the latest; training finds a full disk before its first epoch."""

from __future__ import annotations

import errno
import os
from pathlib import Path

import pytest
import torch
from rotorloc.models.neural import checkpoint as ckpt
from rotorloc.models.neural.checkpoint import CheckpointError, read_checkpoint, save_checkpoint
from rotorloc.models.neural.config import load_train_config
from rotorloc.models.neural.train import train


class Killed(BaseException):
    """The process dying at that instant: no handler of ours runs."""


def _save(d: Path, epoch: int) -> None:
    save_checkpoint(d, {"model/w": torch.full((256,), float(epoch))}, {"epoch": epoch})


@pytest.mark.parametrize("kill_at", [1, 2, 3])
def test_a_kill_at_any_rename_leaves_a_complete_checkpoint(tmp_path, monkeypatch, kill_at):
    _save(tmp_path, 1)
    calls = {"n": 0}
    real = os.replace

    def replace(src, dst):
        calls["n"] += 1
        if calls["n"] == kill_at:
            raise Killed
        real(src, dst)

    monkeypatch.setattr(ckpt.os, "replace", replace)
    with pytest.raises(Killed):
        _save(tmp_path, 2)
    monkeypatch.setattr(ckpt.os, "replace", real)
    tensors, meta = read_checkpoint(tmp_path)  # never "corrupt"
    epoch = meta["epoch"]
    assert epoch == (1 if kill_at <= 2 else 2)  # the JSON's rename (2nd) is the commit
    assert torch.equal(tensors["model/w"], torch.full((256,), float(epoch)))
    _save(tmp_path, 3)  # the next save cleans what the killed one left
    assert read_checkpoint(tmp_path)[1]["epoch"] == 3
    assert sorted(p.name for p in tmp_path.iterdir() if "tmp" in p.name or "link" in p.name) == []
    assert len(list(tmp_path.glob("checkpoint-*.safetensors"))) == 1


def test_a_full_disk_is_a_clear_error_and_the_previous_checkpoint_stays_the_latest(tmp_path, monkeypatch):
    _save(tmp_path, 1)

    def full(tensors, path, *a, **k):
        Path(path).write_bytes(b"\0" * 100)  # a partial file, then the disk is full
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(ckpt, "save_file", full)
    with pytest.raises(CheckpointError, match="not written .No space left on device.: the previous one"):
        _save(tmp_path, 2)
    assert read_checkpoint(tmp_path)[1]["epoch"] == 1
    assert [p.name for p in tmp_path.iterdir() if ".tmp" in p.name] == []


def test_training_refuses_a_disk_without_room_for_a_checkpoint_before_the_first_epoch(tmp_path, monkeypatch):
    usage = ckpt.shutil.disk_usage(tmp_path)
    monkeypatch.setattr(ckpt.shutil, "disk_usage", lambda p: usage._replace(free=1 << 20))  # 1 MB left
    with pytest.raises(CheckpointError, match=r"1\.0 MB free on its disk, checkpoints need"):
        train(load_train_config("configs/train/tiny.toml"), tmp_path / "run", progress=False, max_epochs=1)
    assert not (tmp_path / "run" / "metrics.jsonl").exists()  # no epoch was run
