"""The likelihood's 3-D fast path sums the images' bins phase first (`sim.image_bins`): the same
bin amplitudes as `sim.synthesis.bin_amplitudes`, whose element-wise order the synthesis keeps."""

from __future__ import annotations

import torch
from rotorloc.sim.config import load_scene
from rotorloc.sim.geometry import check_poses
from rotorloc.sim.image_bins import image_bin_amplitudes
from rotorloc.sim.presets import preset
from rotorloc.sim.radiation_table3d import table_moments_3d
from rotorloc.sim.synthesis import band_x, bin_amplitudes, modulation_coefficients, taylor_order

POSES = torch.tensor([[2.3, 2.6, 1.2, 0.7], [1.0, 3.9, 2.6, 2.0], [4.0, 1.05, 0.4, -1.1]])  # the last near a wall


def _bins(plan: str | None, poses: torch.Tensor = POSES) -> tuple[torch.Tensor, torch.Tensor]:
    st = load_scene("room3d-5x5x3").tensors(torch.float32)
    if plan is None:  # nominal: the band n = 0 alone, one Taylor order
        n, n_terms = torch.zeros(1, dtype=torch.long), 1
    else:
        ph = torch.as_tensor(preset(plan).phase_samples(st.scene.period_samples), dtype=torch.float32)
        _, n = modulation_coefficients(ph, st, 1e-6)
        n_terms = taylor_order(st, n, 1e-6)
    mom, cdist = table_moments_3d(st, check_poses(poses, 3), n_terms, band_x(st, n))
    return image_bin_amplitudes(st, mom, cdist, n, n_terms), bin_amplitudes(st, mom, cdist, n, n_terms)


def test_image_bin_amplitudes_equal_bin_amplitudes_modulated():
    fast, ref = _bins("slow_sine")
    assert fast.shape == ref.shape == (3, 4, 8, 4, ref.shape[-1]) and ref.shape[-1] > 9  # a real band
    scale = float(ref.abs().max())
    assert float((fast - ref).abs().max()) < 2e-6 * scale
    # both sidebands: a bin n and its mirror −n differ, and each matches its own
    assert float((ref - ref.flip(-1)).abs().max()) > 1e-2 * scale
    assert float((fast - ref.flip(-1)).abs().max()) > 1e-2 * scale


def test_image_bin_amplitudes_equal_bin_amplitudes_unmodulated():
    fast, ref = _bins(None)
    assert fast.shape[-1] == 1
    assert float((fast - ref).abs().max()) < 2e-6 * float(ref.abs().max())
