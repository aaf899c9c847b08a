"""`rotorloc install-companion`: make this computer run the companion under systemd.

What it does, in order (each step printed; `--dry-run` prints without doing):
1. the system user `rotorloc` (home /var/lib/rotorloc, no login shell) in the groups
   `dialout` (the serial link to the flight controller) and `audio` (the microphones);
2. `/etc/rotorloc/companion.toml` from the packaged example, `link.url` set by `--link-url`
   (an existing config is kept: nothing a person edited is lost);
3. `/etc/systemd/system/rotorloc-companion.service` from the packaged unit, ExecStart
   pointing at this installation's `rotorloc` (a different existing unit is kept as .bak);
4. `systemctl daemon-reload` when installing into the running system.

The unit's CacheDirectory=/StateDirectory=/LogsDirectory= make systemd create the writable
directories (the MAVLink dialect cache honours their $CACHE_DIRECTORY). `--root DIR`
installs into another tree (an image being built, or a test).
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from rotorloc.companion.exit_codes import CliError
from rotorloc.companion.package_files import package_dir

UNIT_NAME = "rotorloc-companion.service"
USER = "rotorloc"
GROUPS = ("dialout", "audio")
HOME = "/var/lib/rotorloc"  # the unit's StateDirectory=
CONFIG = "/etc/rotorloc/companion.toml"
UNIT_DIR = "/etc/systemd/system"
_EXEC_START = re.compile(r"^ExecStart=.*$", re.M)
_LINK_URL = re.compile(r'^url = "[^"]*"', re.M)


@dataclass
class Step:
    what: str  # one line for the person installing
    do: Callable[[], None] | None  # None: nothing to do (already so)


def default_executable() -> Path:
    """The `rotorloc` script beside this interpreter (a venv), else the one on PATH."""
    beside = Path(sys.executable).with_name("rotorloc")
    if beside.is_file():
        return beside
    found = shutil.which("rotorloc")
    return Path(found) if found else beside


# What the unit's ProtectHome=true and PrivateTmp=true hide from the service (systemd.exec(5)).
HIDDEN = ("/home", "/root", "/run/user", "/tmp", "/var/tmp")


def hidden_paths(executable: Path) -> list[Path]:
    """The executable and its script's interpreter where the sandboxed service cannot see them."""
    paths = [executable.resolve()]
    with contextlib.suppress(OSError, UnicodeDecodeError):
        first = executable.read_bytes()[:256].split(b"\n")[0].decode()
        if first.startswith("#!"):
            paths.append(Path(first[2:].split()[0]).resolve())
    return [p for p in paths if any(p.is_relative_to(h) for h in HIDDEN)]


def _names(path: Path) -> set[str]:
    if not path.is_file():
        return set()
    return {line.split(":", 1)[0] for line in path.read_text().splitlines() if ":" in line}


def _members(group_file: Path, group: str) -> set[str]:
    for line in group_file.read_text().splitlines() if group_file.is_file() else []:
        parts = line.split(":")
        if len(parts) == 4 and parts[0] == group:
            return set(filter(None, parts[3].split(",")))
    return set()


def _run(cmd: list[str]) -> Callable[[], None]:
    def go() -> None:
        if shutil.which(cmd[0]) is None:
            raise CliError(f"{cmd[0]} not found: run `{' '.join(cmd)}` by hand")
        proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
        if proc.returncode != 0:
            detail = " ".join((proc.stderr or proc.stdout).split())
            raise CliError(f"`{' '.join(cmd)}` failed ({proc.returncode}): {detail}")

    return go


def _write(path: Path, text: str, backup: Path | None = None) -> Callable[[], None]:
    def go() -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        if backup is not None:
            shutil.copyfile(path, backup)
        path.write_text(text)
        path.chmod(0o644)

    return go


def render_unit(executable: Path, config: str = CONFIG) -> str:
    """The packaged unit with ExecStart = this installation's `rotorloc`."""
    text = (package_dir("rotorloc.companion.data") / UNIT_NAME).read_text()
    return _EXEC_START.sub(f"ExecStart={executable} companion --config {config}", text, count=1)


def render_config(link_url: str | None) -> str:
    """The packaged example config, `link.url` replaced when given (checked first)."""
    text = (package_dir("rotorloc.companion.data") / "companion.toml").read_text()
    if link_url is None:
        return text
    from rotorloc.companion.mavlink.urls import parse_url

    try:
        parse_url(link_url)
    except ValueError as exc:
        raise CliError(f"--link-url: {exc}") from None
    return _LINK_URL.sub(f'url = "{link_url}"', text, count=1)


def plan(root: Path, executable: Path, link_url: str | None = None, reload: bool | None = None) -> list[Step]:
    """The steps that make `root` run the companion; steps already done have `do=None`."""
    root = root.resolve()
    etc = root / "etc"
    steps: list[Step] = []
    chroot = [] if root == Path("/") else ["--root", str(root)]
    for group in GROUPS:
        if group not in _names(etc / "group"):
            steps.append(Step(f"create the group {group}", _run(["groupadd", *chroot, "--system", group])))
    if USER not in _names(etc / "passwd"):
        cmd = ["useradd", *chroot, "--system", "--user-group", "--home-dir", HOME, "--no-create-home"]
        cmd += ["--shell", "/usr/sbin/nologin", "--groups", ",".join(GROUPS), USER]
        steps.append(Step(f"create the system user {USER} in the groups {', '.join(GROUPS)}", _run(cmd)))
    else:
        missing = [g for g in GROUPS if USER not in _members(etc / "group", g)]
        if missing:
            cmd = ["usermod", *chroot, "--append", "--groups", ",".join(missing), USER]
            steps.append(Step(f"add {USER} to the groups {', '.join(missing)}", _run(cmd)))
        else:
            steps.append(Step(f"user {USER} exists in the groups {', '.join(GROUPS)}", None))

    config = root / CONFIG.lstrip("/")
    if config.exists():
        steps.append(Step(f"keep the existing {config} (not overwritten)", None))
    else:
        steps.append(Step(f"write {config}", _write(config, render_config(link_url))))

    unit = root / UNIT_DIR.lstrip("/") / UNIT_NAME
    text = render_unit(executable)
    if unit.is_file() and unit.read_text() == text:
        steps.append(Step(f"{unit} is up to date", None))
    elif unit.exists():
        backup = unit.with_name(UNIT_NAME + ".bak")
        steps.append(Step(f"write {unit} (the previous one kept as {backup.name})", _write(unit, text, backup)))
    else:
        steps.append(Step(f"write {unit}", _write(unit, text)))

    if reload if reload is not None else (root == Path("/") and shutil.which("systemctl") is not None):
        steps.append(Step("systemctl daemon-reload", _run(["systemctl", "daemon-reload"])))
    return steps


def install(root: Path, executable: Path, link_url: str | None, dry_run: bool, out: Callable[[str], None]) -> None:
    if not executable.is_file():
        raise CliError(f"{executable}: no rotorloc executable there (--executable PATH)")
    steps = plan(root, executable, link_url)
    if not dry_run and any(s.do for s in steps) and hasattr(os, "geteuid") and os.geteuid() != 0:
        if any(s.what.startswith(("create", "add")) for s in steps):
            raise CliError("creating the rotorloc user needs root: run it with sudo (or --dry-run)")
    for p in hidden_paths(executable):
        out(
            f"  warn  {p} is hidden from the service by ProtectHome=/PrivateTmp=: install rotorloc "
            "under /opt (python3 -m venv /opt/rotorloc/.venv with a system python), then --executable"
        )
    for s in steps:
        if s.do is None:
            out(f"  ok    {s.what}")
            continue
        out(f"  {'would' if dry_run else 'do   '} {s.what}")
        if not dry_run:
            s.do()
    out(
        "next: edit the config (link.url, audio.device), then "
        f"`systemctl enable --now {UNIT_NAME.removesuffix('.service')}`"
        + ("" if root.resolve() == Path("/") else f" on the system built in {root}")
    )
