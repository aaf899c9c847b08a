"""The threshold-region prediction (method of interval errors) against closed forms and Monte Carlo."""

from __future__ import annotations

import math

import numpy as np
import torch
from rotorloc.models.physics.crb import CRBConfig, fisher_information
from rotorloc.models.physics.efficiency import EfficiencySpec, sweep_windows
from rotorloc.models.physics.spectral_model import SpectralModel
from rotorloc.models.physics.threshold import (
    AmbiguitySurface,
    Competitors,
    interval_error_mse,
    pairwise_error_probability,
    squared_distance,
    ziv_zakai,
)
from rotorloc.sim.presets import preset
from rotorloc.sim.scene import Scene


def test_pairwise_error_probability_matches_monte_carlo_of_the_rfft_domain_decision():
    """Two hypotheses s0, s1 (one period, N samples, 2 channels), real white noise of σ² per
    sample; decide by the estimator's cost in rfft bins. Q(‖Δ‖/2σ) with ‖Δ‖² from the same
    weighted rfft sum; a factor-2 slip in either convention moves P by ≥ 0.05."""
    rng = np.random.default_rng(3)
    n, trials, sigma = 64, 20000, 1.0
    s0 = rng.normal(size=(2, n))
    delta = rng.normal(size=(2, n))
    s1 = s0 + delta * (2.0 * sigma / np.linalg.norm(delta))  # ‖Δ‖ / (2σ) = 1: P = Q(1) ≈ 0.159
    f0, f1 = torch.fft.rfft(torch.tensor(s0)), torch.fft.rfft(torch.tensor(s1))
    w = torch.full((n // 2 + 1,), 2.0, dtype=torch.float64)
    w[0] = w[-1] = 1.0
    d2 = float(squared_distance(f0, f1, w, n))
    assert abs(d2 - ((s0 - s1) ** 2).sum()) < 1e-9  # Parseval with the estimator's weights
    x = torch.fft.rfft(torch.tensor(s0 + sigma * rng.normal(size=(trials, 2, n))))
    wrong = (squared_distance(x, f1, w, n) < squared_distance(x, f0, w, n)).double().mean().item()
    predicted = float(pairwise_error_probability(d2, sigma**2))
    assert abs(predicted - 0.5 * math.erfc(1 / math.sqrt(2))) < 1e-12
    assert abs(wrong - predicted) < 4 * math.sqrt(predicted * (1 - predicted) / trials)  # ≈ 0.010


def test_interval_errors_weigh_each_competitor_and_renormalise_past_the_union_bound():
    crb = np.array([1e-4, 1e-4])
    comp = Competitors(
        offsets_m=[np.array([[0.6, 0.8]]), np.array([[1.0, 0.0], [0.0, 1.0]])],
        distance_sq=[np.array([4.0]), np.array([0.0, 0.0])],  # window 2: two exact ties, P = ½ each
        power=np.array([1.0, 1.0]),
    )
    mse, p_out = interval_error_mse(comp, crb, snr_db=0.0)  # σ² = 1: P = Q(1)
    q1 = 0.5 * math.erfc(1 / math.sqrt(2))
    assert np.allclose(p_out, [q1, 1.0])
    assert np.allclose(mse, [(1 - q1) * 1e-4 + q1 * 1.0, 1.0])


def test_ambiguity_surface_is_the_direct_evaluation_and_mie_and_zzb_reach_the_local_bound_at_high_snr():
    scene = Scene()
    spec = EfficiencySpec(windows=3)
    pos, az, ph = sweep_windows(spec, scene, "gradual_frequency")
    surf = AmbiguitySurface(scene)
    with torch.no_grad():
        d2, power, _ = surf.surface(pos, az, ph)  # separable expansion
        m = surf.model
        mod = m.modulation(ph.expand(3, *ph.shape))
        fold = m.support(mod.n)
        ij = [(0, 0), (11, 40), (len(surf.xs) - 1, len(surf.ys) - 1)]
        xy = torch.stack([torch.stack([surf.xs[i], surf.ys[j]]) for i, j in ij]).expand(3, -1, 2)
        s = m.rfft_model(torch.cat([xy, az[:, None, None].expand(3, len(ij), 1)], -1), mod, fold)
        s0 = m.rfft_model(torch.cat([pos[:, None], az[:, None, None]], -1), mod, fold)
        direct = squared_distance(s0, s, fold[3], m.n_grid)  # (3, 3)
        assert torch.allclose(d2[:, [i for i, _ in ij], [j for _, j in ij]], direct, rtol=1e-3)
        # the surface vanishes at the truth (its nearest grid point: within the grid's curvature)
        assert (d2.flatten(1).min(1).values < 1e-2 * d2.flatten(1).median(1).values).all()
        crb_model = SpectralModel(scene, CRBConfig().spectral)
        f, _ = fisher_information(crb_model, torch.cat([pos, az[:, None]], -1).double(), ph.double(), 0.0)
    crb0 = np.trace(np.linalg.inv(f.numpy()), axis1=-2, axis2=-1)
    comp = surf.competitors(pos, az, ph)
    assert np.allclose(comp.power, power.numpy())
    assert all(np.linalg.norm(o, axis=-1).min() > 0.15 for o in comp.offsets_m if len(o))
    assert sum(len(o) for o in comp.offsets_m) >= 1  # the wall-image sidelobes exist
    high, p_high = interval_error_mse(comp, crb0 * 1e-6, 60.0)
    assert np.allclose(high, crb0 * 1e-6, rtol=1e-9) and p_high.max() < 1e-12
    low, p_low = interval_error_mse(comp, crb0 * 0.1, 10.0)  # the threshold region: a sidelobe adds
    assert low.sum() > 1.1 * 0.1 * crb0.sum() and p_low.max() > 0.005  # 1.21× and 0.0094 here
    # Ziv–Zakai along the axes: → E[1/F_xx + 1/F_yy] (the diagonal local bound) at high SNR,
    # above it in the threshold region (a sidelobe's pairwise error adds)
    f0 = f.numpy()
    diag0 = (1 / f0[:, 0, 0] + 1 / f0[:, 1, 1]).mean()
    info = f0 * comp.power[:, None, None]
    assert abs(ziv_zakai(comp, info, 60.0).mean() / (diag0 * 1e-6) - 1) < 0.02
    assert ziv_zakai(comp, info, 10.0).mean() > 1.05 * diag0 * 0.1


def test_exhaustive_search_noise_has_the_sensor_variance_and_leaves_the_basin_only_at_low_snr():
    from rotorloc.models.physics.exhaustive_ml import grid_search_outliers, projected_noise
    from rotorloc.models.physics.threshold import ThresholdConfig, separable_distance

    scene = Scene()
    pos, az, ph = sweep_windows(EfficiencySpec(windows=2), scene, "slow_sine")
    surf = AmbiguitySurface(scene, ThresholdConfig(grid_spacing_m=0.1))
    with torch.no_grad():
        a, b, w, _ = surf.differences(pos, az, ph)
        _, (aa, _) = separable_distance(a, b, w, surf.model.n_grid)
        d2, _ = separable_distance(a, b, w, surf.model.n_grid)
        na, nb = projected_noise([a, b], w, surf.model.n_grid, 4000, torch.Generator().manual_seed(1))
    # ⟨n, a_i⟩ ~ N(0, σ²‖a_i‖²) with σ = 1: 4000 draws give the variance to ±4.5 % (2σ)
    assert torch.allclose(na.var(1)[aa > 0], aa[aa > 0], rtol=0.1)
    # one noise for both axes: Var⟨n, a_i + b_j⟩ = ‖a_i + b_j‖² (independent draws would drop 2⟨a_i, b_j⟩)
    ij = (slice(None), slice(None), 3, 17)
    joint = (na[:, :, :, None] + nb[:, :, None, :])[ij].var(1)
    assert torch.allclose(joint, d2[:, 3, 17], rtol=0.1)
    comp = surf.competitors(pos, az, ph, keep_differences=True)
    with torch.no_grad():
        f, _ = fisher_information(
            SpectralModel(scene, CRBConfig().spectral), torch.cat([pos, az[:, None]], -1).double(), ph.double(), 0.0
        )
    got = grid_search_outliers(surf, comp, f.numpy(), [-5.0, 60.0], draws=64)
    assert got[60.0][0].max() == 0 and got[60.0][1].max() == 0
    p, m, mmse = got[-5.0]
    assert p.mean() > 0.1 and (m[p > 0] > 0.05 * p[p > 0]).all()  # outliers ≥ 22 cm away (RMS)
    # the posterior mean: at -5 dB well under the argmin's MSE (it weighs the basins, the
    # argmin picks one); at 60 dB the grid point nearest the truth, ≤ half a cell per axis
    crb = np.trace(np.linalg.inv(f.numpy()), axis1=-2, axis2=-1) * 10.0**0.5
    assert mmse.mean() < 0.8 * ((1 - p) * crb + m).mean()
    assert (np.sqrt(got[60.0][2]) <= 0.05 * math.sqrt(2) + 1e-6).all()


def test_the_report_takes_the_posterior_mean_only_where_its_grid_resolves_the_basin():
    """A window 0.95 m from a wall has one axis pinned to millimetres by that wall's image: a
    10 cm grid misses its basin, so the report leaves it out of the MMSE and says how many it kept."""
    from rotorloc.models.physics.efficiency import EfficiencySpec
    from rotorloc.models.physics.exhaustive_ml import grid_search_outliers
    from rotorloc.models.physics.threshold import ThresholdConfig
    from rotorloc.models.physics.threshold_report import _row

    scene = Scene()
    pos = torch.tensor([[2.3, 2.6], [3.1, 1.9], [0.952, 2.7]])
    az = torch.tensor([0.4, 2.0, 1.0])
    ph = torch.as_tensor(preset("slow_sine").phase_samples(scene.period_samples), dtype=torch.float32)
    surf = AmbiguitySurface(scene, ThresholdConfig(grid_spacing_m=0.1))
    comp = surf.competitors(pos, az, ph, keep_differences=True)
    with torch.no_grad():
        f, _ = fisher_information(
            SpectralModel(scene, CRBConfig().spectral), torch.cat([pos, az[:, None]], -1).double(), ph.double(), 0.0
        )
    f0 = f.numpy()
    gml = grid_search_outliers(surf, comp, f0, [10.0], draws=32)[10.0]
    run_row = {
        "modulation": "slow_sine",
        "snr_db": 10.0,
        "grid": {"accepted_mask": [True] * 3, "errors_m": [[0.05, 0.0], [0.0, 0.05], [0.0, 0.01]], "outliers_all": []},
        "likelihood_outliers": 0,
    }
    row = _row(run_row, comp, f0, gml, EfficiencySpec(windows=3, bootstrap=50), 0.1)
    assert row["mmse_resolved_windows"] == 2  # the near-wall window is not
    assert 0 < row["mmse_lower_limit"] < row["mmse_over_crb"]
    unresolved = _row(run_row, comp, f0, gml, EfficiencySpec(windows=3, bootstrap=50), 0.0)
    assert math.isnan(unresolved["mmse_over_crb"]) and unresolved["mmse_resolved_windows"] == 0
