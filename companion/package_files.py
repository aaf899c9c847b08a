"""The files a user needs from the installed package, by their repository path.

`rotorloc files list` names them; `rotorloc files copy NAME [DEST]` writes a copy (a folder
name copies every file under it). The names are the repository's paths, so that
`firmware_params/ekf2_vision.params` means the same file in a checkout and in a wheel.
"""

from __future__ import annotations

import importlib.util
import shutil
from pathlib import Path

from rotorloc.companion.exit_codes import CliError

# repository folder → installed package holding its files
_SHIPPED = {
    "companion/data": "rotorloc.companion.data",
    "firmware_params": "rotorloc.firmware_params",
    "configs/train": "rotorloc.configs.train",
}
_SUFFIXES = (".toml", ".service", ".params", ".md")


def package_dir(package: str) -> Path:
    """The folder of a data-only (namespace) package. Not importlib.resources: an editable
    install puts its finder's path hook into a namespace package's path, which
    `resources.files` rejects (NotADirectoryError)."""
    spec = importlib.util.find_spec(package)
    for location in (spec.submodule_search_locations or []) if spec else []:
        if Path(location).is_dir():
            return Path(location)
    raise CliError(f"package {package} is not installed with rotorloc (reinstall it)")


def _walk(node: Path, prefix: str) -> dict[str, Path]:
    out: dict[str, Path] = {}
    for child in node.iterdir():
        name = f"{prefix}/{child.name}"
        if child.is_dir():
            if child.name != "__pycache__":
                out.update(_walk(child, name))
        elif child.name.endswith(_SUFFIXES):
            out[name] = child
    return out


def packaged_files() -> dict[str, Path]:
    """Every shipped file by its repository path, sorted."""
    found: dict[str, Path] = {}
    for folder, package in _SHIPPED.items():
        found.update(_walk(package_dir(package), folder))
    return dict(sorted(found.items()))


def find(name: str) -> dict[str, Path]:
    """The files `name` means: one file, or every file under a folder. CliError if none."""
    name = name.strip("/")
    files = packaged_files()
    if name in files:
        return {name: files[name]}
    under = {k: v for k, v in files.items() if k.startswith(name + "/")}
    if under:
        return under
    close = [k for k in files if Path(k).name == Path(name).name]
    hint = f" (did you mean {close[0]}?)" if close else " (rotorloc files list names them)"
    raise CliError(f"no packaged file or folder {name!r}{hint}")


def packaged_path(name: str) -> Path | None:
    """A packaged file on disk by its repository path or bare file name, else None."""
    files = packaged_files()
    hit = files.get(name.strip("/")) or next((v for k, v in files.items() if Path(k).name == name), None)
    return hit


def copy(name: str, dest: Path, force: bool = False) -> list[Path]:
    """Copy what `name` means into the folder `dest` keeping its last folder name, or a single
    file to the file name `dest`. An
    existing file is never overwritten unless `force` (CliError, nothing written)."""
    chosen = find(name)
    single = len(chosen) == 1 and next(iter(chosen)) == name.strip("/")
    if single and not dest.is_dir() and dest.suffix:
        targets = {dest: next(iter(chosen.values()))}
    else:
        base = Path(name.strip("/")).parent  # `copy firmware_params .` → ./firmware_params/…
        targets = {dest / Path(k).relative_to(base): v for k, v in chosen.items()}
    existing = [p for p in targets if p.exists()]
    if existing and not force:
        raise CliError(f"{existing[0]} exists; not overwritten (--force to replace it)")
    for target, source in targets.items():
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(source, target)
    return list(targets)
