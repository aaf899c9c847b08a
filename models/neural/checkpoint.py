"""Checkpoints as safetensors (tensors) + JSON (config, progress, checksum) — never pickle.

    <dir>/checkpoint.safetensors   model/…, plan/beta, plan/offset, optim/<group>/<i>/…, rng/…
    <dir>/checkpoint.json          {"format", "config", "epoch", "step", "sha256", "optim", …}

Loading verifies the SHA-256 of the tensor file (a truncated or altered file is reported
as corrupt, not half-loaded), that the stored network config equals the expected one
(field by field), and that every tensor has the expected name and shape.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

FORMAT = "rotorloc.neural.checkpoint/1"
TENSORS = "checkpoint.safetensors"
META = "checkpoint.json"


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


def load_optimizer(
    opt: torch.optim.Optimizer, tensors: dict[str, torch.Tensor], scalars: dict
) -> None:
    state: dict[int, dict[str, Any]] = {}
    for name, value in tensors.items():
        if name.startswith("optim/"):
            _, idx, key = name.split("/", 2)
            state.setdefault(int(idx), {})[key] = value
    for idx, extra in scalars.get("state", {}).items():
        state.setdefault(int(idx), {}).update(extra)
    opt.load_state_dict({"state": state, "param_groups": scalars["param_groups"]})


def save_checkpoint(
    directory: str | Path, tensors: dict[str, torch.Tensor], meta: dict[str, Any]
) -> Path:
    """Write both files atomically (temporary names, then rename); returns the JSON path."""
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    tmp = out / (TENSORS + ".tmp")
    save_file({k: v.detach().cpu().contiguous() for k, v in tensors.items()}, str(tmp))
    meta = {
        "format": FORMAT,
        **meta,
        "sha256": _sha256(tmp),
        "shapes": {k: list(v.shape) for k, v in tensors.items()},
    }
    tmp_meta = out / (META + ".tmp")
    tmp_meta.write_text(json.dumps(meta, indent=1))
    os.replace(tmp, out / TENSORS)
    os.replace(tmp_meta, out / META)
    return out / META


def read_checkpoint(directory: str | Path) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """(tensors, meta) after checking format and checksum; CheckpointError otherwise."""
    d = Path(directory)
    meta_path, tensor_path = d / META, d / TENSORS
    for p in (meta_path, tensor_path):
        if not p.exists():
            raise CheckpointError(f"checkpoint {d}: {p.name} is missing")
    try:
        meta = json.loads(meta_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise CheckpointError(f"checkpoint {meta_path} is not valid JSON ({exc})") from None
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
        raise CheckpointError(
            f"checkpoint {where} was made with a different {what}: " + "; ".join(diffs)
        )


def load_module_state(
    module: torch.nn.Module, tensors: dict[str, torch.Tensor], prefix: str, where: str
) -> None:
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
