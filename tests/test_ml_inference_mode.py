"""The ML fit runs in `torch.inference_mode` (`sim.inference`): what it caches on the scene and in
modules stays usable by autograd afterwards, and what it returns are normal tensors."""

from __future__ import annotations

import math

import torch
from rotorloc.models.harness import simulate_windows
from rotorloc.models.physics.ml_estimator import MaximumLikelihoodLocalizer
from rotorloc.sim import radiation_table3d
from rotorloc.sim.config import load_scene
from rotorloc.sim.presets import preset
from rotorloc.sim.scene import _SHARED_CACHES
from rotorloc.sim.synthesis import synthesize


def test_a_fit_in_inference_mode_leaves_caches_that_a_backward_pass_can_use():
    sc = load_scene("room3d-5x5x3")
    ml = MaximumLikelihoodLocalizer(sc)
    st = ml.model.st
    ph = torch.as_tensor(preset("slow_sine").phase_samples(sc.period_samples), dtype=torch.float32)
    truth, az = torch.tensor([[2.3, 2.6, 1.2]]), torch.tensor([0.7])
    sig, real = simulate_windows(st, truth, az, ph, 30.0, math.inf, torch.Generator().manual_seed(3))
    for cache in (*_SHARED_CACHES, "_taylor_weights", "_direct_paths"):  # every cache filled by the fit below
        if isinstance(st.__dict__.get(cache), dict):
            st.__dict__[cache].clear()
        else:
            st.__dict__.pop(cache, None)
    radiation_table3d._TAPS.clear()
    radiation_table3d._STENCIL_BOUNDS.clear()
    sc.room._wall_planes.cache_clear()

    r = ml.fit(sig, real, az, height_prior_m=torch.tensor([1.3], dtype=torch.float64))

    assert not any(t.is_inference() for t in (r.position_m, r.covariance_m2, r.cost, r.noise_var))
    r.position_m += 0.0  # a normal tensor: in place, outside inference mode
    assert float((r.position_m[0] - truth[0]).norm()) < 0.2
    table = radiation_table3d.table_for(st, 6)
    assert table is not None and not table.padded.is_inference() and not table.values.is_inference()
    assert not any(t.is_inference() for t in st.__dict__["_direct_bins"].values())
    # the modulated fast path's forward + backward through the phases (bench_forward's), on those caches
    phases = real[0].clone().requires_grad_()
    pose = torch.tensor([[2.0, 2.5, 1.4, 0.3]])
    synthesize(st, pose, phases).pow(2).sum().backward()
    assert phases.grad is not None and bool(torch.isfinite(phases.grad).all()) and float(phases.grad.abs().max()) > 0
