"""The 3-D search's height prior: the flight controller's own height, barometric and
biased, picks between the floor's and the ceiling's near-twin height basins, and the fit's z
stays the audio's; the mock FC reports such a height; the companion hands it to a full search."""

from __future__ import annotations

import asyncio
import math
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from rotorloc.companion.config import CompanionConfig, LocalizerConfig
from rotorloc.companion.estimator_worker import ThreadEstimator
from rotorloc.companion.localizer import LocalizerTask
from rotorloc.companion.mavlink.link import LinkConfig
from rotorloc.companion.windows import Window
from rotorloc.models.harness import Estimate, simulate_windows
from rotorloc.models.physics.ml_estimator import MaximumLikelihoodLocalizer
from rotorloc.sim.config import load_scene
from rotorloc.sim.demo import ROOM_3D
from rotorloc.sim.mock_fc.baro import BaroConfig, BaroHeight
from rotorloc.sim.mock_fc.flight import DEFAULT_START
from rotorloc.sim.mock_fc.server import MockFcConfig, MockFlightController
from rotorloc.sim.presets import preset
from rotorloc.sim.scene import Scene

BIAS_M = 0.3  # a barometer's offset, either way


def _windows(scene: Scene, n: int, seed: int = 0) -> tuple[torch.Tensor, ...]:
    """benchmarks/height_prior_search.py's seeded 20 dB slow_sine windows (truth (n, P), signals, phases, az)."""
    st = scene.tensors(torch.float32)
    ph = torch.as_tensor(preset("slow_sine").phase_samples(scene.period_samples), dtype=torch.float32)
    gen = torch.Generator().manual_seed(seed)
    xy = 1.0 + 3.0 * torch.rand(n, 2, generator=gen)
    z = 1.0 + 0.8 * torch.rand(n, 1, generator=gen)
    truth = torch.cat([xy, z], -1) if scene.room.is_3d else xy
    az = 2 * math.pi * torch.rand(n, generator=gen)
    sig, real = simulate_windows(st, truth, az, ph, 20.0, math.inf, gen)
    return truth, sig, real, az


def test_the_prior_picks_the_true_height_basin_and_does_not_pull_z():
    """Without a prior the search ends in the twin basin (≈ 3.1 m − z: the floor's and the
    ceiling's images swapped), which the 20 dB audio fits as well (χ² passes); a prior ±0.3 m off
    finds the true one, and z there is the audio's: the same within 1 cm for either bias. (The
    window at 1.22 m, the demo's height: the twin is 0.67 m up. Nearer mid-height the twin is
    nearer; a prior biased past the midpoint of the two picks the twin, e.g. 1.76 m with −0.3 m.)"""
    ml = MaximumLikelihoodLocalizer(load_scene(ROOM_3D))
    truth, sig, real, az = _windows(ml.scene, 12)
    k = 9  # truth (1.48, 1.85, 1.22) m
    s, r, a, z_true = sig[k : k + 1], real[k : k + 1], az[k : k + 1], float(truth[k, 2])
    free = ml.estimate(s, r, a)
    assert bool(free.ok[0]) and abs(float(free.position_m[0, 2]) - z_true) > 0.3  # the twin, accepted
    z = []
    for bias in (BIAS_M, -BIAS_M):
        est = ml.estimate(s, r, a, height_prior_m=torch.tensor([z_true + bias]))
        assert bool(est.ok[0])
        assert float((est.position_m[0, :2] - truth[k, :2]).norm()) < 0.1
        z.append(float(est.position_m[0, 2]))
    assert all(abs(v - z_true) < 0.1 for v in z), (z, z_true)
    assert abs(z[0] - z[1]) < 0.01, z  # the prior chose the basin, not the height


def test_a_2d_room_ignores_the_height_prior():
    ml = MaximumLikelihoodLocalizer(Scene())
    truth, sig, real, az = _windows(ml.scene, 1)
    a = ml.estimate(sig, real, az)
    b = ml.estimate(sig, real, az, height_prior_m=torch.tensor([1.5]))
    assert torch.equal(a.position_m, b.position_m) and a.position_m.shape == (1, 2)


def test_the_mock_fc_reports_a_barometric_height():
    """LOCAL_POSITION_NED's down is −(true height + baro error): bias, random walk, white noise."""
    baro = BaroHeight(BaroConfig(bias_m=0.25, walk_m_per_sqrt_s=0.0, noise_std_m=0.03, seed=3))
    err = np.array([baro.error_m(0.02 * i) for i in range(2000)])
    assert abs(err.mean() - 0.25) < 0.005 and 0.025 < err.std() < 0.035
    walk = BaroHeight(BaroConfig(bias_m=0.0, walk_m_per_sqrt_s=0.01, noise_std_m=0.0, seed=3))
    ends = [walk.error_m(60.0) for walk in (BaroHeight(BaroConfig(0.0, 0.01, 0.0, seed)) for seed in range(200))]
    assert 0.06 < float(np.std(ends)) < 0.095  # 0.01 m/√s over a minute: ≈ 7.7 cm
    assert walk.error_m(1.0) == BaroHeight(BaroConfig(0.0, 0.01, 0.0, seed=3)).error_m(1.0)  # seeded
    fc = MockFlightController(MockFcConfig(baro=BaroConfig(bias_m=0.3, walk_m_per_sqrt_s=0.0, noise_std_m=0.0)))
    msg = fc.build_message("LOCAL_POSITION_NED")
    assert msg.z == pytest.approx(-(DEFAULT_START[2] + 0.3), abs=1e-6)
    assert (msg.x, msg.y) == pytest.approx(DEFAULT_START[1::-1], abs=1e-6)  # north = y, east = x: truth
    with pytest.raises(ValueError, match="baro walk_m_per_sqrt_s"):
        BaroConfig(walk_m_per_sqrt_s=-1.0)


class _Recorder:
    """Records the height prior each full search got; a tracking fit from the start."""

    name = "recorder"

    def __init__(self) -> None:
        self.priors: list[float | None] = []

    def estimate(self, signals, phases, azimuth_rad, height_prior_m=None):
        self.priors.append(None if height_prior_m is None else float(height_prior_m[0]))
        return Estimate(torch.tensor([[2.0, 3.0, 1.2]]), None, torch.tensor([True]))


class _Sent:
    def vision(self, fix, yaw_ned_rad, down_m) -> bool:
        return True


@pytest.mark.parametrize("enabled", [True, False])
def test_the_companion_searches_at_the_fc_height(enabled):
    est = _Recorder()
    loc_cfg = LocalizerConfig(aggregate_min_windows=1, height_prior=enabled)
    cfg = CompanionConfig(link=LinkConfig(url="udpout://127.0.0.1:1"), localizer=loc_cfg)
    commander = SimpleNamespace(plan=SimpleNamespace(period_s=0.4))
    # LOCAL_POSITION_NED 1.45 m up, no ALTITUDE stream: the prior falls back to it (test_baro_height_prior)
    telem = SimpleNamespace(position_ned=(3.0, 2.0, -1.45, 0.0, 0.0, 0.0), baro_altitude_m=None)
    loc = LocalizerTask(cfg, None, telem, commander, None, ThreadEstimator(est), _Sent(), 16000.0)
    w = Window(10.0, np.zeros((8, 1025), np.float32), np.zeros((4, 1024), np.float32), 0.0, 0.0, 0.0, 0.0)
    asyncio.run(loc.localize(w, 0.0))
    assert est.priors == [pytest.approx(1.45) if enabled else None]


def test_the_prior_sigma_weighs_the_basin_choice():
    """The same window and a prior 0.3 m up, towards the twin basin 0.67 m up: a confident prior
    (σ 0.05 m) picks the true basin, a vague one (σ 10 m) leaves the choice to the audio, which
    prefers the twin at this SNR (as without a prior)."""
    ml = MaximumLikelihoodLocalizer(load_scene(ROOM_3D))
    truth, sig, real, az = _windows(ml.scene, 12)
    k = 9
    s, r, a, z_true = sig[k : k + 1], real[k : k + 1], az[k : k + 1], float(truth[k, 2])
    prior = torch.tensor([z_true + 0.3])
    sure = ml.estimate(s, r, a, height_prior_m=prior, height_prior_std_m=0.05)
    vague = ml.estimate(s, r, a, height_prior_m=prior, height_prior_std_m=10.0)
    assert abs(float(sure.position_m[0, 2]) - z_true) < 0.1
    assert abs(float(vague.position_m[0, 2]) - z_true) > 0.3
