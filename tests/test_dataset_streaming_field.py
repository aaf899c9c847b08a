"""HDF5 datasets (sharded, resumable, mergeable) and field pictures."""

import argparse
import math

import h5py
import numpy as np
import pytest
import torch
from rotorloc.sim.dataset import GridSpec, PoseDataset, merge_shards, pose_grid, shard_paths, write_shards
from rotorloc.sim.scene import Scene
from rotorloc.sim.synthesis import synthesize


@pytest.fixture(scope="module")
def scene():
    return Scene()


def test_paper_grid_has_63x63_positions_in_the_margin_and_64_azimuths(scene):
    poses = pose_grid(scene, GridSpec())
    assert poses.shape == (63 * 63 * 64, 3)
    assert poses[:, 0].min() == pytest.approx(0.93) and poses[:, 0].max() == pytest.approx(4.07)
    assert len(np.unique(poses[:, 2])) == 64


def test_sharded_dataset_resumes_merges_and_reads_back(scene, tmp_path):
    poses = pose_grid(scene, GridSpec(n_side=3, n_azimuth=2))  # 18 poses
    out = tmp_path / "grid.h5"
    # two independent workers, then an "interrupted" shard that must be redone
    w0 = write_shards(
        scene, poses, out, shard_size=5, rank=0, world_size=2, progress=False, grid=GridSpec(n_side=3, n_azimuth=2)
    )  # this worker through the wall separation
    w1 = write_shards(scene, poses, out, shard_size=5, rank=1, world_size=2, progress=False)
    assert [p.name for p in w0] == ["shard-00000-of-00004.h5", "shard-00002-of-00004.h5"]
    assert len(w1) == 2
    paths = shard_paths(out, 4)
    mtime = paths[0].stat().st_mtime_ns
    paths[3].unlink()
    with pytest.raises(FileNotFoundError, match="1 shard"):
        merge_shards(out, 4)
    redo = write_shards(scene, poses, out, shard_size=5, progress=False)
    assert redo == [paths[3]] and paths[0].stat().st_mtime_ns == mtime  # finished shards untouched
    merge_shards(out, 4)
    ds = PoseDataset(out)
    assert len(ds) == 18
    for i in (2, 7):  # written through the wall separation (rank 0) and directly (rank 1)
        sig, pose = ds[i]
        expect = synthesize(scene.tensors(torch.float32), torch.as_tensor(poses[i : i + 1], dtype=torch.float32))
        np.testing.assert_allclose(sig.numpy(), expect[0].numpy(), rtol=1e-4, atol=1e-6)
        np.testing.assert_array_equal(pose.numpy(), poses[i])
    assert ds.config["room"]["vertices_m"][2] == [5.0, 5.0]


def test_reader_refuses_a_foreign_hdf5_file(tmp_path):
    p = tmp_path / "x.h5"
    with h5py.File(p, "w") as f:
        f.create_dataset("a", data=[1])
    with pytest.raises(ValueError, match="not a rotorloc pose dataset"):
        PoseDataset(p)
    (tmp_path / "y.h5").write_text("nope")
    with pytest.raises(ValueError, match="not a readable HDF5"):
        PoseDataset(tmp_path / "y.h5")


def test_field_command_writes_a_png(tmp_path):
    from rotorloc.sim.field import field_command

    out = tmp_path / "f.png"
    args = argparse.Namespace(
        config=None, out=str(out), x=None, y=None, azimuth_deg=30.0, times_ms="0,5", resolution_m=0.25
    )
    assert field_command(args) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_free_field_pressure_falls_off_as_one_over_distance_far_away(scene):
    import dataclasses

    from rotorloc.sim.field import field_spectrum
    from rotorloc.sim.room import Room

    free = dataclasses.replace(scene, room=Room.rectangle(2000, 2000, 0.0, 0, (-1000, -1000)))
    pts = torch.tensor([[400.0, 0.0], [800.0, 0.0]])
    amp, bins = field_spectrum(free, torch.tensor([0.0, 0.0, 0.0]), pts)
    ratio = (amp[0].abs() / amp[1].abs()).numpy()
    np.testing.assert_allclose(ratio, 2.0, rtol=0.005)
    assert math.isfinite(float(amp.abs().sum()))


def test_grid_separation_by_wall_equals_the_direct_synthesis(scene):
    from rotorloc.sim.grid_synthesis import GridSynthesizer
    from rotorloc.sim.presets import preset

    poses = pose_grid(scene, GridSpec(n_side=5, n_azimuth=4))
    xs, ys, az = (np.unique(poses[:, i]) for i in range(3))
    ph = preset("gradual_frequency").phase_samples(1024)
    grid = GridSynthesizer(scene, xs, ys, az, ph, dtype=torch.float64)
    idx = np.array([0, 7, 42, len(poses) - 1])
    np.testing.assert_allclose(
        poses[idx],
        np.stack([xs[grid.indices_of(idx)[0]], ys[grid.indices_of(idx)[1]], az[grid.indices_of(idx)[2]]], -1),
    )
    sep = grid.signals(*grid.indices_of(idx))
    direct = synthesize(scene.tensors(torch.float64), torch.as_tensor(poses[idx]), ph.double())
    assert float((sep - direct).norm() / direct.norm()) < 1e-12


def test_grid_separation_refuses_a_sheared_room():
    from rotorloc.sim.grid_synthesis import GridSynthesizer
    from rotorloc.sim.room import Room

    with pytest.raises(ValueError, match="rectangular room at first order"):
        GridSynthesizer(Scene(room=Room.sheared(20.0)), [2.5], [2.5], [0.0])
