"""The tracked reports: regenerable by the command they record, tied to no machine; one checkpoint per model."""

from __future__ import annotations

import re
import shlex
import subprocess
from pathlib import Path

from rotorloc.models.eval_cli import recorded_command

ROOT = Path(__file__).resolve().parents[1]
MACHINE_PATH = re.compile(r"(?<![\w.])/(?:work|root|home|Users|tmp)/")


def _tracked(*folders: str) -> list[Path]:
    out = subprocess.run(["git", "ls-files", *folders], cwd=ROOT, capture_output=True, text=True, check=True)
    return [ROOT / line for line in out.stdout.splitlines()]


def test_no_tracked_report_records_a_machine_path():
    text_files = [
        p for p in _tracked("reports", "models/data", "benchmarks") if p.suffix in {".md", ".json", ".sh", ".txt"}
    ]
    assert len(text_files) > 30
    offenders = [
        f"{p.relative_to(ROOT)}: {m.group(0)}" for p in text_files for m in [MACHINE_PATH.search(p.read_text())] if m
    ]
    assert offenders == []


def test_a_report_records_paths_relative_to_where_it_was_run(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    cmd = recorded_command(["eval", "efficiency", "--out", str(tmp_path / "reports/eval/x"), f"--name={tmp_path}/y"])
    assert cmd == "rotorloc eval efficiency --out reports/eval/x --name=y"
    assert (
        shlex.split(recorded_command(["eval", "table", "--option", "ml.wall_restart_m=()"]))[-1]
        == "ml.wall_restart_m=()"
    )


def test_every_recorded_command_writes_where_its_report_lies():
    """A report whose command names another --out was moved or renamed after it was written."""
    checked = 0
    for md in _tracked("reports"):
        if md.suffix != ".md":
            continue
        first = md.read_text().splitlines()[0]
        m = re.fullmatch(r"`(rotorloc eval (?:efficiency|threshold) [^`]*)`", first)
        if not m:
            continue
        args = shlex.split(m.group(1))
        assert args[args.index("--out") + 1] == str(md.parent.relative_to(ROOT)), md
        checked += 1
    assert checked == 6 + 12 + 2  # efficiency, efficiency_576 (ml, mmse), threshold ×2


def test_every_regenerate_section_is_dispatched_and_an_unknown_one_is_refused():
    script = ROOT / "reports" / "regenerate.sh"
    sections = re.search(r"SECTIONS=\$\{\*:-([a-z0-9 ]+)\}", script.read_text()).group(1).split()
    for section in sections:
        assert re.search(rf"^{section}\)", script.read_text(), re.M), section
    bad = subprocess.run(["sh", str(script), "nosuch"], cwd=ROOT, capture_output=True, text=True)
    assert bad.returncode == 2 and "unknown section 'nosuch'" in bad.stderr


def test_the_package_ships_one_checkpoint_per_model():
    weights = sorted(
        str(p.relative_to(ROOT)) for p in _tracked("sim", "models", "companion") if p.suffix == ".safetensors"
    )
    assert weights == [
        "models/data/neural_small_3d/checkpoint.safetensors",  # the neural localizer's in a 3-D room
        "models/data/neural_small_posthoc/checkpoint.safetensors",  # the neural localizer's default
        "models/physics/demod_net/model.safetensors",  # demod-net's
        "models/physics/demod_net3d/model.safetensors",  # demod-net's in a 3-D room
    ]


def test_the_efficiency_the_tests_hold_is_the_range_the_reports_state():
    """`tests/efficiency_interval.py`'s stated κ range is the 30–60 dB rows of the efficiency
    reports (ML over the bound, every modulation), rounded as the reports print it."""
    import json

    from efficiency_interval import STATED_RMS_OVER_CRB, STATED_SNRS_DB

    rows = [
        row["grid"]["efficiency"]
        for path in sorted((ROOT / "reports" / "eval" / "efficiency").glob("*/efficiency.json"))
        for row in json.loads(path.read_text())["rows"]
        if row["snr_db"] in STATED_SNRS_DB
    ]
    assert len(rows) == 6 * len(STATED_SNRS_DB)  # six modulations
    assert (round(min(rows), 2), round(max(rows), 2)) == STATED_RMS_OVER_CRB
