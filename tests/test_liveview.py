"""The rerun live view writes what it says: read the .rrd back and check the entities and
values (room walls, the fix and its 2σ ellipse, truth, waveforms, spectrogram, phases)."""

from __future__ import annotations

import numpy as np
import pytest
from rotorloc.companion.aggregate import Fix
from rotorloc.companion.config import ViewConfig
from rotorloc.companion.liveview import LiveView, ellipse
from rotorloc.companion.telemetry import RotorSample, Telemetry
from rotorloc.companion.windows import Window
from rotorloc.sim.mock_fc.flight import Pose
from rotorloc.sim.scene import Scene

rerun_chunk = pytest.importorskip("rerun.chunk")


def _window(scene: Scene) -> tuple[Window, Telemetry]:
    t = np.arange(1025) / scene.model_rate_hz
    sig = np.stack([np.sin(2 * np.pi * 47 * t + m) for m in range(8)])
    phases = np.zeros((4, 1024))
    tm = Telemetry()
    for k in range(10):
        fc_s = 100.0 + 0.02 * k
        ang = np.full(4, scene.drone.shaft_rate_rad_s * 0.02 * k + 0.25)
        tm.rotors.append(RotorSample(fc_s, ang, np.full(4, 147.4), ang, ang, 1, 2, 0.0, "dialect"))
    return Window(100.0, sig, phases, 0.3, 1.27, 50.0, 0.001), tm


def _read(path) -> dict[str, list]:
    out: dict[str, list] = {}
    for chunk in rerun_chunk.RrdReader(str(path)).stream():
        out.setdefault(chunk.entity_path, []).append(chunk.to_record_batch())
    return out


def test_saved_recording_holds_room_estimate_uncertainty_truth_audio_and_phases(tmp_path):
    scene = Scene()
    path = tmp_path / "live.rrd"
    view = LiveView.from_config(
        ViewConfig(mode="save", path=str(path)),
        scene,
        truth=lambda t: Pose(t, 2.4, 2.6, 1.2, 0.3),
        world_time=lambda h: h,
    )
    w, tm = _window(scene)
    cov = np.array([[0.01, 0.0], [0.0, 0.04]])
    fix = Fix(100.17, np.array([2.45, 2.55]), cov, 5, 1.0, 0.05, True, "")
    view.window(w, np.array([2.5, 2.5]), fix, tm)
    view.close()
    got = _read(path)
    for entity in (
        "/room/walls",
        "/room/fix",
        "/room/uncertainty",
        "/room/truth",
        "/room/window",
        "/audio/waveform",
        "/audio/spectrogram",
        "/rotors/measured/r0",
        "/rotors/planned/r3",
        "/health/healthy",
    ):
        assert entity in got, f"{entity} not logged"
    fix_pos = got["/room/fix"][0].column("Points2D:positions")[0].as_py()
    assert fix_pos[0] == pytest.approx([2.45, 2.55], abs=1e-6)
    truth = got["/room/truth"][0].column("Points2D:positions")[0].as_py()
    assert truth[0] == pytest.approx([2.4, 2.6], abs=1e-6)
    walls = got["/room/walls"][0].column("LineStrips2D:strips")[0].as_py()[0]
    assert np.ptp(np.array(walls), axis=0) == pytest.approx([5.0, 5.0])  # the 5 m room
    measured = [b.column("Scalars:scalars") for b in got["/rotors/measured/r0"]]
    assert sum(len(c) for c in measured) == 10  # one per telemetry sample in the window


def test_uncertainty_ellipse_has_the_two_sigma_axes():
    pts = ellipse(np.array([1.0, 2.0]), np.array([[0.04, 0.0], [0.0, 0.01]]))
    assert np.ptp(pts[:, 0]) == pytest.approx(4 * 0.2, rel=1e-3)
    assert np.ptp(pts[:, 1]) == pytest.approx(4 * 0.1, rel=1e-3)
