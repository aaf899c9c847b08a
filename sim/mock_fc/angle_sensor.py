"""What the rotorloc module measures of each shaft: the angle ROTORLOC_ROTOR_PHASE reports.

The simulator knows each shaft's true angle θ_r (sim.mock_fc.rotors); a flight controller
does not. It reads a sensor at a control-loop instant, latches the reading with that
instant's timestamp, and its angle tracker (firmware/src/rlc_angle.c, through
`FirmwareCore`) turns the latches into the angle it reports (firmware_params/README.md §1):

- "encoder": an absolute encoder (or hall/index pulse train) of `counts_per_rev` counts,
  whose zero sits `zero_offset_rad` ahead of the simulator's (the mounting of the magnet
  against the blade). The count is floor((θ + offset) / 2π · counts_per_rev); the
  reported angle is the tracker's angle of the newest latch: quantized, offset, not
  drifting. Its rate is the ESC's own speed measurement (as before).
- "erpm": a board with only bidirectional DShot. Each control step the ESC reports its
  electrical period as a 12-bit eeem mmmm mmmm frame, period = m << e µs with a 9-bit
  mantissa m (the extended-telemetry format described at brushlesswhoop.com
  "DShot and Bidirectional DShot"), so the electrical rpm = 60e6 / period, divided by
  MOT_POLE_COUNT / 2 (PX4's DShot driver). The tracker integrates it (trapezoid): the
  reported angle starts at an unknown constant (0 at the first latch) and drifts with
  the period's quantization — the localizer's nuisance (the calibration issue).

A rotor's valid bit is the tracker's: set once it holds a latch no older than `max_age_us`
at the message's instant. The message is stamped with the latch instant, not the send
time, so a stalled loop shows as old telemetry (the companion's freshness check), never as
an old angle stamped new.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from itertools import takewhile

import numpy as np
from rotorloc.sim.mock_fc.firmware import AngleTracker, FirmwareCore
from rotorloc.sim.mock_fc.rotors import RotorState

ANGLE_SENSOR_KINDS = ("encoder", "erpm")
BDSHOT_MANTISSA_BITS = 9  # eeem mmmm mmmm
BDSHOT_MAX_EXPONENT = 7


@dataclass(frozen=True)
class AngleSensorConfig:
    kind: str = "encoder"
    counts_per_rev: int = 16384  # a 14-bit magnetic encoder: 0.38 mrad per count
    zero_offset_rad: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)  # the sensor's zero against θ's
    max_age_us: int = 20_000  # a latch older than this at the message's instant: not valid

    def __post_init__(self) -> None:
        if self.kind not in ANGLE_SENSOR_KINDS:
            raise ValueError(f"angle sensor kind {self.kind!r}: expected one of {ANGLE_SENSOR_KINDS}")
        if not 1 <= self.counts_per_rev <= 2**31:
            raise ValueError(f"angle sensor counts_per_rev must be in 1..2^31, got {self.counts_per_rev}")
        if not all(math.isfinite(o) for o in self.zero_offset_rad):
            raise ValueError(f"angle sensor zero_offset_rad must be finite, got {self.zero_offset_rad}")
        if self.max_age_us <= 0:
            raise ValueError(f"angle sensor max_age_us must be > 0, got {self.max_age_us}")


def bdshot_erpm(rate_rad_s: np.ndarray, pole_pairs: int) -> np.ndarray:
    """Electrical rpm as a bidirectional-DShot ESC reports it: its electrical period in µs
    truncated to a 9-bit mantissa times a power of two, then 60e6 / period."""
    rate = np.abs(np.asarray(rate_rad_s, dtype=np.float64))
    with np.errstate(divide="ignore"):
        period_us = np.where(rate > 0, 2 * math.pi / (rate * pole_pairs) * 1e6, np.inf)
    out = np.zeros_like(rate)
    for i, p in enumerate(period_us):
        if not math.isfinite(p):
            continue  # stopped: eRPM 0
        whole = int(p)
        e = min(max(0, whole.bit_length() - BDSHOT_MANTISSA_BITS), BDSHOT_MAX_EXPONENT)
        m = min(whole >> e, (1 << BDSHOT_MANTISSA_BITS) - 1)
        out[i] = 60e6 / (m << e) if m else 0.0
    return out


class AngleSensor:
    """The module's shaft-angle measurement, one tracker per rotor in the firmware core."""

    def __init__(self, core: FirmwareCore, config: AngleSensorConfig, fc_us: Callable[[float], int]) -> None:
        if len(config.zero_offset_rad) != core.n_rotors:
            raise ValueError(
                f"angle sensor zero_offset_rad has {len(config.zero_offset_rad)} values, "
                f"the airframe {core.n_rotors} rotors"
            )
        self.core, self.config, self.fc_us = core, config, fc_us
        self.offset = np.asarray(config.zero_offset_rad, dtype=np.float64)
        if config.kind == "encoder":
            core.angle_source(AngleTracker.ENCODER, config.counts_per_rev)
        else:
            core.angle_source(AngleTracker.ERPM)
        self._last_latch_t = -math.inf

    @property
    def integrates(self) -> bool:
        """True when every control step must be latched (the eRPM integral); an absolute
        encoder needs only the step a message reports."""
        return self.config.kind == "erpm"

    def counts(self, angle_rad: np.ndarray) -> np.ndarray:
        """The encoder counts of true shaft angles θ (unwrapped, so counts are too)."""
        turns = (np.asarray(angle_rad, dtype=np.float64) + self.offset) / (2 * math.pi)
        return np.floor(turns * self.config.counts_per_rev)

    def latch(self, states: Sequence[RotorState], pole_pairs: int) -> None:
        """Latch the control-loop states not latched yet (oldest first): the encoder reads
        only the newest, the eRPM integral needs every step."""
        fresh = list(takewhile(lambda s: s.t > self._last_latch_t, reversed(states)))[::-1]
        if not fresh:
            return
        if self.config.kind == "encoder":
            s = fresh[-1]
            self.core.latch_counts(self.fc_us(s.t), np.mod(self.counts(s.angle_rad), 2**32).astype(np.int64))
        else:
            for s in fresh:
                self.core.latch_erpm(self.fc_us(s.t), bdshot_erpm(s.rate_rad_s, pole_pairs), pole_pairs)
        self._last_latch_t = fresh[-1].t

    def measure(self, state: RotorState) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
        """(angle, rate, phase, valid bits) for the control-loop instant state.t (the
        message's time_usec): the phase is the true phase plus the angle's measurement error."""
        angle, valid = self.core.angles_at(self.fc_us(state.t), self.config.max_age_us)
        error = np.remainder(angle - state.angle_rad + math.pi, 2 * math.pi) - math.pi
        rate = state.rate_rad_s if self.config.kind == "encoder" else self.core.angle_rates_rad_s
        return angle, rate, state.phase_rad + error, valid
