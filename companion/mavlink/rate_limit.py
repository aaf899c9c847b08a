"""Token-bucket send-rate limiting for the link to the flight controller.

A telemetry link at 921600 baud carries ~90 kB/s; an estimator that floods it delays the
flight controller's own traffic. The bucket holds `burst` messages and refills at `rate_hz`.
"""

from __future__ import annotations

import time
from collections.abc import Callable


class TokenBucket:
    """`rate_hz` messages per second on average, at most `burst` back to back."""

    def __init__(self, rate_hz: float, burst: int, clock: Callable[[], float] = time.monotonic):
        if not rate_hz > 0:
            raise ValueError(f"send rate limit must be > 0 messages/s, got {rate_hz}")
        if burst < 1:
            raise ValueError(f"send burst must be ≥ 1 message, got {burst}")
        self.rate_hz = float(rate_hz)
        self.burst = int(burst)
        self._clock = clock
        self._tokens = float(burst)
        self._last = clock()

    def _refill(self) -> None:
        now = self._clock()
        self._tokens = min(self.burst, self._tokens + (now - self._last) * self.rate_hz)
        self._last = now

    def try_take(self) -> bool:
        """Take one token if there is one."""
        self._refill()
        if self._tokens >= 1.0:
            self._tokens -= 1.0
            return True
        return False

    def wait_time_s(self) -> float:
        """Seconds until a token is available (0 if one is)."""
        self._refill()
        return max(0.0, (1.0 - self._tokens) / self.rate_hz)
