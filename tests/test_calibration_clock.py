"""Each calibration window's audio-to-telemetry clock offset, fitted with it (`calibration_clock`)."""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest
import torch
from rotorloc.companion import calibration_flight as cf
from rotorloc.models.estimators import build_estimator
from rotorloc.models.physics import calibration_clock as clock
from rotorloc.models.physics.calibration import CalibrationConfig, calibrate
from rotorloc.models.physics.field_truth import recorded_windows
from rotorloc.sim.config import load_scene
from rotorloc.sim.mock_fc.baro import BaroConfig
from rotorloc.sim.presets import preset

ROOM3D = load_scene("room3d-5x5x3")
N = ROOM3D.period_samples
# what the demo's seed-1 calibration flight (JACK + PortAudio, 3-D room) needed to advance each
# window's audio by for the truth airframe at the true poses to fit it (benchmarks/RESULTS.md, "clock offsets")
LATE_US = (40.0, 50.0, 90.0, 90.0, 130.0, 80.0)


def test_advancing_a_window_is_a_phase_ramp_over_the_bins_and_the_column_its_derivative():
    """x(t + δ) of a periodic window is X_q e^{i2πqδ/T_p}; `clock_column` is the δ-derivative of
    the model seen in the advanced frame (central differences agree to 1e-6)."""
    t = torch.arange(N, dtype=torch.float64)
    sig = torch.cos(2 * math.pi * 7 * t / N)[None, None]  # bin 7
    delta = torch.tensor([100e-6], dtype=torch.float64)
    out = clock.advanced_signals(sig, delta, N, ROOM3D.period_s)
    shift = delta.item() / ROOM3D.period_s * N  # in samples
    np.testing.assert_allclose(out[0, 0].numpy(), torch.cos(2 * math.pi * 7 * (t + shift) / N).numpy(), atol=1e-9)
    bins = torch.arange(3, 40, dtype=torch.float64)
    s = torch.randn(1, 2, len(bins), dtype=torch.complex128, generator=torch.Generator().manual_seed(0))
    h = torch.tensor([1e-7], dtype=torch.float64)
    t_p = ROOM3D.period_s
    num = (clock.delayed_model(s, bins, h, t_p) - clock.delayed_model(s, bins, -h, t_p)) / (2 * h)
    np.testing.assert_allclose(num.numpy(), clock.clock_column(s, bins, t_p).numpy(), rtol=1e-6)


@pytest.fixture(scope="module")
def late_flight():
    """The demo's 3-D calibration flight (2 spots at 1.2 and 1.8 m, 3 azimuths) of the seed-1
    airframe at 20 dB, each window's audio `LATE_US` late, the barometer's heights (+ its bias)."""
    truth, _, _ = cf.field_airframe("room3d-5x5x3", 1, cf.AIRFRAME)
    heights = cf.calibration_heights(ROOM3D.room)
    poses = torch.tensor(
        [[*xy, heights[k % 2], math.radians(a)] for k, xy in enumerate(cf.CALIBRATION_SPOTS) for a in (0, 120, 240)],
        dtype=torch.float64,
    )
    ph = preset("slow_sine").phase_samples(N).double()
    sig, reported = recorded_windows(truth, ROOM3D, poses, ph, 20.0, torch.Generator().manual_seed(1))
    late = -torch.tensor(LATE_US, dtype=torch.float64) * 1e-6
    sig = clock.advanced_signals(sig, late, N, ROOM3D.period_s)
    baro = poses[:, 2] + BaroConfig().bias_m
    return truth, sig, reported, poses, baro


def _fit(flight, offsets: bool):
    truth, sig, ph, poses, baro = flight
    cfg = CalibrationConfig(body_groups=cf.AIRFRAME_GROUPS, joint_groups=cf.AIRFRAME_GROUPS, clock_offsets=offsets)
    build = functools.partial(build_estimator, "ml")
    cal, fitted = calibrate(ROOM3D, sig, ph, poses[:, 3], build, "room3d-5x5x3", cfg, heights_m=baro)
    return cal, fitted, cf.calibration_error(truth, cal)


@pytest.mark.slow
def test_a_late_calibration_flight_leaves_its_lateness_on_the_encoders_unless_fitted(late_flight):
    """Without the offsets (before; `CalibrationConfig.clock_offsets` off) the fit puts the windows'
    common lateness on rotors 1–3 (rotor 0 is the phase gauge), −Ω δ: measured 0.79° off; with them
    the encoders are within 0.3° (measured 0.08°; the fit's own σ 0.06–0.17°) and each window's
    offset within 20 µs of its lateness (measured 12 µs). Two 3-D calibrations: ≈ 3 min at load 2."""
    _, _, before = _fit(late_flight, offsets=False)
    cal, fitted, after = _fit(late_flight, offsets=True)
    print("before", before, "after", after, cal.fit["clock_offsets_us"])
    assert before["encoder_deg_max"] > 0.5, before
    assert after["encoder_deg_max"] < 0.3, after
    assert cal.fit["joint"]["converged"], cal.fit["joint"]
    np.testing.assert_allclose(cal.fit["clock_offsets_us"], LATE_US, atol=20.0)
    assert cal.fit["capture_delay_us"] == pytest.approx(float(np.median(LATE_US)), abs=20.0)  # the flight's latency
    assert float((fitted - late_flight[3][:, :3]).norm(dim=-1).max()) < 0.1


def test_the_localizer_starts_aligned_at_the_calibrations_capture_latency(tmp_path):
    """A calibration that measured its flight's capture latency (`fit["capture_delay_us"]`) starts
    the live localizer's alignment there: its first window is sampled where the audio is, before
    any estimate has measured the offset (without it the 3-D airframe demo published nothing)."""
    from types import SimpleNamespace

    from rotorloc.companion.config import CompanionConfig
    from rotorloc.companion.localizer import LocalizerTask
    from rotorloc.companion.mavlink.link import LinkConfig
    from rotorloc.companion.telemetry import Telemetry
    from rotorloc.models.physics.calibration import Calibration, CalibrationError, capture_delay_s

    cal = Calibration.nominal(ROOM3D, "room3d-5x5x3")
    cal.fit = {"capture_delay_us": 85.0}
    path = cal.save(tmp_path / "cal.json")
    cfg = CompanionConfig(link=LinkConfig(url="udpout://127.0.0.1:1"))
    cfg.localizer.calibration = str(path)
    plan = SimpleNamespace(plan=SimpleNamespace(period_s=0.34))
    task = LocalizerTask(cfg, None, Telemetry(), plan, None, None, None, 16000.0)
    assert task.alignment_s == pytest.approx(85e-6)
    cfg.localizer.calibration = None  # no calibration: nothing known, start at 0
    assert LocalizerTask(cfg, None, Telemetry(), plan, None, None, None, 16000.0).alignment_s == 0.0
    cal.fit = {"capture_delay_us": "soon"}
    with pytest.raises(CalibrationError, match="fit.capture_delay_us must be a number"):
        capture_delay_s(cal.save(tmp_path / "bad.json"))


@pytest.mark.parametrize("jump_us", [3000.0, -4000.0])
def test_a_window_milliseconds_off_the_others_is_fitted_as_its_own_offset(jump_us):
    """A TIMESYNC mapping that jumped (the demo's seed-1 recording had a window −4088 µs off,
    benchmarks/RESULTS.md "clock offsets") needs no bound: the offset is that window's own column,
    so the fit recovers it and the airframe exactly as with the window in line (measured: the
    encoders the same to 1e-6°). The paper's room, 2 spots × 3 azimuths, 20 dB: 1 s a fit."""
    base = load_scene("reference")
    n = base.period_samples
    truth, _, _ = cf.field_airframe("reference", 1, cf.AIRFRAME)
    spots = [(*xy, math.radians(a)) for xy in cf.CALIBRATION_SPOTS for a in (0, 120, 240)]
    poses = torch.tensor(spots, dtype=torch.float64)
    ph = preset("slow_sine").phase_samples(n).double()
    sig, reported = recorded_windows(truth, base, poses, ph, 20.0, torch.Generator().manual_seed(1))
    cfg = CalibrationConfig(body_groups=cf.AIRFRAME_GROUPS, joint_groups=cf.AIRFRAME_GROUPS)
    build = functools.partial(build_estimator, "ml")
    fits = []
    for late in ([60.0, 80.0, 70.0, 90.0, 60.0, 75.0], [60.0, 80.0, jump_us, 90.0, 60.0, 75.0]):
        late_sig = clock.advanced_signals(sig, -torch.tensor(late, dtype=torch.float64) * 1e-6, n, base.period_s)
        cal, _ = calibrate(base, late_sig, reported, poses[:, 2], build, "reference", cfg)
        fits.append((cf.calibration_error(truth, cal), cal.fit))
    (in_line, fit0), (jumped, fit1) = fits
    assert fit1["joint"]["converged"], fit1["joint"]
    assert jumped["encoder_deg_max"] == pytest.approx(in_line["encoder_deg_max"], abs=1e-3), (in_line, jumped)
    assert jumped["encoder_deg_max"] < 0.3 and jumped["mic_gain_db_max"] < 0.05, jumped
    assert fit1["clock_offsets_us"][2] == pytest.approx(fit0["clock_offsets_us"][2] + jump_us - 70.0, abs=1.0)
