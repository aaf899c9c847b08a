"""A 3-D calibration flight carries the flight controller's heights into the fit: each window holds
the FC's height at its centre (the barometer plus the height prior's offset, companion.height_prior),
built by the one `LocalizerTask.build_window` the daemon and the replay share; `rotorloc calibrate`
gives them to `calibrate(heights_m=)` in a 3-D room and refuses a recording without them; the 3-D
script hovers at two heights, neither the room's middle (benchmarks/RESULTS.md, cal3d)."""

from __future__ import annotations

import asyncio
import dataclasses
import math
from types import SimpleNamespace

import h5py
import numpy as np
import pytest
from rotorloc.companion import offline
from rotorloc.companion.calibration_flight import (
    CALIBRATION_HEIGHTS_3D_M,
    CALIBRATION_SPOTS,
    CALIBRATION_Z_M,
    calibration_heights,
    calibration_script,
    calibration_windows,
    fit_recording,
    script_duration_s,
    window_heights,
)
from rotorloc.companion.config import CompanionConfig
from rotorloc.companion.localizer import LocalizerTask
from rotorloc.companion.mavlink.link import LinkConfig
from rotorloc.companion.recording import load
from rotorloc.companion.simulated_recording import SimulatedFlight, simulate_recording
from rotorloc.companion.telemetry import HEIGHT_HOLD_S, Telemetry
from rotorloc.companion.windows import Window
from rotorloc.sim.config import load_scene
from rotorloc.sim.demo import PAPER_ROOM
from rotorloc.sim.mock_fc.baro import BaroConfig
from rotorloc.sim.mock_fc.clock import WorldClock
from rotorloc.sim.mock_fc.ekf_height import SITE_BARO_ALTITUDE_M
from rotorloc.sim.mock_fc.flight import FlightScript
from rotorloc.sim.mock_fc.server import MockFcConfig, MockFlightController

ROOM_3D = "room3d-5x5x3"
BARO_BIAS_M = 0.2  # sim.mock_fc.baro's default: what the simulated recording's heights are off by
# one still hover in the 3-D room: 4 windows, a hold whose 2 inner windows are fitted
FLIGHT_3D = SimulatedFlight(
    flight_script="move:1.8,3.1,1.2:0.3;hover:600",
    duration_s=2.4,
    plan_start_s=0.3,
    scene=ROOM_3D,
    block_frames=8192,
)


def _task(telem: Telemetry) -> LocalizerTask:
    cfg = CompanionConfig(link=LinkConfig(url="udpout://127.0.0.1:1"))
    plan = SimpleNamespace(plan=SimpleNamespace(period_s=0.34))
    return LocalizerTask(cfg, None, telem, plan, None, None, None, 16000.0)


def _climb(altitude: bool = True) -> tuple[MockFlightController, Telemetry]:
    """The mock FC climbing 1.2 → 1.8 m over 2 s from world time 1 s, its barometer 0.3 m high and
    exact; the companion's telemetry fed its LOCAL_POSITION_NED (30 Hz) and ALTITUDE (10 Hz) frames
    as they come off the wire, for 2 s."""
    clock = WorldClock(real_time=False)
    baro = BaroConfig(bias_m=0.3, walk_m_per_sqrt_s=0.0, noise_std_m=0.0)
    fc = MockFlightController(MockFcConfig(flight_script="hover:1;move:2.5,2.5,1.8:2;hover:600", baro=baro), clock)
    parser, telem = fc.d.MAVLink(None), Telemetry()
    for k in range(60):
        clock.advance(1 / 30)
        names = ["LOCAL_POSITION_NED"] + (["ALTITUDE"] if altitude and k % 3 == 0 else [])
        for name in names:
            msg = parser.decode(bytearray(fc.build_message(name).pack(fc.mav)))
            telem.ingest(msg, clock.now(), fc.d, 1.0)
    return fc, telem


def test_a_window_s_height_is_the_fc_s_at_its_centre_from_the_barometer():
    """While the drone climbs, the window's height is the FC's at the window's centre (not the last
    sample's, 0.2 s later and 9 cm higher here): the barometer's altitude there plus the offset learnt from
    LOCAL_POSITION_NED (−down, the scene's z: origin on the floor)."""
    fc, telem = _climb()
    task = _task(telem)
    mid_world_s = 1.8
    mid_fc_s = fc.clock.fc_time_s(mid_world_s)
    want = fc.flight.pose(mid_world_s).z_m + 0.3
    assert want - 0.3 - 1.2 > 0.2 and fc.flight.pose(2.0).z_m - (want - 0.3) > 0.05  # mid-climb
    assert task.fc_height_m(mid_fc_s) == pytest.approx(want, abs=2e-3)
    assert task.height.offset_m == pytest.approx(-SITE_BARO_ALTITUDE_M, abs=1e-3)
    # once our heights are published the offset is kept: LOCAL_POSITION_NED (then perhaps our own
    # z fed back) no longer moves the window's height, the barometer does
    task.height.published = True
    telem.heights.append((telem.heights[-1][0] + 0.01, 2.7))
    assert task.fc_height_m(mid_fc_s) == pytest.approx(want, abs=2e-3)
    # before the first sample, and beyond the hold after the last: none
    first_fc_s, last_fc_s = telem.heights[0][0], telem.baro_altitudes[-1][0]
    assert math.isnan(task.fc_height_m(first_fc_s - 0.1))
    assert math.isnan(task.fc_height_m(last_fc_s + HEIGHT_HOLD_S + 0.1))


def test_without_altitude_the_window_s_height_is_local_position_ned_s_and_without_either_none():
    fc, telem = _climb(altitude=False)
    mid_fc_s = fc.clock.fc_time_s(1.8)
    assert _task(telem).fc_height_m(mid_fc_s) == pytest.approx(fc.flight.pose(1.8).z_m + 0.3, abs=2e-3)
    assert math.isnan(_task(Telemetry()).fc_height_m(mid_fc_s))


@pytest.fixture(scope="module")
def recording_3d(tmp_path_factory):
    return simulate_recording(tmp_path_factory.mktemp("rec3d") / "hover.h5", FLIGHT_3D)


def _replayed(path) -> list[Window]:
    windows: list[Window] = []
    asyncio.run(offline.replay(load(path), None, windows=windows))
    return windows


def test_replayed_windows_carry_the_recorded_fc_height(recording_3d):
    """Offline, through the same build_window: the recording's LOCAL_POSITION_NED / ALTITUDE give
    each window the FC's height, the truth's 1.2 m plus the mock barometer's bias (its white noise:
    3 cm a sample, in both the altitude and the offset learnt from LOCAL_POSITION_NED)."""
    windows = _replayed(recording_3d)
    assert len(windows) >= 4
    h = np.array([w.height_m for w in windows])
    np.testing.assert_allclose(h, 1.2 + BARO_BIAS_M, atol=0.2)


class _Reached(Exception):
    """`calibrate` was called: what it got is kept, the fit itself is not run."""


def test_calibrate_gets_the_3d_recording_s_heights_of_the_windows_it_fits(recording_3d, tmp_path, monkeypatch):
    from rotorloc.models.physics import calibration

    got: dict = {}

    def reached(base, signals, phases, azimuths_rad, localizer, scene_name, cfg, heights_m=None):
        got.update(is_3d=base.room.is_3d, n=signals.shape[0], heights_m=heights_m)
        raise _Reached

    monkeypatch.setattr(calibration, "calibrate", reached)
    with pytest.raises(_Reached):
        fit_recording(recording_3d, 6, tmp_path / "cal.json")
    chosen = calibration_windows(_replayed(recording_3d), load_scene(ROOM_3D).period_s, 6)
    assert got["is_3d"] and got["n"] == len(chosen) >= 2
    np.testing.assert_allclose(got["heights_m"], [w.height_m for w in chosen])
    np.testing.assert_allclose(got["heights_m"], 1.2 + BARO_BIAS_M, atol=0.2)


def test_a_3d_recording_without_fc_heights_is_refused_saying_so(recording_3d, tmp_path):
    """The same flight with the FC reporting no height (LOCAL_POSITION_NED's z and ALTITUDE's
    altitude NaN; its velocities still say the drone hovers): one line naming what is missing."""
    from rotorloc.sim.mavlink_dialect.build import load_dialect

    d = load_dialect()
    cut = tmp_path / "no_height.h5"
    cut.write_bytes(recording_3d.read_bytes())
    parser, blanked = d.MAVLink(None), 0
    with h5py.File(cut, "a") as f:
        frames = f["mavlink/frames"]
        for i in range(frames.shape[0]):
            msg = parser.decode(bytearray(frames[i].tobytes()))
            if msg.get_type() not in ("LOCAL_POSITION_NED", "ALTITUDE"):
                continue
            setattr(msg, "z" if msg.get_type() == "LOCAL_POSITION_NED" else "altitude_monotonic", math.nan)
            mav = d.MAVLink(None, srcSystem=msg.get_srcSystem(), srcComponent=msg.get_srcComponent())
            frames[i] = np.frombuffer(msg.pack(mav), dtype=np.uint8)
            blanked += 1
    assert blanked > 50
    with pytest.raises(ValueError, match=r"3-D calibration needs the flight controller's height") as exc:
        fit_recording(cut, 6, tmp_path / "cal.json")
    assert "2 of the 2 windows to fit have none" in str(exc.value) and "\n" not in str(exc.value)
    assert not (tmp_path / "cal.json").exists()


def test_window_heights_are_for_3d_rooms_only_and_each_window_needs_one():
    sig, ph = np.zeros((8, 4)), np.zeros((4, 4))
    w = [Window(t, sig, ph, 0.0, 0.0, t, 0.0, height_m=z) for t, z in ((1.0, 1.3), (2.0, 1.9))]
    room_3d, room_2d = load_scene(ROOM_3D).room, load_scene(PAPER_ROOM).room
    np.testing.assert_allclose(window_heights(w, room_3d, "rec.h5"), [1.3, 1.9])
    unknown = [*w, dataclasses.replace(w[0], fc_start_s=3.25, height_m=math.nan)]
    assert window_heights(unknown, room_2d, "rec.h5") is None  # 2-D: not asked for
    with pytest.raises(ValueError, match=r"rec.h5: .* 1 of the 3 windows to fit have none \(FC 3.25 s"):
        window_heights(unknown, room_3d, "rec.h5")


def _holds(script: str, room) -> set[tuple[float, float, float, int]]:
    """(x, y, z, azimuth°) of every still pose of the flight."""
    flight = FlightScript(script, room=None if room.is_3d else room)  # (its wall check is 2-D only)
    poses = [flight.pose(float(t)) for t in np.arange(0.0, script_duration_s(script), 0.05)]
    still = [p for p in poses if math.hypot(p.vx_m_s, p.vy_m_s) < 1e-9 and abs(p.yaw_rate_rad_s) < 1e-9]
    return {
        (round(p.x_m, 3), round(p.y_m, 3), round(p.z_m, 3), round(math.degrees(p.azimuth_rad) % 360)) for p in still
    }


def test_the_3d_calibration_flight_hovers_at_two_heights_neither_the_room_s_middle():
    room = load_scene(ROOM_3D).room
    script = calibration_script(room)
    assert calibration_heights(room) == CALIBRATION_HEIGHTS_3D_M == (1.2, 1.8)
    mid = 0.5 * (room.floor_m + room.ceiling_m)
    assert len(CALIBRATION_HEIGHTS_3D_M) == 2 and all(abs(z - mid) >= 0.25 for z in CALIBRATION_HEIGHTS_3D_M)
    (x0, y0), (x1, y1) = CALIBRATION_SPOTS
    want = {(x, y, z, a) for x, y, z in ((x0, y0, 1.2), (x1, y1, 1.8)) for a in (0, 120, 240)}
    holds = _holds(script, room)
    assert want <= holds and {h[2] for h in holds} == {1.2, 1.8}
    # the same flight otherwise, as short as the 2-D one, which stays at one height
    flat = calibration_script()
    assert script_duration_s(script) == script_duration_s(flat) == 48.0
    assert {h[2] for h in _holds(flat, load_scene(PAPER_ROOM).room)} == {CALIBRATION_Z_M}
    low = dataclasses.replace(room, ceiling_m=1.6)
    with pytest.raises(ValueError, match=r"calibration heights \[1.8\] m are not between"):
        calibration_script(low)


def test_the_calibrated_estimator_hands_the_barometers_height_to_its_search():
    """The companion gives a 3-D search the flight controller's height only where the estimator's
    `estimate` takes one (`models.harness.estimate_keywords`). The calibrated estimator took
    none, so its search ran without it and fell into the floor/ceiling twin (the 3-D airframe demo:
    every estimate 0.5 m off the barometer); it now passes it on where its inner estimator takes it."""
    import inspect

    import torch
    from rotorloc.models.harness import Estimate
    from rotorloc.models.physics.calibration import CalibratedEstimator, Calibration
    from rotorloc.sim.config import load_scene

    seen: list[dict] = []

    class Inner:
        def estimate(self, signals, phases, azimuth_rad, height_prior_m=None, height_prior_std_m=None):
            seen.append({"height_prior_m": height_prior_m, "height_prior_std_m": height_prior_std_m})
            return Estimate(torch.zeros(1, 3), None, torch.ones(1, dtype=torch.bool))

    class Plain:  # an estimator without a height prior (a learned one)
        def estimate(self, signals, phases, azimuth_rad):
            return Estimate(torch.zeros(1, 3), None, torch.ones(1, dtype=torch.bool))

    scene = load_scene(ROOM_3D)
    cal = Calibration.nominal(scene, ROOM_3D)
    n = scene.period_samples
    sig, ph = torch.zeros(1, scene.mics.n_mics, n), torch.zeros(1, scene.drone.n_rotors, n)
    est = CalibratedEstimator(lambda s: Inner(), scene, cal)
    assert "height_prior_m" in inspect.signature(est.estimate).parameters
    est.estimate(sig, ph, torch.zeros(1), height_prior_m=torch.tensor([1.4]), height_prior_std_m=0.3)
    assert float(seen[-1]["height_prior_m"][0]) == pytest.approx(1.4) and seen[-1]["height_prior_std_m"] == 0.3
    plain = CalibratedEstimator(lambda s: Plain(), scene, cal)
    assert plain.estimate(sig, ph, torch.zeros(1), height_prior_m=torch.tensor([1.4])).ok.all()  # not passed on


def test_a_3d_calibrations_variance_widens_the_height_too():
    """`position_variance_m2` is the calibration's variance per position coordinate, z included
    in a 3-D room (`calibrate`); the calibrated estimator adds it to each of them, not to x and
    y alone."""
    import torch
    from rotorloc.models.harness import Estimate
    from rotorloc.models.physics.calibration import CalibratedEstimator, Calibration
    from rotorloc.sim.config import load_scene

    class Inner:
        def estimate(self, signals, phases, azimuth_rad):
            return Estimate(torch.zeros(1, 3), 1e-4 * torch.eye(3)[None], torch.ones(1, dtype=torch.bool))

    scene = load_scene(ROOM_3D)
    cal = Calibration.nominal(scene, ROOM_3D)
    cal.position_variance_m2 = 4e-4
    n = scene.period_samples
    sig, ph = torch.zeros(1, scene.mics.n_mics, n), torch.zeros(1, scene.drone.n_rotors, n)
    cov = CalibratedEstimator(lambda s: Inner(), scene, cal).estimate(sig, ph, torch.zeros(1)).covariance_m2
    torch.testing.assert_close(cov[0], 5e-4 * torch.eye(3))
