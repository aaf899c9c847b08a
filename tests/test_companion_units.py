"""Companion building blocks against closed forms: config errors, ring buffer and gaps,
resampling, order-tracking fit, telemetry checks, NED publishing, aggregation."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from rotorloc.companion.aggregate import Aggregator, azimuth_spread
from rotorloc.companion.config import ConfigError, LocalizerConfig, PublishConfig, config_from_dict, load_config
from rotorloc.companion.mavlink.timesync import ClockMapper
from rotorloc.companion.publisher import Publisher, azimuth_from_yaw, covariance_urt, room_to_ned_matrix
from rotorloc.companion.resample import resample_at
from rotorloc.companion.ring import AudioRing
from rotorloc.companion.telemetry import RotorSample, Telemetry
from rotorloc.companion.windows import WindowRejected, check_audio, window_phases

EXAMPLE = "companion/data/companion.toml"


# --- config -------------------------------------------------------------------------------


def test_example_config_loads_with_documented_defaults():
    cfg = load_config(EXAMPLE)
    assert cfg.link.url == "udpout://127.0.0.1:14580"
    assert cfg.audio.channel_map == list(range(8))
    assert cfg.modulation.plan == "preset:slow_sine"


@pytest.mark.parametrize(
    "patch, field",
    [
        ({"audio": {"rate_hz": -1.0}}, "audio.rate_hz"),
        ({"audio": {"rate_hz": "fast"}}, "audio.rate_hz"),
        ({"audio": {"chanel_map": [0]}}, "audio.chanel_map"),
        ({"modulation": {"min_altitude_m": 5.0}}, "modulation.min_altitude_m"),
        ({"link": {"url": "udpout://127.0.0.1:1", "fc_system_id": 0}}, "link.fc_system_id"),
        ({"view": {"mode": "save"}}, "view.path"),
        ({"bogus": {}}, "bogus"),
    ],
)
def test_config_errors_name_the_field(patch, field):
    data = {"link": {"url": "udpout://127.0.0.1:14580"}}
    for section, values in patch.items():
        data.setdefault(section, {}).update(values)
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        config_from_dict(data)


def test_config_requires_link_url():
    with pytest.raises(ConfigError, match=r"link\.url"):
        config_from_dict({"audio": {}})


# --- ring buffer --------------------------------------------------------------------------


def test_ring_returns_written_frames_exactly_and_maps_time():
    ring = AudioRing(2, 1000.0, 4096)
    for k in range(4):
        block = np.arange(100 * k, 100 * (k + 1), dtype=np.float32)[:, None] * [1, -1]
        ring.write(block, 10.0 + 0.1 * k)
    data, gap = ring.read(50, 300)
    assert not gap
    assert np.array_equal(data[:, 0], np.arange(50, 350, dtype=np.float32))
    assert np.array_equal(data[:, 1], -data[:, 0])
    assert ring.time_of_frame(250) == pytest.approx(10.25)
    assert ring.frame_of_time(10.25) == pytest.approx(250)


def test_ring_timestamp_jump_is_a_gap_and_overwritten_frames_are_refused():
    ring = AudioRing(1, 1000.0, 1000, gap_tolerance_frames=5)
    ring.write(np.zeros((100, 1), np.float32), 0.0)
    ring.write(np.ones((100, 1), np.float32), 0.150)  # 50 frames missing
    assert ring.stats.gaps == 1 and ring.stats.gap_frames == 50
    assert ring.read(0, 100)[1] is False
    assert ring.read(90, 20)[1] is True  # touches the gap
    assert ring.read(150, 100)[1] is False  # after the gap, time-consistent
    assert ring.time_of_frame(150) == pytest.approx(0.150)
    ring.write(np.ones((900, 1), np.float32), 0.250)
    assert ring.read(0, 10) is None  # overwritten


def test_ring_overflow_flag_marks_the_block():
    ring = AudioRing(1, 1000.0, 1000)
    ring.write(np.zeros((10, 1), np.float32), 0.0)
    ring.write(np.zeros((10, 1), np.float32), 0.010, overflow=True)
    assert ring.read(0, 10)[1] is False and ring.read(10, 10)[1] is True


def test_ring_settling_blocks_are_kept_out_of_windows_but_not_counted_as_gaps():
    ring = AudioRing(1, 1000.0, 1000)
    ring.write(np.zeros((10, 1), np.float32), 0.0, settling=True)
    ring.write(np.zeros((10, 1), np.float32), 0.010)
    assert ring.read(0, 10)[1] is True and ring.read(10, 10)[1] is False
    assert ring.stats.gaps == 0 and ring.stats.settling == 1


# --- resampling ---------------------------------------------------------------------------


def test_resample_is_exact_for_in_band_tones_and_rejects_aliases():
    fs_in, fs_out = 48000.0, 3003.7356
    n = np.arange(48000)
    t_out = 0.3 + np.arange(1025) / fs_out
    tone = np.sin(2 * np.pi * 141.0 * n / fs_in)[:, None]
    y = resample_at(tone, fs_in, 0.0, t_out, fs_out)
    assert np.max(np.abs(y[0] - np.sin(2 * np.pi * 141.0 * t_out))) < 1e-4
    # 2000 Hz would alias to 1003.7 Hz at the model rate; the low-pass removes it.
    alias = np.sin(2 * np.pi * 2000.0 * n / fs_in)[:, None]
    assert np.max(np.abs(resample_at(alias, fs_in, 0.0, t_out, fs_out))) < 1e-3


def test_resample_refuses_output_without_enough_input():
    with pytest.raises(ValueError, match="input on each side"):
        resample_at(np.zeros((100, 1)), 48000.0, 0.0, np.array([0.0]), 3000.0)


# --- order tracking -----------------------------------------------------------------------


def _samples(c, d, period, omega, plan, times, noise=0.0, seed=0):
    rng = np.random.default_rng(seed)
    grid = np.arange(plan.shape[1]) * period / plan.shape[1]
    out = []
    for t in times:
        phi = np.array([np.interp(t, grid, p, period=period) for p in plan])
        theta = omega * t + phi + c + d * t + rng.normal(0, noise, len(c))
        out.append(RotorSample(t, theta, np.full(len(c), omega), phi, phi, 1, 2, t, "dialect"))
    return out


def test_window_phases_recover_offset_and_rate_and_reject_a_plan_not_followed():
    period, omega = 0.3409, 147.446
    grid = np.arange(1024) * period / 1024
    plan = np.stack([0.3 * np.sin(2 * np.pi * grid / period + r) for r in range(4)])
    c = np.array([0.1, -2.0, 3.0, 0.5])
    times = np.arange(0, period, 0.02)
    ph, rms, d = window_phases(_samples(c, -0.07, period, omega, plan, times, 0.002), 0.0, plan, period, omega)
    assert d == pytest.approx(-0.07, abs=0.02)
    assert rms < 0.004
    expected = plan + (c - 0.07 * period / 2)[:, None] - (-0.07) * period / 2
    assert np.max(np.abs(np.remainder(ph - expected + np.pi, 2 * np.pi) - np.pi)) < 0.01
    with pytest.raises(WindowRejected, match="does not follow the plan"):
        window_phases(_samples(c, 0.0, period, omega, -plan, times), 0.0, plan, period, omega)


def test_check_audio_rejects_nan_and_silence():
    with pytest.raises(WindowRejected, match="NaN"):
        check_audio(np.array([[0.1, np.nan]]))
    with pytest.raises(WindowRejected, match="zeros"):
        check_audio(np.zeros((2, 3)))


# --- telemetry ----------------------------------------------------------------------------


def _phase_msg(t_us, angle, rate=147.4, valid=0b1111, phase=0.0):
    return SimpleNamespace(
        time_usec=t_us,
        angle=[angle] * 4,
        angular_velocity=[rate] * 4,
        phase=[phase] * 4,
        phase_cmd=[0.0] * 4,
        plan_id=0,
        plan_state=0,
        valid=valid,
        plan_time=0.0,
    )


def test_telemetry_unwraps_angles_and_flags_garbled_messages():
    tm = Telemetry()
    dt = 0.02
    ang = 0.0
    for k in range(5):
        assert tm.on_rotor_phase(_phase_msg(int(k * dt * 1e6), math.remainder(ang, 2 * math.pi) % (2 * math.pi)), 1.0)
        ang += 147.4 * dt
    assert tm.rotors[-1].angle_rad[0] == pytest.approx(147.4 * 4 * dt, abs=1e-4)
    assert tm.rotor_fresh(1.0, 0.5) == (True, "")
    assert not tm.on_rotor_phase(_phase_msg(int(5 * dt * 1e6), (ang + 1.5) % (2 * math.pi)), 1.1)
    assert "angle jump" in tm.rotor_fresh(1.1, 0.5)[1]
    assert not tm.on_rotor_phase(_phase_msg(int(6 * dt * 1e6), float("nan")), 1.2)
    assert not tm.on_rotor_phase(_phase_msg(int(7 * dt * 1e6), 0.0, valid=0b0111), 1.3)
    assert tm.stats.garbled == 3
    ok, why = Telemetry().rotor_fresh(5.0, 0.5)
    assert not ok and "no rotor phase" in why


def test_a_dialect_message_after_the_esc_fallback_is_not_an_angle_jump():
    """A stall (loaded host) makes the dialect stream look silent; the ESC_STATUS that
    arrives first is integrated from rpm across the gap — an angle with an unknown
    constant. The dialect message right after it is measured, not garbled."""
    tm = Telemetry()
    rate = lambda t: 147.4 + 9.0 * math.cos(2 * math.pi * t / 0.34)  # noqa: E731  a plan's speed
    angle = lambda t: 147.4 * t + 9.0 * 0.34 / (2 * math.pi) * math.sin(2 * math.pi * t / 0.34)  # noqa: E731
    assert tm.on_rotor_phase(_phase_msg(0, angle(0.0), rate(0.0)), 1.0)
    esc = SimpleNamespace(time_usec=400_000, rpm=[round(rate(0.4) * 60 / (2 * math.pi))] * 4)
    tm.on_esc_status(esc, 1.45, dialect_timeout_s=0.3)
    assert tm.rotors[-1].source == "esc_rpm"
    t = 0.41
    assert tm.on_rotor_phase(_phase_msg(410_000, angle(t) % (2 * math.pi), rate(t)), 1.45), tm.last_reason
    assert tm.stats.garbled == 0 and tm.rotors[-1].source == "dialect"
    assert tm.rotors[-1].angle_rad[0] % (2 * math.pi) == pytest.approx(angle(t) % (2 * math.pi))


def test_a_jump_right_after_the_esc_fallback_is_still_judged_by_the_last_measured_angle():
    """Only the companion stalled: the FC streamed on, so the dialect message after the
    fallback sample is 20 ms after the last measured one, and a 2 rad jump is caught."""
    tm = Telemetry()
    assert tm.on_rotor_phase(_phase_msg(0, 0.0), 1.0)
    tm.on_esc_status(SimpleNamespace(time_usec=10_000, rpm=[1408] * 4), 1.5, dialect_timeout_s=0.3)
    assert tm.rotors[-1].source == "esc_rpm"
    assert not tm.on_rotor_phase(_phase_msg(20_000, (147.4 * 0.02 + 2.0) % (2 * math.pi)), 1.5)
    assert "angle jump 2.00 rad" in tm.last_reason


def test_telemetry_is_stale_after_the_timeout():
    tm = Telemetry()
    tm.on_rotor_phase(_phase_msg(0, 0.0), 10.0)
    ok, why = tm.rotor_fresh(10.6, 0.5)
    assert not ok and "stale" in why


# --- publishing and aggregation -----------------------------------------------------------


def test_room_frame_maps_to_north_aligned_ned():
    rot = room_to_ned_matrix(90.0)  # room +x = east
    assert np.allclose(rot @ [1, 0], [0, 1]) and np.allclose(rot @ [0, 1], [1, 0])
    assert azimuth_from_yaw(0.0, 90.0) == pytest.approx(math.pi / 2)  # facing north = +y
    rot0 = room_to_ned_matrix(0.0)  # room +x = north, +y = west
    assert np.allclose(rot0 @ [0, 1], [0, -1])


class _FakeLink:
    def __init__(self):
        from rotorloc.sim.mavlink_dialect import load_dialect

        self.dialect = load_dialect()

        self.mav = self.dialect.MAVLink(None)
        self.sent = []
        # The FC clock is the local one + 5 s (a real ClockMapper, fed one exact answer).
        self.clock_map = ClockMapper()
        self.clock_map.add_exchange(1.0, 6.0, 1.0)
        self.local_s = 0.0
        self.fc_synced = True  # PX4's TIMESYNC filter has converged

    def now(self):
        return self.local_s

    def send(self, msg):
        self.sent.append(msg)
        return True


def test_publisher_sends_rotated_position_and_covariance_and_refuses_unhealthy_fixes():
    link = _FakeLink()
    pub = Publisher(link, PublishConfig())
    agg = Aggregator(LocalizerConfig(aggregate_min_windows=2))
    f1 = agg.add(10.0, np.array([1.0, 2.0]), 0.0)
    assert not f1.healthy and not pub.vision(f1, 0.0, -1.2)
    f2 = agg.add(10.3, np.array([1.02, 2.0]), 0.5)
    link.local_s = 10.3 + 0.2 - 5.0  # sent 200 ms after its sample time
    assert f2.healthy and pub.vision(f2, 0.3, -1.2)
    msg = link.sent[-1]
    assert (msg.x, msg.y) == pytest.approx((2.0, 1.01), abs=1e-3)  # north = room y
    assert msg.usec == 5_300_000 and msg.z == pytest.approx(-1.2)  # our clock (PX4 sync_stamp)
    cov = f2.covariance_m2
    assert msg.covariance[0] == pytest.approx(cov[1, 1]) and msg.covariance[6] == pytest.approx(cov[0, 0])
    assert len(covariance_urt(np.eye(2), 1.0)) == 21


def test_publisher_sends_a_3d_fix_height_and_its_variance_in_ned():
    """A 3-D localizer's fix (x, y, z up from the floor): down = −z whatever the FC's own height,
    the (z, z) variance at URT index 11 and the horizontal–vertical terms (n,d) at 2, (e,d) at 7."""
    link = _FakeLink()
    pub = Publisher(link, PublishConfig())  # room +x = east
    agg = Aggregator(LocalizerConfig(aggregate_min_windows=2, max_spread_m=0.05))
    agg.add(10.0, np.array([1.0, 2.0, 1.30]), 0.0)
    fix = agg.add(10.3, np.array([1.02, 2.0, 1.50]), 0.5)  # 20 cm apart in z: still healthy (horizontal spread)
    assert fix.healthy and fix.position_m.shape == (3,) and fix.covariance_m2.shape == (3, 3)
    link.local_s = 10.3 + 0.2 - 5.0
    assert pub.vision(fix, 0.3, -0.7)  # the FC's −0.7 m is not what is sent
    msg = link.sent[-1]
    assert (msg.x, msg.y, msg.z) == pytest.approx((2.0, 1.01, -1.40), abs=1e-3)
    cov = fix.covariance_m2  # room (x, y, z) → NED (n, e, d) = (y, x, −z)
    assert msg.covariance[0] == pytest.approx(cov[1, 1]) and msg.covariance[6] == pytest.approx(cov[0, 0])
    assert msg.covariance[11] == pytest.approx(cov[2, 2]) and cov[2, 2] > 0.01 * 0.2  # z's scatter, not 100 m²
    assert msg.covariance[2] == pytest.approx(-cov[1, 2]) and msg.covariance[7] == pytest.approx(-cov[0, 2])
    assert msg.covariance[7] != 0.0  # x and z moved together between the two windows
    with pytest.raises(ValueError, match="expected .3, 3. alone or .2, 2. and z"):
        covariance_urt(np.eye(3), 1.0)
    with pytest.raises(ValueError, match="coordinates mixed"):
        agg.add(10.6, np.array([1.0, 2.0]), 1.0)


def test_publisher_never_sends_an_estimate_older_than_the_cap_at_send_time():
    """A healthy fix 0.61 s old at send time is refused (EKF2_DELAY_MAX 600 ms); 0.59 s is sent."""
    link = _FakeLink()
    pub = Publisher(link, PublishConfig())
    assert pub.cfg.max_estimate_age_s == pytest.approx(0.6)
    agg = Aggregator(LocalizerConfig(aggregate_min_windows=1))
    fix = agg.add(50.0, np.array([1.0, 2.0]), 0.0)
    link.local_s = 50.61 - 5.0
    assert fix.healthy and not pub.vision(fix, 0.0, -1.2)
    assert pub.stale == 1 and pub.last_age_s == pytest.approx(0.61) and not link.sent
    link.local_s = 50.59 - 5.0
    assert pub.vision(fix, 0.0, -1.2) and len(link.sent) == 1
    link.clock_map.reset("test")  # FC clock unknown: its age cannot be known, nothing is sent
    assert not pub.vision(fix, 0.0, -1.2) and pub.stale == 2


def test_aggregator_median_resists_an_outlier_and_reports_spread():
    agg = Aggregator(LocalizerConfig(aggregate_min_windows=3, max_spread_m=0.5))
    for k, p in enumerate([[2.0, 2.0], [2.02, 2.0], [2.0, 2.02], [4.0, 4.0]]):
        fix = agg.add(float(k), np.array(p), 0.3 * k)
    assert np.linalg.norm(fix.position_m - [2.01, 2.01]) < 0.05
    assert fix.spread_m > 0.5 and not fix.healthy and "disagree" in fix.reason
    assert azimuth_spread(np.array([0.1, 6.2])) == pytest.approx(2 * math.pi - 6.1)


def test_config_file_paths_resolve_relative_to_the_config_and_keep_absolute_ones(tmp_path):
    cfg_file = tmp_path / "c.toml"
    cfg_file.write_text(
        '[link]\nurl = "udpout://127.0.0.1:1"\n[localizer]\ncheckpoint = "ck"\n[modulation]\nplan = "/abs/plan.json"\n'
    )
    cfg = load_config(cfg_file)
    assert cfg.localizer.checkpoint == str(tmp_path / "ck")
    assert cfg.modulation.plan == "/abs/plan.json"


def test_tracking_refines_from_the_last_estimate_alone_and_says_when_it_lost_the_fix():
    import torch
    from rotorloc.companion.estimator_worker import run_window

    class Est:
        def __init__(self, status):
            self.status, self.calls = status, []

        def fit(self, signals, phases, azimuth_rad, initial_m=None):
            self.calls.append(("fit", initial_m.reshape(-1).tolist()))
            r = type("R", (), {})()
            r.position_m, r.status = initial_m.reshape(1, 2).float() + 0.01, torch.tensor([self.status])
            return r

        def estimate(self, signals, phases, azimuth_rad):
            self.calls.append(("estimate", None))
            e = type("E", (), {})()
            e.position_m, e.ok = torch.tensor([[1.0, 1.0]]), torch.tensor([True])
            return e

    sig, ph = np.zeros((8, 1025), np.float32), np.zeros((4, 1024), np.float32)
    good = Est(0)
    pos, ok, _, _, _ = run_window(good, None, sig, ph, 0.0, np.array([2.0, 3.0]))
    assert good.calls == [("fit", [2.0, 3.0])] and ok and np.allclose(pos, [2.01, 3.01], atol=1e-6)
    lost = Est(2)  # stalled: not converged; a worker behind the windows has no time to search it too
    pos, ok, _, why, _ = run_window(lost, None, sig, ph, 0.0, np.array([2.0, 3.0]))
    assert [c[0] for c in lost.calls] == ["fit"] and not ok and why == "tracking lost: stalled"
    fresh = Est(0)
    run_window(fresh, None, sig, ph, 0.0)  # no start: the full search
    assert [c[0] for c in fresh.calls] == ["estimate"]


def test_the_configured_estimator_comes_from_the_registry():
    from rotorloc.companion.estimator import EstimatorLoadError, load_estimator
    from rotorloc.models.physics.ml_estimator import MaximumLikelihoodLocalizer
    from rotorloc.models.physics.posterior_mean import PosteriorMeanLocalizer
    from rotorloc.sim.scene import Scene

    scene = Scene()
    assert isinstance(load_estimator("physics", scene), MaximumLikelihoodLocalizer)
    assert isinstance(load_estimator("mmse", scene), PosteriorMeanLocalizer)
    with pytest.raises(EstimatorLoadError, match=r"unknown \(known: physics, demod-net, ml, mmse, neural\)"):
        load_estimator("kalman", scene)
    with pytest.raises(EstimatorLoadError, match="'ml' from runs/x failed to load"):
        load_estimator("ml", scene, "runs/x")  # the ML localizer loads no checkpoint


def test_the_start_is_timed_by_the_last_measured_angle_not_an_esc_rpm_sample(monkeypatch):
    """An ESC-rpm fallback sample (angle integrated, phase NaN) arriving while the plan uploads
    must not reach int(NaN) (it killed the commander task at load 15): the start is timed by the
    newest dialect sample, and with none the start is refused as a PlanError (→ nominal, hold)."""
    from collections import deque

    from rotorloc.companion import commander
    from rotorloc.companion.commander import ModulationCommander
    from rotorloc.companion.mavlink.plan_client import PlanError
    from rotorloc.companion.telemetry import RotorSample
    from rotorloc.sim.limits import PhysicalLimits

    limits = PhysicalLimits()
    omega, nan = limits.shaft_rate_rad_s, np.full(4, np.nan)
    dialect = RotorSample(10.0, np.full(4, 0.5), np.full(4, omega), np.zeros(4), np.zeros(4), 0, 0, 0.0, "dialect")
    esc = RotorSample(10.05, np.full(4, 7.9), np.full(4, omega), nan, nan, 0, 0, 0.0, "esc_rpm")
    monkeypatch.setattr(commander.time, "monotonic", lambda: 10.05 - 5.0)  # FC now 10.05 s (clock + 5 s)
    me = SimpleNamespace(
        telem=SimpleNamespace(rotors=deque([dialect, esc])),
        limits=limits,
        link=_FakeLink(),
        cfg=SimpleNamespace(start_lead_s=0.5),
    )
    t = ModulationCommander._index_mark_fc_s(me)  # type: ignore[arg-type]
    assert 10.55 <= t < 10.55 + 2 * math.pi / omega  # the first index mark after now + lead
    assert math.remainder(0.5 + omega * (t - 10.0), 2 * math.pi) == pytest.approx(0.0, abs=1e-6)  # angle 0 mod 2π
    me.telem.rotors = deque([esc])
    with pytest.raises(PlanError, match="ESC rpm fallback only"):
        ModulationCommander._index_mark_fc_s(me)  # type: ignore[arg-type]


def test_aggregator_weighs_windows_by_their_covariance_and_down_weights_an_outlier():
    """Two precise windows (σ 1 cm) and two vague ones (σ 10 cm) on either side: the fix follows the
    precise ones (an unweighted median would sit halfway); a window 1 m off (10σ) barely moves it."""
    agg = Aggregator(LocalizerConfig(aggregate_min_windows=3, max_spread_m=2.0))
    precise, vague = np.eye(2) * 0.01**2, np.eye(2) * 0.1**2
    windows = [([2.0, 2.0], precise), ([2.0, 2.0], precise), ([2.1, 2.0], vague), ([2.1, 2.0], vague)]
    for k, (p, c) in enumerate(windows):
        fix = agg.add(float(k), np.array(p), 0.3 * k, c)
    assert fix.position_m[0] == pytest.approx(2.0 + 0.1 * 2 / 202, abs=1e-3)  # information-weighted: 2.001
    assert np.sqrt(fix.covariance_m2[0, 0]) < 0.01  # the fused information, not the scatter
    fix = agg.add(4.0, np.array([3.0, 2.0]), 1.5, vague)
    assert abs(fix.position_m[0] - 2.0) < 0.02  # Huber: counts as a point at 2.5σ, not 10σ
    with pytest.raises(ValueError, match="covariance"):
        agg.add(5.0, np.array([2.0, 2.0]), 0.0, np.full((2, 2), np.nan))


def test_a_moving_drones_older_windows_are_moved_by_its_own_displacement_before_fusing():
    """A 1.6 m move at 0.4 m/s, every window exact where the drone was: fused as they are, the fix
    lags the drone by about half the windows' span; moved by the flight controller's displacement
    since each window (`moved`), it is where the drone is now."""
    cfg = LocalizerConfig(aggregate_min_windows=3, max_spread_m=2.0)
    still, moving = Aggregator(cfg), Aggregator(cfg)
    track = [np.array([1.0 + 0.4 * t, 2.0]) for t in np.arange(0.0, 4.0, 0.34)]
    cov = np.eye(2) * 0.02**2
    for k, p in enumerate(track):
        t = 0.34 * k
        lagging = still.add(t, p, 0.0, cov)
        fix = moving.add(t, p, 0.0, cov, lambda t0, t1: np.array([0.4 * (t1 - t0), 0.0, 0.0]))
    assert np.linalg.norm(lagging.position_m - track[-1]) > 0.5
    assert np.linalg.norm(fix.position_m - track[-1]) < 1e-6 and fix.healthy and fix.n_windows == len(track)
    unknown = Aggregator(cfg)
    for k, p in enumerate(track):
        fix = unknown.add(0.34 * k, p, 0.0, cov, lambda t0, t1: None)  # no local position: as they are
    assert np.allclose(fix.position_m, lagging.position_m)


def test_the_drones_displacement_comes_from_local_position_in_the_room_frame():
    """LOCAL_POSITION_NED between two FC times, interpolated, in the room frame (room +x = east):
    north is room +y, down is −z; None before the first sample."""
    from rotorloc.companion.localizer import LocalizerTask

    telem = Telemetry()
    for t in np.arange(1.0, 3.01, 0.1):  # 10 Hz (PX4 streams it at 30–50 Hz)
        n, e, d = 0.5 * (t - 1), 0.2 * (t - 1), -1.2 - 0.2 * (t - 1)
        telem.on_local_position(SimpleNamespace(time_boot_ms=round(t * 1e3), x=n, y=e, z=d, vx=0.5, vy=0.2, vz=0.2))
    assert np.allclose(telem.displacement_ned(1.55, 3.0), [0.725, 0.29, -0.29])
    assert telem.displacement_ned(0.5, 3.0) is None
    task = SimpleNamespace(telem=telem, publisher=SimpleNamespace(rot=room_to_ned_matrix(90.0)))
    assert np.allclose(LocalizerTask._moved(task, 1.55, 3.0), [0.29, 0.725, 0.29])
