"""Per-rotor waveforms φ, φ̇, φ̈ of one or more modulations (paper Fig. 5) as a PNG."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from rotorloc.sim.constants import HOVER_SHAFT_RATE_HZ, PERIOD_SAMPLES
from rotorloc.sim.geometry import CLOCKWISE, Drone
from rotorloc.sim.waveform import Modulation


@dataclass(frozen=True)
class ModulationPlotConfig:
    samples_per_period: int = PERIOD_SAMPLES
    panel_width_in: float = 3.2
    panel_height_in: float = 1.9
    dpi: int = 130


def plot_modulations(
    modulations: Sequence[Modulation],
    out_path: str | Path,
    config: ModulationPlotConfig | None = None,
    drone: Drone | None = None,
) -> Path:
    """One column per modulation, rows φ (deg), φ̇ (rad/s), φ̈ (rad/s²), rotors colour-coded."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    config = config or ModulationPlotConfig()
    drone = drone or Drone()
    if not modulations:
        raise ValueError("nothing to plot: give at least one modulation")
    n = config.samples_per_period
    cols = len(modulations)
    fig, axes = plt.subplots(
        3,
        cols,
        squeeze=False,
        sharex=True,
        figsize=(config.panel_width_in * cols, config.panel_height_in * 3),
    )
    rows = (
        ("φ [deg]", lambda m: np.degrees(m.phase_samples(n).numpy())),
        ("φ̇ [rad/s]", lambda m: m.rate_samples(n).numpy()),
        ("φ̈ [rad/s²]", lambda m: m.accel_samples(n).numpy()),
    )
    for c, mod in enumerate(modulations):
        revs = np.arange(n) * (mod.period_s / n) * HOVER_SHAFT_RATE_HZ  # nominal revolutions
        for r_i, (label, values) in enumerate(rows):
            ax = axes[r_i][c]
            data = values(mod)  # (R, n)
            for rotor in range(data.shape[0]):
                spin = drone.spin[rotor] if rotor < drone.n_rotors else None
                name = f"rotor {rotor}" + (
                    "" if spin is None else " CW" if spin == CLOCKWISE else " CCW"
                )
                ax.plot(revs, data[rotor], lw=1.0, label=name)
            ax.grid(alpha=0.3)
            if c == 0:
                ax.set_ylabel(label)
            peak = float(np.max(np.abs(data))) if data.size else math.nan
            ax.text(
                0.99,
                0.95,
                f"peak {peak:.3g}",
                transform=ax.transAxes,
                ha="right",
                va="top",
                fontsize=7,
            )
        axes[0][c].set_title(mod.name)
        axes[2][c].set_xlabel("nominal revolutions")
    axes[0][0].legend(fontsize=6, loc="lower left")
    fig.tight_layout()
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_path, dpi=config.dpi)
    plt.close(fig)
    return out_path
