"""The reports' figures: intervals where numbers are compared, limits where a plan is drawn,
real-valued axes where a sweep is numeric."""

from __future__ import annotations

import math

import matplotlib
import numpy as np
import pytest
from rotorloc.models.harness import EvalReport
from rotorloc.models.neural.intervals import efficiency_interval, rms_interval, rms_ratio_interval
from rotorloc.models.neural.report import sweep_axis
from rotorloc.sim.limits import PhysicalLimits
from rotorloc.sim.modulation_plot import _draw_limits, accel_limit, rate_limits

matplotlib.use("Agg")


def _report(scale: float, seed: int, positions: int = 24, azimuths: int = 16) -> EvalReport:
    rng = np.random.default_rng(seed)
    pos = rng.uniform(1, 4, size=(positions, 2))
    est = pos[:, None, :] + scale * rng.standard_normal((positions, azimuths, 2))
    return EvalReport(
        "x", "m", {}, 5.0, pos, np.zeros(azimuths), est, np.ones((positions, azimuths), bool), est.mean(1), 0.0
    )


def test_the_rms_interval_holds_the_rms_and_narrows_with_more_positions():
    small, large = _report(0.1, 0, positions=12), _report(0.1, 0, positions=192)
    for rep in (small, large):
        lo, hi = rms_interval(rep)
        assert lo < rep.metrics()["rms_single_m"] < hi
    assert np.diff(rms_interval(large))[0] < 0.5 * np.diff(rms_interval(small))[0]
    lo, hi = rms_interval(large, aggregated=True)
    assert lo < large.metrics()["rms_aggregated_m"] < hi


def test_the_paired_ratio_interval_tells_apart_what_separate_intervals_cannot():
    a = _report(0.10, 1)
    b = EvalReport(
        **{**a.__dict__, "estimates_m": a.positions_m[:, None] + 1.08 * (a.estimates_m - a.positions_m[:, None])}
    )
    # separately the two intervals overlap; paired, b is 1.08 × a on every draw
    assert rms_interval(b)[0] < rms_interval(a)[1]
    assert rms_ratio_interval(b, a) == pytest.approx((1.08, 1.08), rel=1e-9)
    assert rms_ratio_interval(a, a) == pytest.approx((1.0, 1.0))
    with pytest.raises(ValueError, match="same test positions"):
        rms_ratio_interval(a, _report(0.1, 2))


def test_the_efficiency_interval_pairs_each_window_with_its_own_bound():
    rep = _report(0.1, 3)
    err = rep.errors_m()
    rep.ok[0, :3] = False  # refused windows are out of both the error and the bound
    # a bound exactly half of every window's error: efficiency 2 on every resample
    assert efficiency_interval(rep, np.where(rep.ok, err / 2, 99.0)) == pytest.approx((2.0, 2.0), rel=1e-9)
    agg_err = np.linalg.norm(rep.aggregated_m - rep.positions_m, axis=-1)
    assert efficiency_interval(rep, agg_err / 4, aggregated=True) == pytest.approx((4.0, 4.0), rel=1e-9)
    # one bound for all windows: the interval is the RMS interval over that bound
    lo, hi = efficiency_interval(rep, np.full(err.shape, 0.05))
    assert (lo, hi) == pytest.approx(tuple(v / 0.05 for v in rms_interval(rep)), rel=1e-9)
    with pytest.raises(ValueError, match=r"bound has shape \(24,\)"):
        efficiency_interval(rep, agg_err)


def test_numeric_sweeps_sit_on_a_real_axis_with_infinity_one_step_past_the_end():
    xs, ticks = sweep_axis(["5", "15", "25", "35", "inf"])
    assert xs.tolist() == [5, 15, 25, 35, 45] and ticks[-1] == "∞"
    xs, ticks = sweep_axis(["0", "0.05", "0.1", "0.25", "0.5"])
    assert xs.tolist() == [0, 0.05, 0.1, 0.25, 0.5]  # uneven steps stay uneven


def test_the_plan_limits_are_the_motor_envelope_and_the_tighter_acceleration_bound():
    lim = PhysicalLimits()
    lo, hi = rate_limits(lim)
    assert lo == pytest.approx(700 * 2 * math.pi / 60 - lim.shaft_rate_rad_s)  # −74.1 rad/s
    assert hi == pytest.approx(2400 * 2 * math.pi / 60 - lim.shaft_rate_rad_s)
    assert accel_limit(lim) == pytest.approx(20000 * 2 * math.pi / 60)  # the slew, below α_max 4000
    import matplotlib.pyplot as plt

    fig, (near, far) = plt.subplots(2)
    _draw_limits(near, -2000.0, 2000.0, peak=1185.0, unit="rad/s²")  # the strongest preset: drawn
    _draw_limits(far, lo, hi, peak=6.4, unit="rad/s")  # 16 × the data: written instead
    assert len(near.lines) == 2 and [ln.get_ydata()[0] for ln in near.lines] == [-2000.0, 2000.0]
    assert not far.lines and "off scale" in far.texts[0].get_text()
    plt.close(fig)
