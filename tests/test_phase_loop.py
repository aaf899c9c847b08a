"""The shaft-angle loop P = 1/s, C = (250 s + 200)/(s + 1) in both forms."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.signal
import torch
from rotorloc.sim.constants import MODEL_RATE_HZ, PERIOD_S
from rotorloc.sim.phase_loop import ShaftAngleLoop, ShaftAngleLoopConfig, loop_noise, realize_phase
from rotorloc.sim.presets import preset

CONFIG = ShaftAngleLoopConfig()
GRID_DT_S = PERIOD_S / 1024


def test_state_space_has_the_closed_loop_transfer_function() -> None:
    a, b, c, d = CONFIG.state_space()
    num, den = scipy.signal.ss2tf(a, b, c, d, input=0)
    np.testing.assert_allclose(den, [1.0, 251.0, 200.0], atol=1e-10)
    np.testing.assert_allclose(num[0], [0.0, 250.0, 200.0], atol=1e-10)
    num_d, _ = scipy.signal.ss2tf(a, b, c, d, input=1)
    np.testing.assert_allclose(num_d[0], [0.0, 1.0, 1.0], atol=1e-10)  # S_d = (s + 1)/den
    np.testing.assert_allclose(sorted(np.roots(den)), [-250.2006, -0.7994], atol=1e-4)


def test_discrete_step_response_matches_the_transfer_function() -> None:
    loop = ShaftAngleLoop(n_rotors=1, dt_s=1.0 / MODEL_RATE_HZ)
    n = 3000  # one second
    realized = np.array([loop.step(np.ones(1))[0] for _ in range(n)])
    # The bilinear transform treats the input as linear between samples, so a step applied
    # at sample 0 acts as if it arrived half a sample early: compare at t = (n + ½)/f_s.
    half_steps = np.arange(2 * n) * (0.5 / MODEL_RATE_HZ)
    _, expected = scipy.signal.step(([250.0, 200.0], [1.0, 251.0, 200.0]), T=half_steps)
    np.testing.assert_allclose(realized, expected[1::2], atol=1.5e-3)
    assert abs(1.0 - realized[int(0.02 * MODEL_RATE_HZ)]) < 0.01  # within 1 % after 20 ms


@pytest.mark.parametrize("harmonic", [1, 3, 10])
def test_sinusoidal_steady_state_matches_the_frequency_response(harmonic: int) -> None:
    omega = 2 * math.pi * harmonic / PERIOD_S
    loop = ShaftAngleLoop(n_rotors=1, dt_s=GRID_DT_S)
    t = np.arange(6 * 1024) * GRID_DT_S
    out = np.array([loop.step(np.array([math.sin(omega * ti)]))[0] for ti in t])
    tail, t_tail = out[-1024:], t[-1024:]
    # Least-squares fit of a sin + b cos over the last period = T(jω) as a + jb.
    fit = np.linalg.lstsq(np.stack([np.sin(omega * t_tail), np.cos(omega * t_tail)], 1), tail, rcond=None)[0]
    response = CONFIG.tracking_response(np.array([omega]))[0]
    assert abs(complex(fit[0], fit[1]) - response) < 2e-3 * abs(response)
    if harmonic == 10:  # the fast sine: realized at |T| 0.81, 37° late
        assert abs(response) == pytest.approx(0.806, abs=2e-3)
        assert math.degrees(-np.angle(response)) == pytest.approx(36.6, abs=0.3)


def test_periodic_torch_form_equals_the_time_domain_steady_state() -> None:
    commanded = preset("gradual_frequency").phase_samples(1024)  # (4, 1024)
    loop = ShaftAngleLoop(n_rotors=4, dt_s=GRID_DT_S)
    cmd = commanded.numpy()
    for _ in range(4):
        last = np.stack([loop.step(cmd[:, i]) for i in range(1024)], 1)
    periodic = realize_phase(commanded).detach().numpy()
    np.testing.assert_allclose(last, periodic, atol=2e-4 * np.abs(cmd).max())


@pytest.mark.parametrize("noise_input", ["disturbance", "sensor"])
def test_time_domain_noise_has_the_requested_stationary_std(noise_input: str) -> None:
    config = ShaftAngleLoopConfig(noise_input=noise_input)
    loop = ShaftAngleLoop(n_rotors=4, noise_std_rad=0.01, seed=3, config=config)
    realized = np.stack([loop.step(np.zeros(4)) for _ in range(40000)])
    assert realized[4000:].std() == pytest.approx(0.01, rel=0.06)


def test_disturbance_noise_is_coloured_like_the_loop() -> None:
    # Average periodogram of the periodic noise vs |S_d(jω)|²: flat at 1/250² up to the
    # 250 rad/s corner, then falling as 1/ω².
    noise = loop_noise((256, 1024), generator=torch.Generator().manual_seed(0)).numpy()
    psd = (np.abs(np.fft.rfft(noise, axis=-1)) ** 2).mean(0)
    omega = 2 * math.pi * np.arange(psd.size) / PERIOD_S
    shape = np.abs(CONFIG.noise_response(omega)) ** 2
    low, high = slice(3, 8), slice(300, 400)  # 55–130 rad/s and 5.5–7.4 krad/s
    measured = psd[low].mean() / psd[high].mean()
    expected = shape[low].mean() / shape[high].mean()
    assert measured == pytest.approx(expected, rel=0.2)
    assert expected > 100.0


def test_phase_noise_snr_is_exact_over_the_window() -> None:
    commanded = preset("slow_sine").phase_samples(1024)[None].repeat(3, 1, 1)  # (3, 4, 1024)
    snr = torch.tensor([10.0, 20.0, 30.0], dtype=torch.float64)
    realized = realize_phase(commanded, snr, generator=torch.Generator().manual_seed(1))
    tracked = realize_phase(commanded)
    noise_power = (realized - tracked).pow(2).mean(dim=(-2, -1))
    measured = 10 * torch.log10(commanded.pow(2).mean(dim=(-2, -1)) / noise_power)
    torch.testing.assert_close(measured, snr, rtol=0, atol=1e-9)


def test_phase_noise_ignores_the_rotors_constant_offsets() -> None:
    """The `offset` preset is slow_sine plus r·90° per rotor: the same modulation, so the same
    noise at the same SNR (measured against mean(φ²), the constants made it 21.7 dB louder on
    the shipped learned plan: `reports/neural/small/README.md`, "Robustness")."""
    sine = preset("slow_sine").phase_samples(1024)
    shifted = preset("offset").phase_samples(1024)
    assert float((shifted - sine).std(-1).max()) < 1e-12 and float((shifted - sine).abs().max()) > 4.0
    noise = [
        realize_phase(p, 20.0, generator=torch.Generator().manual_seed(3)) - realize_phase(p) for p in (sine, shifted)
    ]
    torch.testing.assert_close(noise[1], noise[0], rtol=0, atol=1e-12)
    assert 10 * math.log10(float(sine.pow(2).mean() / noise[0].pow(2).mean())) == pytest.approx(20.0, abs=1e-9)


def test_gradient_is_straight_through_by_default_and_through_the_loop_on_request() -> None:
    n = 1024
    wave = torch.sin(2 * math.pi * 10 * torch.arange(n, dtype=torch.float64) / n)[None]
    commanded = torch.zeros(1, n, dtype=torch.float64, requires_grad=True)
    (realize_phase(commanded, 20.0) * wave).sum().backward()
    torch.testing.assert_close(commanded.grad, wave)
    commanded.grad = None
    (realize_phase(commanded, 20.0, straight_through=False) * wave).sum().backward()
    gain = commanded.grad.abs().max().item()
    assert gain == pytest.approx(0.806, abs=3e-3)  # |T| at harmonic 10


def test_reset_returns_the_loop_to_rest() -> None:
    loop = ShaftAngleLoop(n_rotors=2)
    first = [loop.step(np.array([0.1, -0.2])) for _ in range(50)]
    loop.reset()
    second = [loop.step(np.array([0.1, -0.2])) for _ in range(50)]
    np.testing.assert_array_equal(first, second)


def test_bad_input_is_rejected_with_the_reason() -> None:
    loop = ShaftAngleLoop(n_rotors=4)
    with pytest.raises(ValueError, match=r"shape \(4,\)"):
        loop.step(np.zeros(3))
    with pytest.raises(ValueError, match="must be finite"):
        loop.step(np.array([0.0, np.nan, 0.0, 0.0]))
    with pytest.raises(ValueError, match="dt_s must be a positive finite"):
        ShaftAngleLoop(dt_s=0.0)
    with pytest.raises(ValueError, match="noise_input must be 'disturbance' or 'sensor'"):
        ShaftAngleLoopConfig(noise_input="encoder")


def test_a_block_of_steps_is_the_same_as_one_step_at_a_time():
    """`step_block` (the mock's bulk stepping) against `step`, noise draws included."""
    one, block = (ShaftAngleLoop(n_rotors=4, dt_s=1e-3, noise_std_rad=0.002, seed=5) for _ in range(2))
    cmd = 0.3 * np.sin(np.arange(700)[:, None] * 0.01 + np.arange(4)[None, :])
    expected = np.stack([one.step(c) for c in cmd])
    got = np.concatenate([block.step_block(cmd[:300]), block.step_block(cmd[300:])])
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-15)
    with pytest.raises(ValueError, match="finite"):
        block.step_block(np.full((3, 4), np.nan))
