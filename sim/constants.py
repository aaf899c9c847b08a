"""Physical constants and the reference operating point (REFERENCE.md, paper §VIII-B).

Every other module takes these as defaults of its config dataclasses; none repeats them.
"""

from __future__ import annotations

import math

SPEED_OF_SOUND_M_S = 343.0
"""Speed of sound c in air at about 20 °C."""

HOVER_SHAFT_RATE_HZ = 23.4666844
"""Nominal shaft rate at hover (revolutions per second; 1408 rpm)."""

HOVER_SHAFT_RATE_RAD_S = 2.0 * math.pi * HOVER_SHAFT_RATE_HZ
"""Ω = 147.446 rad/s."""

N_BLADES = 2
"""Blades per rotor: blade-pass frequency f_B = N_BLADES × shaft rate."""

SAMPLES_PER_REV = 128
"""Model (angle-domain) sampling: samples per nominal revolution."""

MODEL_RATE_HZ = SAMPLES_PER_REV * HOVER_SHAFT_RATE_HZ
"""f_s = 3003.7356 Hz."""

PERIOD_REVS = 8
"""Modulation period T_p in nominal revolutions (paper: T_p = 16π/ω)."""

PERIOD_S = PERIOD_REVS / HOVER_SHAFT_RATE_HZ
"""T_p ≈ 0.3409 s."""

PERIOD_SAMPLES = SAMPLES_PER_REV * PERIOD_REVS
"""Samples per modulation period at the model rate: 1024, the grid the rotor phases are given on."""

WINDOW_SAMPLES = PERIOD_SAMPLES + 1
"""Samples per localization window at the model rate (one period plus one sample: 1025)."""

HARMONICS = (0.5, 1.0, 2.0, 3.0)
"""Source harmonics h as multiples of the blade-pass frequency (0.5 = shaft rate)."""

MIC_COUNT = 8
"""Microphones on the reference airframe, on one ring around the body centre."""

MIC_RING_RADIUS_M = 0.9144
"""Radius of the reference microphone ring (36 in); also the body's keep-out radius there."""
