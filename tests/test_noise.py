"""Sensor noise at a power SNR, the authors' mapping, and phase noise (paper §VIII-F)."""

from __future__ import annotations

import math

import pytest
import torch
from rotorloc.sim.noise import (
    add_phase_noise,
    add_sensor_noise,
    authors_sensor_noise,
    authors_snr_to_true_snr_db,
    measured_snr_db,
    sensor_noise_std,
    true_snr_to_authors_snr_db,
)
from rotorloc.sim.presets import preset

WINDOW = (8, 1025)  # microphones × samples


def signal_batch(batch: int = 6, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    t = torch.arange(WINDOW[1], dtype=torch.float64)
    tone = torch.sin(
        2 * math.pi * t[None, None, :] * torch.rand(batch, WINDOW[0], 1, generator=g, dtype=torch.float64) / 10
    )
    return tone * (0.01 + torch.rand(batch, 1, 1, generator=g, dtype=torch.float64))


@pytest.mark.parametrize("snr_db", [5.0, 20.0, 35.0])
def test_measured_sensor_snr_equals_the_requested_one(snr_db: float) -> None:
    x = signal_batch()
    noisy = add_sensor_noise(x, snr_db, generator=torch.Generator().manual_seed(1))
    measured = measured_snr_db(x, noisy)
    # One draw of 8200 samples: the noise power scatters by √(2/8200) ≈ 1.6 % ≈ 0.07 dB.
    assert torch.all(torch.abs(measured - snr_db) < 0.3), measured


def test_sensor_snr_can_differ_per_batch_element() -> None:
    x = signal_batch(batch=3)
    snr = torch.tensor([25.0, 30.0, 35.0], dtype=torch.float64)
    measured = measured_snr_db(x, add_sensor_noise(x, snr, generator=torch.Generator().manual_seed(2)))
    assert torch.all(torch.abs(measured - snr) < 0.3)


def test_noise_std_is_the_window_rms_over_the_snr_amplitude_ratio() -> None:
    x = torch.full((1, 8, 1025), 2.0, dtype=torch.float64)  # power 4
    assert sensor_noise_std(x, 20.0).item() == pytest.approx(0.2, rel=1e-12)


def test_infinite_snr_adds_nothing_and_seeds_reproduce() -> None:
    x = signal_batch()
    torch.testing.assert_close(add_sensor_noise(x, math.inf), x, rtol=0, atol=0)
    a = add_sensor_noise(x, 10.0, generator=torch.Generator().manual_seed(5))
    b = add_sensor_noise(x, 10.0, generator=torch.Generator().manual_seed(5))
    c = add_sensor_noise(x, 10.0, generator=torch.Generator().manual_seed(6))
    torch.testing.assert_close(a, b, rtol=0, atol=0)
    assert not torch.equal(a, c)


def test_authors_snr_maps_to_twice_minus_ten_log_n() -> None:
    assert authors_snr_to_true_snr_db(30.0, 1025) == pytest.approx(60.0 - 30.107, abs=1e-3)
    assert authors_snr_to_true_snr_db(30.0, 8200) == pytest.approx(60.0 - 39.138, abs=1e-3)
    assert true_snr_to_authors_snr_db(authors_snr_to_true_snr_db(17.0, 1025), 1025) == pytest.approx(17.0)


@pytest.mark.parametrize(("norm_dims", "n_samples"), [((-1,), 1025), ((-2, -1), 8200)])
def test_authors_noise_has_the_derived_true_snr(norm_dims, n_samples) -> None:
    x = signal_batch()
    noisy = authors_sensor_noise(x, 30.0, torch.Generator().manual_seed(3), norm_dims=norm_dims)
    expected = authors_snr_to_true_snr_db(30.0, n_samples)
    assert torch.all(torch.abs(measured_snr_db(x, noisy) - expected) < 0.3)


def test_phase_noise_goes_through_the_loop_at_the_requested_snr() -> None:
    commanded = preset("gradual_frequency").phase_samples(1024)
    realized = add_phase_noise(commanded, 15.0, torch.Generator().manual_seed(0))
    clean = add_phase_noise(commanded, math.inf)
    noise = realized - clean
    snr = 10 * torch.log10(commanded.pow(2).mean() / noise.pow(2).mean())
    assert snr.item() == pytest.approx(15.0, abs=1e-9)
    # Coloured, not white: neighbouring samples of loop-shaped noise are strongly correlated.
    flat = noise.flatten()
    lag1 = torch.corrcoef(torch.stack([flat[:-1], flat[1:]]))[0, 1]
    assert lag1 > 0.8


def test_sensor_noise_rejects_a_signal_without_a_microphone_axis() -> None:
    with pytest.raises(ValueError, match=r"\(…, microphones, samples\)"):
        add_sensor_noise(torch.zeros(1025), 10.0)
