"""Per-rotor waveforms φ, φ̇, φ̈ of one or more modulations (paper Fig. 5) as a PNG."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from rotorloc.sim.constants import HOVER_SHAFT_RATE_HZ, PERIOD_SAMPLES
from rotorloc.sim.geometry import CLOCKWISE, Drone
from rotorloc.sim.limits import PhysicalLimits
from rotorloc.sim.waveform import Modulation

OFF_SCALE = 4.0  # a limit this many times the data's peak is written, not drawn (it would flatten the curves)


def rate_limits(limits: PhysicalLimits) -> tuple[float, float]:
    """(lowest, highest) φ̇ the motors allow around hover, rad/s: the rpm envelope less Ω."""
    rpm = 2 * math.pi / 60
    return limits.min_motor_rpm * rpm - limits.shaft_rate_rad_s, limits.max_motor_rpm * rpm - limits.shaft_rate_rad_s


def accel_limit(limits: PhysicalLimits) -> float:
    """The tighter of the hard limits on |φ̈|, rad/s²: the paper's α_max and the motor slew."""
    return min(limits.max_phase_accel_rad_s2, limits.max_motor_slew_rpm_per_s * 2 * math.pi / 60)


def _draw_limits(ax, lo: float, hi: float, peak: float, unit: str) -> None:
    """Dashed lines at the limits, or a note when they are far off the data's scale."""
    if max(abs(lo), abs(hi)) <= OFF_SCALE * max(peak, 1e-12):
        for y in (lo, hi):
            ax.axhline(y, color="tab:red", ls="--", lw=0.8)
    else:
        ax.text(
            0.01,
            0.05,
            f"limits {lo:.3g} … {hi:.3g} {unit} (off scale)",
            transform=ax.transAxes,
            fontsize=6,
            color="tab:red",
        )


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
    limits: PhysicalLimits | None = None,
) -> Path:
    """One column per modulation, rows φ (deg), φ̇ (rad/s), φ̈ (rad/s²), rotors colour-coded; the
    hard limits on φ̇ (motor speed envelope) and φ̈ (acceleration, motor slew) in red."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    config = config or ModulationPlotConfig()
    drone = drone or Drone()
    limits = limits or PhysicalLimits()
    a_max = accel_limit(limits)
    row_limits = {1: (*rate_limits(limits), "rad/s"), 2: (-a_max, a_max, "rad/s²")}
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
                name = f"rotor {rotor}" + ("" if spin is None else " CW" if spin == CLOCKWISE else " CCW")
                ax.plot(revs, data[rotor], lw=1.0, label=name)
            ax.grid(alpha=0.3)
            if c == 0:
                ax.set_ylabel(label)
            peak = float(np.max(np.abs(data))) if data.size else math.nan
            if r_i in row_limits:
                _draw_limits(ax, *row_limits[r_i][:2], peak, row_limits[r_i][2])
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
