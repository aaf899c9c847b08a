"""Recordings (companion.recording): written on the recorder's thread, read back whole, and
refused with a message that names what is wrong when truncated, inconsistent or foreign."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest
from rotorloc.companion.recording import FORMAT, Recorder, RecordingError, append_truth, load


def _write(path, blocks=3, frames=256):
    rec = Recorder(path, channels=8, rate_hz=48000.0, config_toml='[link]\nurl = "udpout://127.0.0.1:1"\n')
    rng = np.random.default_rng(0)
    audio = rng.standard_normal((blocks * frames, 8)).astype(np.float32)
    for b in range(blocks):
        rec.add_audio(audio[b * frames : (b + 1) * frames], 10.0 + b * frames / 48000, 10.01 + b * 0.01, False, b == 0)
    rec.add_mavlink(b"\xfd\x09\x00\x00\x00\x01\x01\x00\x00\x00", 10.0)
    rec.add_mavlink(b"\xfd" + bytes(9), 10.5)
    rec.add_timesync(10.0, 123.4, 10.002)
    rec.add_plan(json.dumps({"name": "p"}), 125.0, 1)
    rec.add_plan_stop(130.0)
    rec.close()
    assert rec.error is None
    return audio


def test_a_recording_reads_back_what_was_written(tmp_path):
    path = tmp_path / "r.h5"
    audio = _write(path)
    append_truth(path, np.array([1.0, 2.0]), np.array([[1, 2, 1.5, 0.1], [1.1, 2, 1.5, 0.2]]))
    r = load(path)
    assert r.version == 1 and r.rate_hz == 48000.0 and r.channels == 8
    np.testing.assert_array_equal(r.samples, audio)
    np.testing.assert_array_equal(r.blocks[:, 0], [0, 256, 512])
    assert r.blocks[0, 4] == 2 and r.blocks[1, 4] == 0  # the first block's stamp was settling
    assert r.frames[0] == b"\xfd\x09\x00\x00\x00\x01\x01\x00\x00\x00" and len(r.frames[1]) == 10
    np.testing.assert_array_equal(r.timesync, [[10.0, 123.4, 10.002]])
    assert r.plans == ['{"name": "p"}'] and r.plan_start.tolist() == [[125.0, 1.0]]
    assert r.plan_stop_fc_s.tolist() == [130.0] and r.truth_pose.shape == (2, 4)


def test_audio_blocks_of_the_wrong_width_stop_the_recording_not_the_caller(tmp_path):
    rec = Recorder(tmp_path / "r.h5", channels=8, rate_hz=48000.0)
    rec.add_audio(np.zeros((16, 7), np.float32), 0.0, 0.0, False, False)
    rec.close()
    assert rec.error is not None and "7" in rec.error


@pytest.mark.parametrize(
    "damage, message",
    [
        (lambda f: f.attrs.__setitem__("format", "something-else"), "not a rotorloc recording"),
        (lambda f: f.attrs.__setitem__("version", 99), "format version 99"),
        (lambda f: f["audio/samples"].resize(700, axis=0), "truncated while writing"),
        (lambda f: f.__delitem__("mavlink/host_s"), "/mavlink/host_s is missing"),
        (lambda f: f["mavlink/host_s"].resize(1, axis=0), "2 MAVLink frames but 1 arrival times"),
        (lambda f: f["audio/blocks"].__setitem__((1, 0), 300.0), "audio block 1 starts at frame 300"),
        (lambda f: f["plans/start"].resize(0, axis=0), "1 plans but 0 activation times"),
    ],
)
def test_a_damaged_recording_is_refused_with_what_is_wrong(tmp_path, damage, message):
    path = tmp_path / "r.h5"
    _write(path)
    with h5py.File(path, "a") as f:
        damage(f)
    with pytest.raises(RecordingError, match=message):
        load(path)


def test_a_file_that_is_not_hdf5_is_refused(tmp_path):
    bad = tmp_path / "r.h5"
    bad.write_bytes(b"RIFF....WAVEfmt ")
    with pytest.raises(RecordingError, match="not a readable HDF5 file"):
        load(bad)
    with pytest.raises(RecordingError, match="no such file"):
        load(tmp_path / "missing.h5")
    assert FORMAT == "rotorloc-recording"
