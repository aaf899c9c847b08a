"""What the live view draws, as pure functions of the data: the drone's outline, the axes of the
audio plots, the uncertainty ellipse, the plan against its limits, and the viewer's layout.

Kept apart from `companion.liveview` (which owns the recording stream) so that each piece can be
checked without a viewer.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from rotorloc.sim.scene import Scene

ELLIPSE_POINTS = 64
SPECTROGRAM_FFT = 128
WAVE_HEIGHT = 40.0  # plot units between the microphones' traces (the time axis is in ms)
SPEC_DB_RANGE = 80.0  # dB shown below the window's peak
COLORS = {  # RGB; the legend (LEGEND below) names them
    "walls": (200, 200, 200),
    "fix": (30, 144, 255),
    "window": (135, 206, 250),
    "truth": (50, 205, 50),
    "refused": (255, 69, 0),
    "body": (255, 215, 0),
    "mics": (238, 130, 238),
    "limit": (255, 0, 0),
}
LEGEND = """\
**Room** (metres, room frame)
- blue: the published fix, its 2σ ellipse and trail; light blue: this window's single estimate
- green: the true position and trail (simulation only)
- orange-red: a refused window, labelled with why (at the true position when known)
- yellow: the drone's body as estimated (arms, rotor discs), the arrow its heading (+x of the body)
- violet: the microphones

**Audio**: the window's eight microphones, time in ms (one trace per microphone, offset), and
microphone 0's spectrogram (frequency in Hz up, time in ms across, 80 dB below the peak).

**Rotors**: planned phase φ (the plan the estimator assumes) against the phase measured from
telemetry, rad; the plan's peak |φ̈| per rotor against the acceleration limit (rad/s²).
"""


def ellipse(centre: np.ndarray, cov: np.ndarray, n_sigma: float = 2.0) -> np.ndarray:
    """(K, 2) points of the n-σ ellipse of a 2-D Gaussian."""
    vals, vecs = np.linalg.eigh(cov)
    a = np.linspace(0, 2 * math.pi, ELLIPSE_POINTS)
    circle = np.stack([np.cos(a), np.sin(a)], 1) * n_sigma * np.sqrt(np.maximum(vals, 0))
    return centre + circle @ vecs.T


def spectrogram_db(x: np.ndarray, n_fft: int = SPECTROGRAM_FFT) -> np.ndarray:
    """(F, T) magnitude in dB, Hann window, hop n_fft/4."""
    hop = n_fft // 4
    frames = np.stack([x[i : i + n_fft] for i in range(0, len(x) - n_fft + 1, hop)], 1)
    mag = np.abs(np.fft.rfft(frames * np.hanning(n_fft)[:, None], axis=0))
    return 20 * np.log10(mag + 1e-9)


def body_outline(scene: Scene, position_m: np.ndarray, azimuth_rad: float) -> dict[str, np.ndarray]:
    """The drone in the room frame: arms (R, 2, 2), rotor discs (R, K, 2), mics (M, 2), heading (2,)."""
    c, s = math.cos(azimuth_rad), math.sin(azimuth_rad)
    rot = np.array([[c, -s], [s, c]])
    centre = np.asarray(position_m, dtype=np.float64)
    rotors = np.asarray(scene.drone.rotor_centres_m) @ rot.T + centre  # (R, 2)
    a = np.linspace(0, 2 * math.pi, 33)
    disc = scene.drone.rotor_radius_m * np.stack([np.cos(a), np.sin(a)], 1)  # (K, 2)
    mics = np.asarray(scene.mics.positions_m) @ rot.T + centre
    reach = float(np.linalg.norm(scene.drone.rotor_centres_m, axis=1).max())
    return {
        "arms": np.stack([np.broadcast_to(centre, rotors.shape), rotors], 1),
        "rotors": rotors[:, None, :] + disc[None],
        "mics": mics,
        "heading": reach * np.array([c, s]),
    }


def waveform_strips(signals: np.ndarray, rate_hz: float) -> list[np.ndarray]:
    """One (T, 2) trace per microphone: x = time in the window (ms), y = offset + signal.

    Each trace is scaled to its own peak, so that a quiet microphone is not a flat line next to
    a loud one; the traces sit WAVE_HEIGHT apart (mic 0 at the top), a square plot for a window
    of ≈ 340 ms and eight microphones.
    """
    t_ms = np.arange(signals.shape[1]) * 1e3 / rate_hz
    strips = []
    for m, x in enumerate(signals):
        y = (len(signals) - 1 - m) * WAVE_HEIGHT + 0.45 * WAVE_HEIGHT * x / max(float(np.abs(x).max()), 1e-12)
        strips.append(np.stack([t_ms, y], 1).astype(np.float32))
    return strips


def spectrogram_image(signal: np.ndarray, rate_hz: float) -> tuple[np.ndarray, list[tuple[float, float, str]]]:
    """(H, W) uint8 image of the spectrogram (low frequencies at the bottom) and its axis ticks.

    Ticks are (x px, y px, label): frequency in Hz along the left edge, time in ms along the
    bottom, in the image's pixel frame, for a Spatial2DView to draw as labelled points.
    """
    spec = spectrogram_db(signal)  # (F, T)
    img = np.clip((spec - spec.max() + SPEC_DB_RANGE) / SPEC_DB_RANGE * 255, 0, 255).astype(np.uint8)[::-1]
    n_f, n_t = spec.shape
    hop_s = SPECTROGRAM_FFT // 4 / rate_hz
    nyquist = rate_hz / 2
    ticks = []
    for f in np.arange(0.0, nyquist + 1e-9, 250.0):
        ticks.append((-0.5, (n_f - 1) * (1 - f / nyquist), f"{f:.0f} Hz"))
    for t_ms in np.arange(0.0, n_t * hop_s * 1e3, 100.0):
        ticks.append((t_ms / (hop_s * 1e3), n_f + 1.5, f"{t_ms:.0f} ms"))
    return img, ticks


def accel_peaks(phases: np.ndarray, period_s: float) -> np.ndarray:
    """(R,) peak |φ̈| of each rotor's planned phase over one period (rad/s²), periodic differences."""
    dt = period_s / phases.shape[1]
    acc = (np.roll(phases, -1, 1) - 2 * phases + np.roll(phases, 1, 1)) / dt**2
    return np.abs(acc).max(axis=1)


def blueprint() -> Any:
    """One view per kind of quantity: no view mixes units (a flag, metres and a count apart)."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial2DView(origin="/room", name="room [m]: fix, 2σ, truth, refused, drone"),
                rrb.TextDocumentView(origin="/legend", name="legend"),
                row_shares=[4, 2],
            ),
            rrb.Vertical(
                rrb.Spatial2DView(origin="/audio/waveform", name="microphones: time in window [ms]"),
                rrb.Spatial2DView(origin="/audio/spectrogram", name="mic 0 spectrogram [Hz × ms]"),
            ),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="/rotors/phase", name="rotor phase φ [rad]: planned vs measured"),
                rrb.TimeSeriesView(origin="/rotors/accel", name="plan peak |φ̈| [rad/s²] vs limit"),
                rrb.TimeSeriesView(origin="/accuracy", name="error to truth, aggregate spread [m]"),
                rrb.TimeSeriesView(origin="/aggregate/windows", name="windows in the fix [count]"),
                rrb.TimeSeriesView(origin="/aggregate/healthy", name="fix healthy [0/1]"),
                rrb.TextLogView(origin="/log", name="refused windows and unhealthy fixes"),
            ),
        ),
        collapse_panels=True,
    )
