"""The height prior comes from the barometer alone: EKF2 on vision height reports our own z as
its height, and a prior taken from that would keep a search in the floor/ceiling twin basin
once one window there was published. The mock FC models both heights the way PX4 reports
them; the companion's prior and gate use ALTITUDE's barometric altitude."""

from __future__ import annotations

import asyncio
import logging
import math
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from rotorloc.companion.config import CompanionConfig, ConfigError, LocalizerConfig, validate
from rotorloc.companion.estimator_worker import ThreadEstimator
from rotorloc.companion.height_prior import HeightPrior
from rotorloc.companion.localizer import LocalizerTask
from rotorloc.companion.mavlink.link import LinkConfig
from rotorloc.companion.windows import Window
from rotorloc.models.harness import Estimate
from rotorloc.sim.mock_fc.baro import BaroConfig, BaroHeight
from rotorloc.sim.mock_fc.ekf_height import EV_HEIGHT_TIMEOUT_S, SITE_BARO_ALTITUDE_M, EkfHeight
from rotorloc.sim.mock_fc.flight import DEFAULT_START
from rotorloc.sim.mock_fc.server import MockFcConfig, MockFlightController

BIAS_M = 0.3
EXACT_BARO = BaroConfig(bias_m=BIAS_M, walk_m_per_sqrt_s=0.0, noise_std_m=0.0)
VISION_HEIGHT = {"EKF2_HGT_REF": 3, "EKF2_EV_CTRL": 3}  # firmware_params/ekf2_vision_height.params


def _mock_after_a_vision_height(params: dict, height_m: float) -> tuple[float, float]:
    """(LOCAL_POSITION_NED's height, ALTITUDE's altitude_monotonic) after one vision sample."""
    fc = MockFlightController(MockFcConfig(baro=EXACT_BARO, params=params))
    msg = fc.mav.vision_position_estimate_encode(0, 2.5, 2.5, -height_m, 0.0, 0.0, 0.0)
    fc.vision.on_message(msg, fc.clock.now())
    return -fc.build_message("LOCAL_POSITION_NED").z, fc.build_message("ALTITUDE").altitude_monotonic


def test_ekf2_on_vision_height_reports_our_height_and_altitude_the_barometer():
    true_h = DEFAULT_START[2]
    local, baro = _mock_after_a_vision_height({}, 2.0)  # EKF2_HGT_REF 0: the vision z changes nothing
    assert local == pytest.approx(true_h + BIAS_M, abs=1e-5)
    local, baro_v = _mock_after_a_vision_height(VISION_HEIGHT, 2.0)
    assert local == pytest.approx(2.0, abs=1e-5)  # EKF2's height is the companion's
    assert baro == baro_v == pytest.approx(SITE_BARO_ALTITUDE_M + true_h + BIAS_M, abs=1e-4)  # untouched


def test_ekf2_falls_back_to_the_barometer_continuously_when_vision_stops():
    params = SimpleNamespace(value=lambda name: VISION_HEIGHT[name])
    ekf = EkfHeight(BaroHeight(EXACT_BARO), params)  # type: ignore[arg-type]
    ekf.on_vision(2.0, 10.0)
    assert ekf.local_height_m(10.1, 1.2) == pytest.approx(2.0)
    # the barometer now says 1.5 + 0.3; EKF2 keeps the 0.5 m it learnt between the two
    assert ekf.local_height_m(10.0 + EV_HEIGHT_TIMEOUT_S + 1, 1.5) == pytest.approx(1.5 + BIAS_M + 0.5)


def test_the_prior_learns_its_offset_then_ignores_the_fc_height(caplog):
    hp = HeightPrior(gate_m=0.5, follow_s=30.0)
    assert hp.prior_m(481.5, 1.45) == pytest.approx(1.45)  # offset learnt: −480.05
    hp.published = True
    assert hp.prior_m(481.5, 2.2) == pytest.approx(1.45)  # EKF2 now follows our z: not read
    assert not hp.accept(2.2, 1.45, 10.0)  # the twin basin, 0.75 m up
    assert hp.accept(1.40, 1.45, 10.0) and hp.accept(1.40, 1.45, 40.0)
    assert hp.prior_m(481.5, 2.2) == pytest.approx(1.45 - 0.05 * (1 - math.exp(-1)))  # followed 30 s
    assert HeightPrior(gate_m=0.0).accept(9.0, 1.45, 50.0)  # no gate
    with caplog.at_level(logging.WARNING, "rotorloc.height_prior"):
        fallback = HeightPrior()
        assert fallback.prior_m(None, 1.3) == 1.3 and fallback.prior_m(math.nan, 1.3) == 1.3
    assert sum("no ALTITUDE" in r.message for r in caplog.records) == 1  # said once
    assert HeightPrior().prior_m(None, None) is None


class _Fixed:
    name = "fixed"

    def __init__(self, z: float) -> None:
        self.z, self.priors = z, []

    def estimate(self, signals, phases, azimuth_rad, height_prior_m=None):
        self.priors.append(None if height_prior_m is None else float(height_prior_m[0]))
        return Estimate(torch.tensor([[2.0, 3.0, self.z]]), None, torch.tensor([True]))


class _Sent:
    def __init__(self) -> None:
        self.sent = 0

    def vision(self, fix, yaw_ned_rad, down_m) -> bool:
        self.sent += 1
        return True


@pytest.mark.parametrize(("z", "published"), [(1.41, 1), (2.15, 0)])
def test_an_estimate_off_the_barometer_is_not_published(z, published):
    """Barometer 1.45 m up, EKF2's height 2.1 m (our earlier twin-basin z fed back): the search
    gets the barometer's height, and a 2.15 m estimate is refused and its track dropped."""
    est, out = _Fixed(z), _Sent()
    cfg = CompanionConfig(
        link=LinkConfig(url="udpout://127.0.0.1:1"), localizer=LocalizerConfig(aggregate_min_windows=1)
    )
    telem = SimpleNamespace(position_ned=(3.0, 2.0, -1.45, 0.0, 0.0, 0.0), baro_altitude_m=481.45)
    loc = LocalizerTask(
        cfg, None, telem, SimpleNamespace(plan=SimpleNamespace(period_s=0.4)), None, ThreadEstimator(est), out, 16000.0
    )
    loc.height.published = True  # the offset (−480) was learnt before
    loc.height.offset_m = -480.0
    telem.position_ned = (3.0, 2.0, -2.1, 0.0, 0.0, 0.0)
    w = Window(10.0, np.zeros((8, 1025), np.float32), np.zeros((4, 1024), np.float32), 0.0, 0.0, 0.0, 0.0)
    asyncio.run(loc.localize(w, 0.0))
    assert est.priors == [pytest.approx(1.45)]
    assert out.sent == published and loc.stats.published == published
    assert (loc._last_estimate is None) == (not published)
    if not published:
        assert loc.stats.rejected["height off the barometer's"] == 1


def test_a_2d_room_asks_for_no_height_and_warns_of_no_altitude_stream(caplog):
    """The paper's 2-D room has no height: no prior reaches the estimator, and a flight
    controller without ALTITUDE is not worth a warning there."""
    est, out = _Fixed(1.4), _Sent()
    cfg = CompanionConfig(
        link=LinkConfig(url="udpout://127.0.0.1:1"), localizer=LocalizerConfig(aggregate_min_windows=1)
    )
    telem = SimpleNamespace(position_ned=(3.0, 2.0, -1.45, 0.0, 0.0, 0.0), baro_altitude_m=None)
    plan = SimpleNamespace(plan=SimpleNamespace(period_s=0.4))
    loc = LocalizerTask(cfg, None, telem, plan, None, ThreadEstimator(est), out, 16000.0, room_is_3d=False)
    w = Window(10.0, np.zeros((8, 1025), np.float32), np.zeros((4, 1024), np.float32), 0.0, 0.0, 0.0, 0.0)
    with caplog.at_level("WARNING"):
        asyncio.run(loc.localize(w, 0.0))
    assert est.priors == [None]
    assert "ALTITUDE" not in caplog.text


def test_a_negative_height_gate_is_a_config_error():
    with pytest.raises(ConfigError, match="localizer.height_gate_m"):
        validate(
            CompanionConfig(link=LinkConfig(url="udpout://127.0.0.1:1"), localizer=LocalizerConfig(height_gate_m=-1.0))
        )


def test_the_prior_sigma_falls_as_its_offset_follows_and_grows_without():
    hp = HeightPrior(follow_s=30.0, sigma_m=0.3, learnt_sigma_m=0.1, walk_m_per_sqrt_s=0.01)
    hp.prior_m(481.5, 1.5)
    hp.published = True
    assert hp.std_m(0.0) == pytest.approx(0.3)
    for k in range(10):  # 90 s of accepted estimates
        assert hp.accept(1.5, 1.5, 10.0 * k)
    assert hp.std_m(90.0) < 0.12
    assert 0.2 < hp.std_m(90.0 + 400.0) <= 0.3  # 400 s without one: the walk, √400 · 1 cm


def test_the_worker_hands_the_prior_sigma_to_an_estimator_that_takes_it():
    from rotorloc.companion.estimator_worker import run_window

    class _Takes:
        def estimate(self, signals, phases, azimuth_rad, height_prior_m=None, height_prior_std_m=None):
            self.got = (float(height_prior_m[0]), height_prior_std_m)
            return Estimate(torch.tensor([[2.0, 3.0, 1.5]]), None, torch.tensor([True]))

    est = _Takes()
    run_window(est, None, np.zeros((8, 1025), np.float32), np.zeros((4, 1024), np.float32), 0.0, None, 1.5, 0.12)
    assert est.got == (1.5, 0.12)
    other = _Fixed(1.5)  # takes the prior but no σ: gets the prior alone
    run_window(other, None, np.zeros((8, 1025), np.float32), np.zeros((4, 1024), np.float32), 0.0, None, 1.5, 0.12)
    assert other.priors == [1.5]
