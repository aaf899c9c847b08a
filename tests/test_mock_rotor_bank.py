"""The mock's rotor bank follows the firmware core's commanded phase as the angle it is."""

from __future__ import annotations

import math

import numpy as np
from rotorloc.sim.mock_fc.rotors import RotorBank

OMEGA = 148.0  # rad/s, about the hover rate
WALK = -6.5  # rad/s: the commanded phase's walk under a hover correction (measured in a calibration flight)


class _WrappedWalk:
    """ψ_cmd(t) = WALK·t + a small sine, wrapped to (−π, π] as the core sends it."""

    n_rotors = 4

    def at(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        psi = WALK * t + 0.2 * np.sin(2 * math.pi * 0.5 * t)
        wrapped = np.remainder(psi + math.pi, 2 * math.pi) - math.pi
        return np.tile(wrapped, (self.n_rotors, 1)), np.zeros((self.n_rotors, len(t)))


def test_a_commanded_phase_that_wraps_is_followed_the_short_way_round():
    """Over 3 s the command wraps at ±π twice; the shaft rate stays within 10 rad/s of Ω + walk
    (each wrap read as a number was a 2π step the loop chased: 710 rad/s for 10 ms), and the
    realized phase moves on without a step."""
    bank = RotorBank(_WrappedWalk(), lambda t: np.full(4, OMEGA), noise_std_rad=0.0)
    rates, phases = [], []
    for t in np.arange(0.01, 3.0, 0.01):
        bank.advance_to(float(t))
        s = bank.state()
        rates.append(s.rate_rad_s)
        phases.append(s.phase_rad)
    rates = np.array(rates)[20:]  # after the loop's first 0.2 s
    assert np.abs(rates - (OMEGA + WALK)).max() < 10.0, np.abs(rates - OMEGA - WALK).max()
    assert np.abs(np.diff(np.array(phases), axis=0)).max() < 0.1  # ≈ 0.06 rad a step of 10 ms
