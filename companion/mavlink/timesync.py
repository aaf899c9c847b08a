"""Map the flight controller's clock to ours from TIMESYNC round trips (MAVLink TIMESYNC, id 111).

Each exchange gives: we sent `ts1` (our clock) at local time t_send, the flight controller
stamped `tc1` (its clock), we received the answer at t_recv. With symmetric delays the FC
stamp corresponds to local time m = (t_send + t_recv)/2, and the asymmetry is bounded by the
round trip ρ = t_recv − t_send: the error of m is within ±ρ/2, i.e. σ ≈ ρ/(2√3) if uniform.

Model (offset and drift):   fc − local = θ + δ·(local − t_ref)
fitted by weighted least squares over a sliding window, weights 1/σ², round trips longer
than `max_rtt_factor` × the window's median rejected as queued. The parameter covariance is
scaled by the reduced χ² when the scatter exceeds the round-trip bound.

One window must hold one FC clock (after an FC reboot both boots' stamps in one
fit gave a "drift" of −0.55 … −4.9 and `fc_to_local` divided by 1 + drift through zero).
The map is reset (`reset`) when the FC's clock goes backwards (a reboot: its boot time
restarts), when `MAX_CONSECUTIVE_DEVIATIONS` answers in a row are more than
`MAX_DEVIATION_S` off the fit (a time jump; PX4 src/lib/timesync/Timesync.cpp `update` does
the same, with MAX_DEVIATION_SAMPLE = 100 ms), and by the link's owner on link loss. The
fitted drift is bounded by `MAX_DRIFT`: a crystal is within ±100 ppm and an RC oscillator
within ±1 %, so a fit beyond 2 % means the window mixes clocks, and is started afresh from
the newest answer (1 + drift then stays ≥ 0.98: `fc_to_local` never divides by ~0).
"""

from __future__ import annotations

import logging
import math
from collections import deque
from dataclasses import dataclass, replace

import numpy as np

log = logging.getLogger("rotorloc.timesync")
_SQRT12 = math.sqrt(12.0)
MAX_DEVIATION_S = 0.1  # PX4 Timesync.hpp MAX_DEVIATION_SAMPLE
MAX_CONSECUTIVE_DEVIATIONS = 5  # answers in a row that far off → the FC's clock jumped
MAX_DRIFT = 0.02  # |fc − local| rate (s/s): real crystals ~1e-5, RC oscillators ≤ 1e-2


@dataclass(frozen=True)
class ClockEstimate:
    """fc − local = offset_s + drift·(local − ref_local_s); σ's are one standard deviation."""

    offset_s: float
    drift: float  # dimensionless (s/s); ×1e6 for ppm
    offset_sigma_s: float
    drift_sigma: float
    cov_offset_drift: float
    ref_local_s: float
    n_samples: int
    rtt_median_s: float

    @property
    def drift_ppm(self) -> float:
        return self.drift * 1e6

    def fc_minus_local(self, local_s: float) -> tuple[float, float]:
        dt = local_s - self.ref_local_s
        d = self.offset_s + self.drift * dt
        drift_var = dt * dt * self.drift_sigma**2 if dt else 0.0  # one answer: σ_drift = ∞
        var = self.offset_sigma_s**2 + drift_var + 2 * dt * self.cov_offset_drift
        return d, math.sqrt(max(var, 0.0))


class ClockMapper:
    """Sliding-window offset+drift estimate of the flight controller's clock."""

    def __init__(self, window: int = 64, max_rtt_factor: float = 3.0, min_sigma_s: float = 1e-6):
        if window < 2:
            raise ValueError(f"timesync window must hold ≥ 2 samples, got {window}")
        self._samples: deque[tuple[float, float, float]] = deque(maxlen=window)
        self.max_rtt_factor = max_rtt_factor
        self.min_sigma_s = min_sigma_s
        self._estimate: ClockEstimate | None = None
        self._deviations = 0
        self.resets = 0
        self.last_reset_reason = ""

    def reset(self, reason: str) -> None:
        """Forget every answer (the FC's clock is not the one they measured)."""
        if self._samples:
            self.resets += 1
            self.last_reset_reason = reason
            log.warning("timesync reset: %s", reason)
        self._samples.clear()
        self._estimate = None
        self._deviations = 0

    def add_exchange(self, local_send_s: float, fc_s: float, local_recv_s: float) -> None:
        """One TIMESYNC round trip: our send time, the FC's stamp, our receive time (seconds)."""
        rtt = local_recv_s - local_send_s
        if not rtt >= 0:
            raise ValueError(f"timesync answer received before it was sent (rtt {rtt} s)")
        if not math.isfinite(fc_s):
            raise ValueError(f"timesync answer with a non-finite FC time {fc_s}")
        mid = 0.5 * (local_send_s + local_recv_s)
        if self._samples:
            last_mid, last_fc, _ = self._samples[-1]
            est = self.estimate()
            assert est is not None
            if fc_s < last_fc and mid >= last_mid:
                self.reset(f"flight-controller clock went backwards by {last_fc - fc_s:.3f} s (reboot)")
            elif abs(fc_s - mid - (pred := est.fc_minus_local(mid))[0]) > MAX_DEVIATION_S + 0.5 * rtt + 3 * pred[1]:
                # (the fit's own σ counts: a young fit's drift, clamped or not, extrapolates loosely)
                self._deviations += 1
                if self._deviations < MAX_CONSECUTIVE_DEVIATIONS:
                    return  # an outlier until proven otherwise: not fitted
                self.reset(f"flight-controller clock jumped ({MAX_CONSECUTIVE_DEVIATIONS} answers off the fit)")
            else:
                self._deviations = 0
        self._samples.append((mid, fc_s, rtt))
        self._estimate = None

    @property
    def n_samples(self) -> int:
        return len(self._samples)

    def estimate(self) -> ClockEstimate | None:
        """Current fit, None before the first sample."""
        if self._estimate is None and self._samples:
            est = self._fit()
            if abs(est.drift) - 3 * est.drift_sigma > MAX_DRIFT:  # significantly beyond
                newest = self._samples[-1]
                self.reset(f"fitted drift {est.drift:.3g} beyond ±{MAX_DRIFT:g}: clocks mixed")
                self._samples.append(newest)
                est = self._fit()
            # A few answers on a loaded link can fit any slope: the bound holds whatever they say.
            self._estimate = replace(est, drift=min(max(est.drift, -MAX_DRIFT), MAX_DRIFT))
        return self._estimate

    def _fit(self) -> ClockEstimate:
        s = np.array(self._samples)  # (N, 3): local mid, fc, rtt
        rtt_med = float(np.median(s[:, 2]))
        keep = s[:, 2] <= max(self.max_rtt_factor * rtt_med, 1e-6)
        s = s[keep]
        local, diff = s[:, 0], s[:, 1] - s[:, 0]
        sigma = np.maximum(s[:, 2] / _SQRT12, self.min_sigma_s)
        w = 1.0 / sigma**2
        ref = float(np.average(local, weights=w))
        n = len(s)
        if n == 1 or np.ptp(local) <= 0:
            off = float(np.average(diff, weights=w))
            return ClockEstimate(
                off,
                0.0,
                float(1 / math.sqrt(w.sum())),
                MAX_DRIFT,
                0.0,
                ref,
                n,
                rtt_med,  # the bound as σ
            )
        x = np.stack([np.ones(n), local - ref], axis=1)  # (N, 2)
        xtw = x.T * w
        cov = np.linalg.inv(xtw @ x)
        theta = cov @ (xtw @ diff)
        if n > 2:
            chi2 = float(np.sum(w * (diff - x @ theta) ** 2)) / (n - 2)
            cov = cov * max(1.0, chi2)
        return ClockEstimate(
            float(theta[0]),
            float(theta[1]),
            math.sqrt(cov[0, 0]),
            math.sqrt(cov[1, 1]),
            float(cov[0, 1]),
            ref,
            n,
            rtt_med,
        )

    def fc_to_local(self, fc_s: float) -> tuple[float, float]:
        """Local time (s) of FC time `fc_s`, and its σ (s). Raises if not yet synchronised."""
        est = self._require()
        # Solve fc = local + θ + δ(local − ref) for local.
        local = (fc_s - est.offset_s + est.drift * est.ref_local_s) / (1.0 + est.drift)
        return local, est.fc_minus_local(local)[1]

    def local_to_fc(self, local_s: float) -> tuple[float, float]:
        """FC time (s) at local time `local_s`, and its σ (s)."""
        d, sig = self._require().fc_minus_local(local_s)
        return local_s + d, sig

    def _require(self) -> ClockEstimate:
        est = self.estimate()
        if est is None:
            raise RuntimeError("flight-controller clock unknown: no TIMESYNC answer received yet")
        return est
