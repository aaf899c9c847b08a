"""The room's other sources (`sim.interference`): levels, colour, continuity across blocks."""

import math

import numpy as np
import pytest
from rotorloc.sim.interference import FanNoise, InterferenceConfig, RoomInterference, Tone

RATE = 3003.7356


def test_tone_has_its_level_and_frequency_and_joins_across_blocks():
    cfg = InterferenceConfig(tones=(Tone(60.0, -20.0),), reference_power_pa2=4.0)
    whole = RoomInterference(cfg, 3, RATE, seed=1).render(0.0, 3000)
    split = RoomInterference(cfg, 3, RATE, seed=1)
    joined = np.concatenate([split.render(0.0, 1000), split.render(1000 / RATE, 2000)], -1)
    np.testing.assert_allclose(joined, whole, atol=1e-12)
    assert np.mean(whole**2, -1) == pytest.approx([0.04] * 3, rel=0.01)  # 4 Pa² × 10^−2
    f = np.fft.rfftfreq(3000, 1 / RATE)
    assert f[np.argmax(np.abs(np.fft.rfft(whole[0])))] == pytest.approx(60.0, abs=RATE / 3000)


def test_fan_noise_is_low_pass_coloured_with_its_level():
    cfg = InterferenceConfig(fan=FanNoise(-10.0, corner_hz=80.0), reference_power_pa2=1.0)
    src = RoomInterference(cfg, 8, RATE, seed=2)
    x = np.concatenate([src.render(k / RATE * 4096, 4096) for k in range(8)], -1)  # continuous blocks
    assert np.mean(x**2) == pytest.approx(0.1, rel=0.1)
    psd = np.mean(np.abs(np.fft.rfft(x, axis=-1)) ** 2, 0)
    f = np.fft.rfftfreq(x.shape[-1], 1 / RATE)
    low, high = psd[(f > 10) & (f < 40)].mean(), psd[(f > 640) & (f < 800)].mean()
    # 1/(1 + (f/f_c)²): ≈ 0.9 at 25 Hz, ≈ 0.0125 at 720 Hz (the discrete filter: a little higher)
    assert 40 < low / high < 90
    assert abs(np.corrcoef(x[0], x[1])[0, 1]) < 0.05  # independent per microphone


def test_bad_interference_is_refused_with_a_reason():
    with pytest.raises(ValueError, match="Nyquist"):
        RoomInterference(InterferenceConfig(tones=(Tone(2000.0, -20),)), 2, RATE)
    with pytest.raises(ValueError, match="reference_power_pa2"):
        InterferenceConfig(reference_power_pa2=0.0)
    assert math.isfinite(RoomInterference(InterferenceConfig(), 2, RATE).render(0.0, 4).sum())
