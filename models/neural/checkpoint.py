"""Checkpoints as safetensors (tensors) + JSON (config, progress, checksum) — never pickle.

    <dir>/checkpoint.safetensors   model/…, plan/beta, plan/offset, optim/<group>/<i>/…, rng/…
    <dir>/checkpoint.json          {"format", "config", "epoch", "step", "sha256", "optim", …}

Loading verifies the SHA-256 of the tensor file (a truncated or altered file is reported
as corrupt, not half-loaded), that the stored network config equals the expected one
(field by field), and that every tensor has the expected name and shape.

The commit is atomic (replacing the two files one after the other left a kill
between them with a JSON whose checksum matched neither tensor file). The tensors go to
an immutable, content-named `checkpoint-<sha>.safetensors`, fsynced; then the JSON, which
names that file (`"tensors"`), is written to a temporary name, fsynced and renamed over
`checkpoint.json` — that rename is the commit, the directory is fsynced after it. Only then
is `checkpoint.safetensors` pointed at the same file (a hard link renamed into place, for
readers of the plain name) and older content-named files removed. A kill at any point
leaves the previous or the new checkpoint complete. A full disk is a `CheckpointError`
and leaves the previous checkpoint as the latest.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

FORMAT = "rotorloc.neural.checkpoint/1"
TENSORS = "checkpoint.safetensors"
META = "checkpoint.json"
FREE_MARGIN_BYTES = 16 << 20  # the JSON, the training log, the exported plan


class CheckpointError(ValueError):
    """A checkpoint that cannot be used; the message says which file and why."""


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def optimizer_tensors(opt: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """Flatten an optimizer state into named tensors plus JSON-able scalars."""
    sd = opt.state_dict()
    tensors: dict[str, torch.Tensor] = {}
    scalars: dict[str, Any] = {"param_groups": sd["param_groups"], "state": {}}
    for idx, state in sd["state"].items():
        for key, value in state.items():
            if torch.is_tensor(value):
                tensors[f"optim/{idx}/{key}"] = value.detach().clone().contiguous()
            else:
                scalars["state"].setdefault(str(idx), {})[key] = value
    return tensors, scalars


def load_optimizer(opt: torch.optim.Optimizer, tensors: dict[str, torch.Tensor], scalars: dict) -> None:
    state: dict[int, dict[str, Any]] = {}
    for name, value in tensors.items():
        if name.startswith("optim/"):
            _, idx, key = name.split("/", 2)
            state.setdefault(int(idx), {})[key] = value
    for idx, extra in scalars.get("state", {}).items():
        state.setdefault(int(idx), {}).update(extra)
    opt.load_state_dict({"state": state, "param_groups": scalars["param_groups"]})


def _fsync_file(path: Path) -> None:
    with path.open("rb+") as f:
        os.fsync(f.fileno())


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def checkpoint_bytes(tensors: dict[str, torch.Tensor]) -> int:
    """Size of the tensor file for these tensors (data; the header is ≪ 1 %)."""
    return sum(t.numel() * t.element_size() for t in tensors.values())


def ensure_free_space(directory: Path, checkpoint_nbytes: int) -> None:
    """CheckpointError unless `directory`'s disk holds two checkpoints of this size (the new
    one is written beside the previous) plus a margin: found before training, not an epoch in."""
    directory.mkdir(parents=True, exist_ok=True)
    need = 2 * checkpoint_nbytes + FREE_MARGIN_BYTES
    free = shutil.disk_usage(directory).free
    if free < need:
        raise CheckpointError(
            f"{directory}: {free / 1e6:.1f} MB free on its disk, checkpoints need {need / 1e6:.1f} MB "
            f"(2 × {checkpoint_nbytes / 1e6:.1f} MB + margin): free space or choose another --out"
        )


def save_checkpoint(directory: str | Path, tensors: dict[str, torch.Tensor], meta: dict[str, Any]) -> Path:
    """Commit a checkpoint atomically (module docstring); returns the JSON path."""
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    tmp = out / f"{TENSORS}.tmp{os.getpid()}"
    tmp_meta = out / f"{META}.tmp{os.getpid()}"
    try:
        save_file({k: v.detach().cpu().contiguous() for k, v in tensors.items()}, str(tmp))
        _fsync_file(tmp)
        digest = _sha256(tmp)
        named = f"checkpoint-{digest[:16]}.safetensors"
        os.replace(tmp, out / named)
        meta = {
            "format": FORMAT,
            **meta,
            "sha256": digest,
            "tensors": named,
            "shapes": {k: list(v.shape) for k, v in tensors.items()},
        }
        with tmp_meta.open("w") as f:
            f.write(json.dumps(meta, indent=1))
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp_meta, out / META)  # the commit
        _fsync_dir(out)
    except OSError as exc:
        for p in (tmp, tmp_meta):
            p.unlink(missing_ok=True)
        raise CheckpointError(
            f"checkpoint {out} not written ({exc.strerror or exc}): the previous one is still the latest"
        ) from None
    # For readers of the plain name; a kill here is harmless (the JSON names its file).
    link = out / f"{TENSORS}.link{os.getpid()}"
    link.unlink(missing_ok=True)
    os.link(out / named, link)
    os.replace(link, out / TENSORS)
    for old in out.glob("checkpoint-*.safetensors"):
        if old.name != named:
            old.unlink(missing_ok=True)
    for stale in [*out.glob(f"{TENSORS}.tmp*"), *out.glob(f"{META}.tmp*"), *out.glob(f"{TENSORS}.link*")]:
        stale.unlink(missing_ok=True)  # left by a killed writer
    _fsync_dir(out)
    return out / META


def read_checkpoint(directory: str | Path) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """(tensors, meta) after checking format and checksum; CheckpointError otherwise."""
    d = Path(directory)
    meta_path = d / META
    if not meta_path.exists():
        raise CheckpointError(f"checkpoint {d}: {META} is missing")
    if not (d / TENSORS).exists() and not any(d.glob("checkpoint-*.safetensors")):
        raise CheckpointError(f"checkpoint {d}: {TENSORS} is missing")
    try:
        meta = json.loads(meta_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise CheckpointError(f"checkpoint {meta_path} is not valid JSON ({exc})") from None
    # The file the JSON committed to (older checkpoints: the plain name).
    named = meta.get("tensors") if isinstance(meta, dict) else None
    tensor_path = d / named if isinstance(named, str) and (d / named).exists() else d / TENSORS
    if not tensor_path.exists():
        raise CheckpointError(f"checkpoint {d}: {TENSORS} is missing")
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        got = meta.get("format") if isinstance(meta, dict) else type(meta).__name__
        raise CheckpointError(f"checkpoint {meta_path}: format {got!r}, expected {FORMAT!r}")
    digest = _sha256(tensor_path)
    if digest != meta.get("sha256"):
        raise CheckpointError(
            f"checkpoint {tensor_path} is corrupt: SHA-256 {digest[:12]}… "
            f"does not match {str(meta.get('sha256'))[:12]}… in {META}"
        )
    try:
        tensors = load_file(str(tensor_path))
    except (SafetensorError, OSError) as exc:
        raise CheckpointError(f"checkpoint {tensor_path} cannot be read ({exc})") from None
    return tensors, meta


def check_config(stored: dict[str, Any], expected: dict[str, Any], what: str, where: str) -> None:
    """CheckpointError naming every field where the stored config differs from `expected`."""
    diffs = [
        f"{k}: checkpoint {stored.get(k)!r} ≠ expected {expected.get(k)!r}"
        for k in sorted(set(stored) | set(expected))
        if stored.get(k) != expected.get(k)
    ]
    if diffs:
        raise CheckpointError(f"checkpoint {where} was made with a different {what}: " + "; ".join(diffs))


def load_module_state(module: torch.nn.Module, tensors: dict[str, torch.Tensor], prefix: str, where: str) -> None:
    """Load `prefix`-named tensors into module; errors list missing/extra/mis-shaped ones."""
    own = module.state_dict()
    stored = {k[len(prefix) :]: v for k, v in tensors.items() if k.startswith(prefix)}
    missing = sorted(set(own) - set(stored))
    extra = sorted(set(stored) - set(own))
    shapes = [
        f"{k}: {tuple(stored[k].shape)} vs {tuple(own[k].shape)}"
        for k in own
        if k in stored and stored[k].shape != own[k].shape
    ]
    if missing or extra or shapes:
        raise CheckpointError(
            f"checkpoint {where} does not fit the network: missing {missing[:5]}, "
            f"unexpected {extra[:5]}, shape mismatch {shapes[:5]}"
        )
    module.load_state_dict(stored)
