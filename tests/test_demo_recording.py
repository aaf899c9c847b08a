"""`rotorloc demo --view save` on a full disk: the recording is not announced
and the exit is non-zero; a whole recording is announced."""

from __future__ import annotations

from rotorloc.companion import demo
from rotorloc.companion.demo import DemoOptions, report


def _summary() -> dict:
    return {"estimates_published": 12, "rms_error_m": 0.1}


def test_a_full_disk_recording_is_not_announced_and_the_exit_is_non_zero(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    rrd = tmp_path / "demo.rrd"
    rrd.write_bytes(b"RRF2" + b"\0" * 1000)  # what rerun got onto the disk before it filled
    usage = demo.shutil.disk_usage(tmp_path)
    monkeypatch.setattr(demo.shutil, "disk_usage", lambda p: usage._replace(free=4096))
    assert report(_summary(), DemoOptions(view="save", rrd=str(rrd))) == 1
    out = capsys.readouterr()
    assert "live view recording" not in out.out
    assert "is full (0.0 MB left): the recording is likely truncated" in out.err
    monkeypatch.undo()


def test_a_missing_recording_fails_and_a_whole_one_is_announced(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    rrd = tmp_path / "demo.rrd"
    assert report(_summary(), DemoOptions(view="save", rrd=str(rrd))) == 1
    assert "no recording was written" in capsys.readouterr().err
    rrd.write_bytes(b"RRF2" + b"\0" * 1000)
    assert report(_summary(), DemoOptions(view="save", rrd=str(rrd))) == 0
    assert f"live view recording                  {rrd}" in capsys.readouterr().out
    assert (tmp_path / "out" / "demo_summary.json").exists()
