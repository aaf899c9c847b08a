"""Aggregation of recent single-window estimates into one fix (paper §VII), with a
covariance and a health flag.

The fix fuses the estimates of the last windows (at most `max_windows`, none older than
`max_age_s`). Where the estimator gives each window a covariance (the ML localizer), by
their information, robust to outliers (`models.aggregation.huber_fuse`: Huber weights on
each window's Mahalanobis distance; a window's covariance floored at
`aggregate_sigma_floor_m`): the fix's covariance is the fused information's inverse, inflated
when the windows scatter more than their covariances say. Without covariances, the geometric
median: covariance the scatter of the windows about the median over the number of windows
(the median's standard error, ×π/2 for its efficiency), floored by the single-window σ² / n.
Healthy when there are enough windows, they span enough azimuths, and their RMS spread is
below `max_spread_m`.

A moving drone: each window is an estimate of where the drone was then, so the older windows are
first moved by the drone's own displacement since (`moved`: the flight controller's local position,
LOCAL_POSITION_NED, its difference between the two times, in the room frame). Without it a fix
lags a move by up to the windows' age: measured in a simulated flight of the demo (a 4 s move of
1.7 m), published fixes 35–83 cm behind while each window was within 5 cm. With EKF2 fusing these
estimates its local position is not independent of them, but over the few seconds aggregated its
displacement is the inertial prediction's; a reset of its origin moves every older window at once,
and the spread test below then refuses the fix.

Positions are (x, y) from a 2-D localizer or (x, y, z) from a 3-D one, the same for every
window of a flight; the fix and its covariance are then 3-D, the spread (the health test)
stays horizontal: the height is the least observable axis (its bound is ≈ 3–5 × x's,
benchmarks/RESULTS.md "the paper's 2-D model on windows from the 3-D room") and a
threshold set for the plane would refuse a good 3-D fix for its z scatter alone.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from rotorloc.companion.config import LocalizerConfig
from rotorloc.models.aggregation import geometric_median, huber_fuse


@dataclass(frozen=True)
class Fix:
    fc_s: float  # FC time of the newest window's centre: the estimate's timestamp
    position_m: np.ndarray  # (D,) room frame, D = 2, or 3 from a 3-D localizer
    covariance_m2: np.ndarray  # (D, D)
    n_windows: int
    azimuth_spread_rad: float
    spread_m: float
    healthy: bool
    reason: str


def azimuth_spread(az: np.ndarray) -> float:
    """Smallest arc (rad) holding every azimuth."""
    if len(az) < 2:
        return 0.0
    a = np.sort(np.remainder(az, 2 * math.pi))
    gaps = np.diff(np.concatenate([a, [a[0] + 2 * math.pi]]))
    return float(2 * math.pi - gaps.max())


class Aggregator:
    def __init__(self, cfg: LocalizerConfig):
        self.cfg = cfg
        self._items: deque[tuple[float, np.ndarray, float, np.ndarray | None]] = deque(maxlen=cfg.aggregate_max_windows)

    def clear(self) -> None:
        self._items.clear()

    def __len__(self) -> int:
        return len(self._items)

    def add(
        self,
        fc_s: float,
        position_m: np.ndarray,
        azimuth_rad: float,
        covariance_m2: np.ndarray | None = None,
        moved: Callable[[float, float], np.ndarray | None] | None = None,
    ) -> Fix:
        """The fix of the windows so far with this one (FC time `fc_s`); `moved(t, fc_s)`: the
        drone's displacement (D,) m in the room frame from an older window's time t to now (None:
        not known, that window as it is)."""
        pos = np.asarray(position_m, dtype=np.float64)
        cov_j = None if covariance_m2 is None else np.asarray(covariance_m2, dtype=np.float64)
        if cov_j is not None and (cov_j.shape != (len(pos), len(pos)) or not np.all(np.isfinite(cov_j))):
            raise ValueError(f"a window's covariance must be a finite ({len(pos)}, {len(pos)}) array, got {cov_j}")
        self._items.append((fc_s, pos, azimuth_rad, cov_j))
        while self._items and fc_s - self._items[0][0] > self.cfg.aggregate_max_age_s:
            self._items.popleft()
        if len({len(p) for _, p, _, _ in self._items}) > 1:
            raise ValueError(f"window estimates of {sorted({len(p) for _, p, _, _ in self._items})} coordinates mixed")
        pts = np.stack([p for _, p, _, _ in self._items])  # (J, D)
        if moved is not None:
            for j, (t, *_) in enumerate(list(self._items)[:-1]):
                d = moved(t, fc_s)
                if d is not None and np.all(np.isfinite(d)):
                    pts[j] += np.asarray(d, dtype=np.float64)[: pts.shape[1]]
        az = np.array([a for _, _, a, _ in self._items])
        n = len(pts)
        if all(c is not None for *_, c in self._items):
            med, cov = self._fused(pts, np.stack([c for *_, c in self._items]))
        else:
            med = geometric_median(torch.as_tensor(pts)).numpy() if n > 1 else pts[0]
            d = pts - med
            cov = (math.pi / 2) * (d.T @ d) / max(n - 1, 1) / n
            cov = cov + np.eye(pts.shape[1]) * self.cfg.single_window_sigma_m**2 / n
        spread = float(np.sqrt(np.mean(np.sum((pts - med)[:, :2] ** 2, axis=1))))  # horizontal (module doc)
        arc = azimuth_spread(az)
        reason = ""
        if n < self.cfg.aggregate_min_windows:
            reason = f"{n} of {self.cfg.aggregate_min_windows} windows"
        elif arc < math.radians(self.cfg.min_azimuth_spread_deg):
            reason = f"azimuth spread {math.degrees(arc):.0f}° < {self.cfg.min_azimuth_spread_deg}°"
        elif spread > self.cfg.max_spread_m:
            reason = f"windows disagree ({spread:.2f} m spread)"
        return Fix(fc_s, med, cov, n, arc, spread, not reason, reason)

    def _fused(self, pts: np.ndarray, covs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(fix (D,), covariance (D, D)) of windows (J, D) with covariances (J, D, D), each floored."""
        lam, vec = np.linalg.eigh((covs + covs.transpose(0, 2, 1)) / 2)
        lam = np.maximum(lam, self.cfg.aggregate_sigma_floor_m**2)
        floored = np.einsum("jik,jk,jlk->jil", vec, lam, vec)
        y, cov, _ = huber_fuse(torch.as_tensor(pts), torch.as_tensor(floored))
        return y.numpy(), cov.numpy()
