"""The rerun live view writes what it says: read the .rrd back and check the entities and values
(the room and the drone, the fix with its 2σ ellipse against the truth, refused windows with their
reason, waveforms that are not a flat band, the spectrogram's axes, the plan against its limit)."""

from __future__ import annotations

import numpy as np
import pytest
from rotorloc.companion.aggregate import Fix
from rotorloc.companion.config import ViewConfig
from rotorloc.companion.liveview import LiveView, ellipse
from rotorloc.companion.liveview_layout import WAVE_HEIGHT, accel_peaks, body_outline
from rotorloc.companion.telemetry import RotorSample, Telemetry
from rotorloc.companion.windows import Window
from rotorloc.sim.constants import MIC_RING_RADIUS_M, PERIOD_SAMPLES, WINDOW_SAMPLES
from rotorloc.sim.limits import PhysicalLimits
from rotorloc.sim.mock_fc.flight import Pose
from rotorloc.sim.modulation_plot import accel_limit
from rotorloc.sim.presets import preset
from rotorloc.sim.scene import Scene

rerun_chunk = pytest.importorskip("rerun.chunk")
SCENE = Scene()


def _window(scene: Scene) -> tuple[Window, Telemetry]:
    t = np.arange(WINDOW_SAMPLES) / scene.model_rate_hz
    # microphone m at amplitude 10^-m: scaled to one peak, all but mic 0 would be flat lines
    sig = np.stack([10.0**-m * np.sin(2 * np.pi * 47 * t + m) for m in range(8)])
    phases = preset("slow_sine").phase_samples(PERIOD_SAMPLES).numpy()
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


def _values(got: dict, entity: str, column: str) -> list:
    return [v for b in got[entity] if column in b.schema.names for v in b.column(column).to_pylist() if v is not None]


def _truth(fc_s: float) -> Pose:
    return Pose(fc_s, 2.4 + 0.01 * (fc_s - 100.0), 2.6, 1.2, 0.3)


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    path = tmp_path_factory.mktemp("view") / "live.rrd"
    view = LiveView.from_config(ViewConfig(mode="save", path=str(path)), SCENE, truth=_truth)
    view.refused(99.66, "audio gap")
    w, tm = _window(SCENE)
    fix = Fix(100.17, np.array([2.45, 2.55]), np.array([[0.01, 0.0], [0.0, 0.04]]), 5, 1.0, 0.05, True, "")
    view.window(w, np.array([2.5, 2.5]), fix, tm)
    view.close()
    return _read(path)


def test_the_room_holds_walls_drone_fix_ellipse_truth_and_trail(recording):
    got = recording
    for entity in (
        "/room/walls",
        "/room/drone/arms",
        "/room/drone/rotors",
        "/room/drone/heading",
        "/room/fix",
        "/room/uncertainty",
        "/room/window",
        "/room/truth",
        "/room/trail/truth",
        "/legend",
    ):
        assert entity in got, f"{entity} not logged"
    walls = _values(got, "/room/walls", "LineStrips2D:strips")[0][0]
    assert np.ptp(np.array(walls), axis=0) == pytest.approx([5.0, 5.0])  # the 5 m room
    assert _values(got, "/room/fix", "Points2D:positions")[0][0] == pytest.approx([2.45, 2.55], abs=1e-6)
    mics = np.array(_values(got, "/room/drone/mics", "Points2D:positions")[0])
    assert mics.shape == (8, 2)
    assert np.linalg.norm(mics - [2.45, 2.55], axis=1) == pytest.approx(np.full(8, MIC_RING_RADIUS_M), abs=1e-5)
    heading = _values(got, "/room/drone/heading", "Arrows2D:vectors")[0][0]
    assert np.arctan2(heading[1], heading[0]) == pytest.approx(0.3, abs=1e-6)  # the window's azimuth


def test_truth_is_logged_at_refused_windows_too_and_the_refusal_carries_its_reason(recording):
    truths = _values(recording, "/room/truth", "Points2D:positions")
    assert len(truths) == 2  # the refused window and the accepted one
    assert truths[0][0] == pytest.approx([2.4 - 0.0034, 2.6], abs=1e-5)
    assert _values(recording, "/room/refused", "Points2D:labels") == [["audio gap"]]
    assert any("refused: audio gap" in t for row in _values(recording, "/log", "TextLog:text") for t in row)
    err = _values(recording, "/accuracy/error_m", "Scalars:scalars")
    assert err[0][0] == pytest.approx(np.hypot(2.45 - 2.4, 2.55 - 2.6), rel=1e-6)


def test_waveforms_are_one_visible_trace_per_microphone_on_a_time_axis(recording):
    strips = [np.array(s) for s in _values(recording, "/audio/waveform", "LineStrips2D:strips")[0]]
    assert len(strips) == 8
    assert strips[0][-1, 0] == pytest.approx(1e3 * (WINDOW_SAMPLES - 1) / SCENE.model_rate_hz, rel=1e-5)  # ms
    for m, s in enumerate(strips):  # mic 7 is 10⁷ × quieter than mic 0 and still fills its lane
        assert np.ptp(s[:, 1]) == pytest.approx(0.9 * WAVE_HEIGHT, rel=1e-3)
        assert np.mean(s[:, 1]) == pytest.approx((7 - m) * WAVE_HEIGHT, abs=0.05 * WAVE_HEIGHT)


def test_the_spectrogram_has_frequency_and_time_ticks(recording):
    assert "/audio/spectrogram/image" in recording
    labels = _values(recording, "/audio/spectrogram/ticks", "Points2D:labels")[0]
    assert "0 Hz" in labels and "1500 Hz" in labels and "0 ms" in labels and "300 ms" in labels


def test_the_plan_is_drawn_against_its_acceleration_limit(recording):
    limit = _values(recording, "/rotors/accel/limit", "Scalars:scalars")[0][0]
    assert limit == pytest.approx(accel_limit(PhysicalLimits())) and limit == pytest.approx(2094.4, abs=0.1)
    peak = _values(recording, "/rotors/accel/r0", "Scalars:scalars")[0][0]
    assert 0 < peak < limit
    assert len(_values(recording, "/rotors/phase/measured/r0", "Scalars:scalars")) == 10  # one per telemetry sample
    for entity in ("/aggregate/windows", "/aggregate/healthy", "/accuracy/spread_m"):
        assert entity in recording  # each quantity its own series (and view)


def test_a_run_without_estimates_still_shows_where_the_drone_flew(tmp_path):
    path = tmp_path / "empty.rrd"
    track = [(100.0 + 0.1 * k, _truth(100.0 + 0.1 * k)) for k in range(20)]
    view = LiveView.from_config(ViewConfig(mode="save", path=str(path)), SCENE, truth=_truth, truth_track=lambda: track)
    view.close()
    got = _read(path)
    assert len(_values(got, "/room/truth", "Points2D:positions")) == 20
    assert "/room/trail/truth" in got and "/room/fix" not in got


def test_accel_peak_of_a_sine_is_amplitude_times_omega_squared():
    n, period = PERIOD_SAMPLES, SCENE.period_s
    t = np.arange(n) / n * period
    w = 2 * np.pi * 3 / period
    assert accel_peaks(0.2 * np.sin(w * t)[None], period)[0] == pytest.approx(0.2 * w**2, rel=1e-3)


def test_body_outline_puts_the_rotors_at_the_airframe_geometry():
    b = body_outline(SCENE, np.array([1.0, 2.0]), np.pi / 2)
    centres = np.asarray(SCENE.drone.rotor_centres_m)
    rotated = np.stack([-centres[:, 1], centres[:, 0]], 1) + [1.0, 2.0]
    assert b["arms"][:, 1] == pytest.approx(rotated)
    assert np.linalg.norm(b["rotors"][0] - rotated[0], axis=1) == pytest.approx(SCENE.drone.rotor_radius_m)


def test_uncertainty_ellipse_has_the_two_sigma_axes():
    pts = ellipse(np.array([1.0, 2.0]), np.array([[0.04, 0.0], [0.0, 0.01]]))
    assert np.ptp(pts[:, 0]) == pytest.approx(4 * 0.2, rel=1e-3)
    assert np.ptp(pts[:, 1]) == pytest.approx(4 * 0.1, rel=1e-3)


def test_a_web_viewer_that_cannot_start_says_why_at_once():
    """A busy web port: the rerun viewer's own reason, within seconds (it was thrown away, and a
    traceback came 12 s later)."""
    import shutil
    import socket
    import sys
    import time
    from pathlib import Path

    from rotorloc.companion.config import ViewConfig
    from rotorloc.companion.liveview import LiveView
    from rotorloc.sim.scene import Scene

    if not (Path(sys.executable).parent / "rerun").exists() and shutil.which("rerun") is None:
        pytest.skip("needs the rerun CLI (rerun-sdk)")
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        t0 = time.monotonic()
        with pytest.raises(RuntimeError, match="the rerun viewer exited .*[Aa]ddress already in use"):
            LiveView.from_config(ViewConfig(mode="web", web_port=busy.getsockname()[1]), Scene())
        assert time.monotonic() - t0 < 10.0


def test_a_3d_fix_is_drawn_on_the_plan_with_its_height_beside(tmp_path):
    """A 3-D localizer's fix (x, y, z) and (3, 3) covariance: the plan view gets (x, y) and the
    horizontal ellipse, the height its own scalar (the 3-D room's demo, companion.demo)."""
    from rotorloc.sim.config import load_scene

    scene = load_scene("room3d-5x5x3")
    path = tmp_path / "live3d.rrd"
    view = LiveView.from_config(ViewConfig(mode="save", path=str(path)), scene, truth=_truth)
    w, tm = _window(scene)
    cov = np.diag([0.01, 0.04, 0.09])
    fix = Fix(100.17, np.array([2.45, 2.55, 1.3]), cov, 5, 1.0, 0.05, True, "")
    view.window(w, np.array([2.5, 2.5, 1.25]), fix, tm)
    view.close()
    got = _read(path)
    assert _values(got, "/room/fix", "Points2D:positions")[0][0] == pytest.approx([2.45, 2.55], abs=1e-6)
    assert _values(got, "/room/window", "Points2D:positions")[0][0] == pytest.approx([2.5, 2.5], abs=1e-6)
    assert _values(got, "/aggregate/height_m", "Scalars:scalars")[0][0] == pytest.approx(1.3)
    ring = np.array(_values(got, "/room/uncertainty", "LineStrips2D:strips")[0][0])
    assert ring[:, 1].max() - 2.55 == pytest.approx(2 * 0.2, rel=1e-3)  # 2σ of y, not of z
