"""The README is the newcomer's page: every code block in it runs, and it stays short and timeless."""

from __future__ import annotations

import contextlib
import io
import re
import shlex
import subprocess
from pathlib import Path

import pytest
from rotorloc.companion.cli import main as rotorloc_main

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
BLOCKS = re.findall(r"^```(\w*)\n(.*?)^```", README, re.M | re.S)  # (language, body)
PYTHON = [body for lang, body in BLOCKS if lang == "python"]
SHELL = [line for lang, body in BLOCKS if lang == "sh" for line in body.splitlines() if line.strip()]


def _command(line: str) -> list[str]:
    return shlex.split(line.split("#", 1)[0])


def test_the_readme_has_its_blocks_and_fits_a_five_minute_read():
    assert len(PYTHON) >= 1 and len(SHELL) >= 8
    assert len(README.splitlines()) <= 140
    assert SHELL[0].startswith("make demo") and SHELL[1].startswith("make test")


@pytest.mark.parametrize("index", range(len(PYTHON)))
def test_every_python_block_runs(index):
    exec(compile(PYTHON[index], f"README.md python block {index}", "exec"), {})


@pytest.mark.parametrize("line", SHELL)
def test_every_shell_command_names_a_real_target_subcommand_and_file(line):
    argv = _command(line)
    if argv[0] == "make":
        run = subprocess.run(["make", "-n", *argv[1:]], cwd=ROOT, capture_output=True, text=True)
        assert run.returncode == 0, run.stderr
        return
    assert argv[0] == "rotorloc", f"README runs {argv[0]!r}: only make targets and rotorloc are checked"
    words = [a for a in argv[1:] if not a.startswith("-")]
    subcommands = words[: 2 if words and words[0] in {"sim", "eval", "params"} else 1]
    out = io.StringIO()
    with contextlib.redirect_stdout(out), pytest.raises(SystemExit) as exit_:
        rotorloc_main([*subcommands, "--help"])
    assert exit_.value.code == 0 and "usage: rotorloc" in out.getvalue()
    for flag in (a.split("=", 1)[0] for a in argv[1:] if a.startswith("--")):
        assert flag in out.getvalue(), f"rotorloc {' '.join(subcommands)} has no {flag}"
    for path in (a for a in words if "/" in a and not a.startswith(("out/", "runs/")) and "://" not in a):
        assert (ROOT / path).exists(), f"{path} named in the README does not exist"


def test_the_readme_names_no_commit_session_or_issue_and_no_path_outside_the_repository():
    assert not re.search(r"\b(?=[0-9a-f]*[a-f])(?=[0-9a-f]*[0-9])[0-9a-f]{7,40}\b", README), "a commit hash"
    assert not re.search(r"\b(session|issue)[ -]?\d", README, re.I)
    assert "../" not in README
