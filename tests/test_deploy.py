"""Deploying the companion: the systemd unit, `rotorloc install-companion`, the packaged
files a wheel user needs, and the exit statuses systemd acts on."""

from __future__ import annotations

import configparser
import os
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from rotorloc.companion import installer
from rotorloc.companion.cli import main
from rotorloc.companion.config import load_config
from rotorloc.companion.exit_codes import NEEDS_A_PERSON, ExitCode
from rotorloc.companion.package_files import packaged_files, packaged_path

ROOT = Path(__file__).resolve().parents[1]
ROTORLOC = Path(sys.executable).with_name("rotorloc")


def _unit(text: str) -> configparser.ConfigParser:
    cp = configparser.ConfigParser(strict=False, interpolation=None)
    cp.optionxform = str  # type: ignore[assignment,method-assign]
    cp.read_string(text)
    return cp


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed")
def test_the_installed_unit_passes_systemd_analyze_verify(tmp_path):
    unit = tmp_path / installer.UNIT_NAME
    unit.write_text(installer.render_unit(ROTORLOC))
    proc = subprocess.run(["systemd-analyze", "verify", str(unit)], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    # verify reports unknown keys and bad values as warnings with status 0: none may mention the unit
    assert [line for line in proc.stderr.splitlines() if installer.UNIT_NAME in line] == []


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed")
def test_systemd_analyze_verify_does_catch_a_bad_key(tmp_path):
    """The test above can fail: a misspelt directive is reported."""
    unit = tmp_path / installer.UNIT_NAME
    unit.write_text(installer.render_unit(ROTORLOC).replace("CacheDirectory=", "CachDirectory="))
    proc = subprocess.run(["systemd-analyze", "verify", str(unit)], capture_output=True, text=True, timeout=60)
    assert "Unknown key 'CachDirectory'" in proc.stderr


def test_the_unit_gives_the_daemon_writable_dirs_groups_and_meaningful_restarts():
    svc = _unit(installer.render_unit(ROTORLOC))["Service"]
    assert svc["User"] == "rotorloc"
    assert set(svc["SupplementaryGroups"].split()) == {"dialout", "audio"}
    for key in ("CacheDirectory", "StateDirectory", "LogsDirectory"):
        assert svc[key] == "rotorloc"
    assert svc["ProtectSystem"] == "strict" and svc["ProtectHome"] == "true"
    assert "HOME=/var/lib/rotorloc" in svc["Environment"]
    assert svc["Restart"] == "on-failure"
    assert {int(c) for c in svc["RestartPreventExitStatus"].split()} == {int(c) for c in NEEDS_A_PERSON}
    assert ExitCode.UNAVAILABLE not in NEEDS_A_PERSON and ExitCode.FAILED not in NEEDS_A_PERSON
    assert svc["ExecStart"] == f"{ROTORLOC} companion --config /etc/rotorloc/companion.toml"
    assert _unit(installer.render_unit(ROTORLOC))["Unit"]["StartLimitIntervalSec"] == "0"


def test_the_dialect_cache_follows_systemds_cache_directory_when_home_is_read_only(tmp_path):
    """Under ProtectHome=true ~/.cache is unwritable; CacheDirectory= sets $CACHE_DIRECTORY."""
    home = tmp_path / "home"
    home.mkdir()
    home.chmod(0o500)
    env = {k: v for k, v in os.environ.items() if k not in ("ROTORLOC_CACHE_DIR", "XDG_CACHE_HOME")}
    env |= {"HOME": str(home), "CACHE_DIRECTORY": str(tmp_path / "cache")}
    code = "from rotorloc.sim.mavlink_dialect.build import build_dialect; print(build_dialect())"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert Path(proc.stdout.strip()).is_relative_to(tmp_path / "cache" / "mavlink")
    assert list(home.iterdir()) == []


def _fake_root(root: Path) -> None:
    (root / "etc").mkdir(parents=True)
    (root / "etc" / "passwd").write_text("root:x:0:0:root:/root:/bin/bash\n")
    (root / "etc" / "group").write_text("root:x:0:\ndialout:x:20:\naudio:x:29:\n")
    (root / "etc" / "shadow").write_text("root:*:19000:0:99999:7:::\n")
    (root / "etc" / "gshadow").write_text("root:*::\ndialout:*::\naudio:*::\n")


def test_install_companion_dry_run_changes_nothing_and_names_every_step(tmp_path, capsys):
    _fake_root(tmp_path)
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    assert main(["install-companion", "--root", str(tmp_path), "--dry-run", "--executable", str(ROTORLOC)]) == 0
    out = capsys.readouterr().out
    assert "would create the system user rotorloc in the groups dialout, audio" in out
    assert f"would write {tmp_path}/etc/rotorloc/companion.toml" in out
    assert f"would write {tmp_path}/etc/systemd/system/rotorloc-companion.service" in out
    assert sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*")) == before


@pytest.mark.skipif(
    os.geteuid() != 0 or shutil.which("useradd") is None, reason="creating a user in a root tree needs root"
)
def test_install_companion_into_a_root_creates_user_config_and_unit_and_keeps_an_edited_config(tmp_path, capsys):
    _fake_root(tmp_path)
    url = "serial:///dev/ttyACM0:921600"
    args = ["install-companion", "--root", str(tmp_path), "--executable", str(ROTORLOC), "--link-url", url]
    assert main(args) == 0
    passwd = (tmp_path / "etc" / "passwd").read_text()
    assert "rotorloc:x:" in passwd and ":/var/lib/rotorloc:/usr/sbin/nologin" in passwd
    groups = {line.split(":")[0]: line.split(":")[3] for line in (tmp_path / "etc" / "group").read_text().splitlines()}
    assert "rotorloc" in groups["dialout"].split(",") and "rotorloc" in groups["audio"].split(",")
    config = tmp_path / "etc" / "rotorloc" / "companion.toml"
    assert load_config(config).link.url == url
    unit = (tmp_path / "etc" / "systemd" / "system" / installer.UNIT_NAME).read_text()
    assert unit == installer.render_unit(ROTORLOC)

    config.write_text(config.read_text().replace('level = "INFO"', 'level = "DEBUG"'))
    edited = config.read_text()
    capsys.readouterr()
    assert main(args) == 0  # a second run: nothing to do, nothing lost
    out = capsys.readouterr().out
    assert config.read_text() == edited
    assert "ok    user rotorloc exists in the groups dialout, audio" in out
    assert "keep the existing" in out and "is up to date" in out


def test_install_companion_refuses_a_bad_link_url_before_writing(tmp_path, capsys):
    _fake_root(tmp_path)
    args = ["install-companion", "--root", str(tmp_path), "--executable", str(ROTORLOC), "--link-url", "tcp:x"]
    assert main(args) == ExitCode.USAGE
    assert "--link-url: cannot parse link URL 'tcp:x'" in capsys.readouterr().err
    assert not (tmp_path / "etc" / "rotorloc").exists()


def test_files_list_names_the_config_the_unit_the_params_and_the_training_configs(capsys):
    assert main(["files", "list"]) == 0
    names = capsys.readouterr().out.split()
    for name in (
        "companion/data/companion.toml",
        "companion/data/rotorloc-companion.service",
        "firmware_params/ekf2_vision.params",
        "configs/train/small.toml",
        "configs/train/fig6/small-fixed-constant.toml",
    ):
        assert name in names
    on_disk = {str(p.relative_to(ROOT)) for p in (ROOT / "firmware_params").glob("*.params")}
    assert on_disk <= set(names)


def test_files_copy_writes_a_folder_and_never_overwrites(tmp_path, capsys):
    assert main(["files", "copy", "firmware_params", str(tmp_path)]) == 0
    copied = tmp_path / "firmware_params" / "ekf2_vision.params"
    assert copied.read_text() == (ROOT / "firmware_params" / "ekf2_vision.params").read_text()
    copied.write_text("# mine\n")
    assert main(["files", "copy", "firmware_params/ekf2_vision.params", str(copied)]) == ExitCode.USAGE
    assert "exists; not overwritten" in capsys.readouterr().err
    assert copied.read_text() == "# mine\n"
    assert main(["files", "copy", "nope.params"]) == ExitCode.USAGE
    assert "no packaged file or folder 'nope.params'" in capsys.readouterr().err


def test_params_accepts_a_packaged_file_name():
    from rotorloc.companion.params_cli import params_file

    assert Path(params_file("ekf2_vision.params")) == packaged_path("firmware_params/ekf2_vision.params")
    assert packaged_path("firmware_params/ekf2_vision.params") == packaged_files()["firmware_params/ekf2_vision.params"]
    with pytest.raises(FileNotFoundError, match="parameter file nope.params not found"):
        params_file("nope.params")


def test_rerun_is_pinned_below_the_next_minor_release():
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    assert "rerun-sdk>=0.41,<0.47" in deps["live"] and "rerun-sdk>=0.41,<0.47" in deps["dev"]


@pytest.mark.slow
def test_the_wheel_carries_the_config_the_unit_the_params_and_the_training_configs(tmp_path):
    """A wheel user has every file the README's deployment names (~20 s: a real build)."""
    import zipfile

    import setuptools

    # pyproject.toml needs setuptools>=77; an older one here builds in isolation (from PyPI)
    isolation = ["--no-build-isolation"] if int(setuptools.__version__.split(".")[0]) >= 77 else []
    cmd = [sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", *isolation, "-w", str(tmp_path), str(ROOT)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=tmp_path)
    if proc.returncode != 0 and not isolation and "No matching distribution" in proc.stderr:
        pytest.skip("building needs setuptools>=77 from PyPI, which cannot be reached")
    assert proc.returncode == 0, proc.stderr[-2000:]
    names = set(zipfile.ZipFile(next(tmp_path.glob("rotorloc-*.whl"))).namelist())
    for p in [*(ROOT / "firmware_params").glob("*.params"), *(ROOT / "configs" / "train").rglob("*.toml")]:
        assert f"rotorloc/{p.relative_to(ROOT)}" in names
    assert "rotorloc/companion/data/rotorloc-companion.service" in names
    assert "rotorloc/companion/data/companion.toml" in names


def test_install_companion_warns_when_the_service_could_not_see_its_executable(tmp_path, capsys):
    _fake_root(tmp_path / "root")
    exe = tmp_path / "rotorloc"
    exe.write_text("#!/home/me/venv/bin/python\nimport sys\n")
    exe.chmod(0o755)
    assert Path("/home/me/venv/bin/python") in installer.hidden_paths(exe)
    assert main(["install-companion", "--root", str(tmp_path / "root"), "--executable", str(exe), "--dry-run"]) == 0
    assert "warn  /home/me/venv/bin/python is hidden from the service" in capsys.readouterr().out
    assert installer.hidden_paths(Path("/usr/bin/env")) == []
