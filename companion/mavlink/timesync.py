"""Map the flight controller's clock to ours from TIMESYNC round trips (MAVLink TIMESYNC, id 111).

Each exchange gives: we sent `ts1` (our clock) at local time t_send, the flight controller
stamped `tc1` (its clock), we received the answer at t_recv. With symmetric delays the FC
stamp corresponds to local time m = (t_send + t_recv)/2, and the asymmetry is bounded by the
round trip ρ = t_recv − t_send: the error of m is within ±ρ/2, i.e. σ ≈ ρ/(2√3) if uniform.

Model (offset and drift):   fc − local = θ + δ·(local − t_ref)
fitted by weighted least squares over a sliding window, weights 1/σ², round trips longer
than `max_rtt_factor` × the window's median rejected as queued. The parameter covariance is
scaled by the reduced χ² when the scatter exceeds the round-trip bound.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

_SQRT12 = math.sqrt(12.0)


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
        var = (
            self.offset_sigma_s**2 + dt * dt * self.drift_sigma**2 + 2 * dt * self.cov_offset_drift
        )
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

    def add_exchange(self, local_send_s: float, fc_s: float, local_recv_s: float) -> None:
        """One TIMESYNC round trip: our send time, the FC's stamp, our receive time (seconds)."""
        rtt = local_recv_s - local_send_s
        if not rtt >= 0:
            raise ValueError(f"timesync answer received before it was sent (rtt {rtt} s)")
        self._samples.append((0.5 * (local_send_s + local_recv_s), fc_s, rtt))
        self._estimate = None

    @property
    def n_samples(self) -> int:
        return len(self._samples)

    def estimate(self) -> ClockEstimate | None:
        """Current fit, None before the first sample."""
        if self._estimate is None and self._samples:
            self._estimate = self._fit()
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
                off, 0.0, float(1 / math.sqrt(w.sum())), math.inf, 0.0, ref, n, rtt_med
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
