"""PX4's TIMESYNC side, as the mock flight controller runs it (facts from PX4's source).

PX4 (src/modules/mavlink/mavlink_timesync.cpp, `MavlinkTimesync::handle_message`):
- a TIMESYNC with tc1 == 0 is a request: answered at once with tc1 = FC boot time in ns and
  ts1 echoed;
- a TIMESYNC with tc1 > 0 is the answer to PX4's own request and feeds `Timesync::update`.
PX4 sends its own requests as the TIMESYNC stream (tc1 = 0, ts1 = boot time in ns), 10 Hz in
the Onboard mode (mavlink_main.cpp, `configure_streams_to_default`, MAVLINK_MODE_ONBOARD).

The estimator (src/lib/timesync/Timesync.cpp, Timesync.hpp), all in µs:
- offset = (ts1 + now)/2 − tc1: our send/receive midpoint minus the remote stamp, i.e.
  FC time − companion time; rtt = now − ts1;
- samples with rtt ≥ MAX_RTT_SAMPLE (10 ms) are not used (a warning after more than 10 in
  a row, no reset);
- once converged, a sample more than MAX_DEVIATION_SAMPLE (100 ms) from the estimate is not
  used; more than 10 such in a row reset the filter ("Time jump detected");
- otherwise a double exponential filter (offset and skew) whose gains go from 0.05 to 0.003
  along a sigmoid of sample count / CONVERGENCE_WINDOW; the first sample sets the offset;
- converged after CONVERGENCE_WINDOW = 500 accepted samples (50 s at the Onboard 10 Hz);
- `sync_stamp(usec)` = usec + offset once converged, otherwise the arrival time
  (hrt_absolute_time()): PX4 then uses *when the message arrived* as the sample time.
`handle_message_vision_position_estimate` and `handle_message_odometry`
(mavlink_receiver.cpp) set timestamp_sample = sync_stamp(usec / time_usec).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

ALPHA_GAIN_INITIAL = 0.05
BETA_GAIN_INITIAL = 0.05
ALPHA_GAIN_FINAL = 0.003
BETA_GAIN_FINAL = 0.003
CONVERGENCE_WINDOW = 500
MAX_RTT_SAMPLE_US = 10_000
MAX_DEVIATION_SAMPLE_US = 100_000
MAX_CONSECUTIVE_HIGH_RTT = 10
MAX_CONSECUTIVE_HIGH_DEVIATION = 10


@dataclass
class TimesyncStats:
    accepted: int = 0
    high_rtt: int = 0  # answers refused for rtt ≥ MAX_RTT_SAMPLE_US
    high_deviation: int = 0  # refused as > MAX_DEVIATION_SAMPLE_US off a converged estimate
    resets: int = 0  # "Time jump detected"
    last_rtt_us: int = 0


class Px4Timesync:
    """PX4's `Timesync` filter: FC − companion clock offset from TIMESYNC answers (µs)."""

    def __init__(self) -> None:
        self.stats = TimesyncStats()
        self.reset_filter()

    def reset_filter(self) -> None:
        self.sequence = 0
        self.offset_us = 0.0
        self.skew = 0.0
        self._high_deviation_count = 0
        self._high_rtt_count = 0

    @property
    def converged(self) -> bool:
        return self.sequence >= CONVERGENCE_WINDOW

    def update(self, now_us: int, remote_ns: int, originate_ns: int) -> None:
        """One answer to our request: our time now, the remote stamp tc1, our echoed ts1."""
        if remote_ns <= 0:
            return
        originate_us, remote_us = originate_ns // 1000, remote_ns // 1000
        offset_us = (originate_us + now_us - 2 * remote_us) // 2
        rtt_us = now_us - originate_us
        self.stats.last_rtt_us = rtt_us
        if not 0 <= rtt_us < MAX_RTT_SAMPLE_US:
            self.stats.high_rtt += 1
            self._high_rtt_count += 1
            if self._high_rtt_count > MAX_CONSECUTIVE_HIGH_RTT:
                self._high_rtt_count = 0  # PX4 only rate-limits its warning here
            return
        if self.converged and abs(self.offset_us - offset_us) > MAX_DEVIATION_SAMPLE_US:
            self.stats.high_deviation += 1
            self._high_deviation_count += 1
            if self._high_deviation_count > MAX_CONSECUTIVE_HIGH_DEVIATION:
                self.stats.resets += 1
                self.reset_filter()
            return
        if self.converged:
            alpha, beta = ALPHA_GAIN_FINAL, BETA_GAIN_FINAL
        else:
            progress = self.sequence / CONVERGENCE_WINDOW
            p = 1.0 - math.exp(0.5 * (1.0 - 1.0 / (1.0 - progress)))
            alpha = p * ALPHA_GAIN_FINAL + (1.0 - p) * ALPHA_GAIN_INITIAL
            beta = p * BETA_GAIN_FINAL + (1.0 - p) * BETA_GAIN_INITIAL
        self._add_sample(offset_us, alpha, beta)
        self.sequence += 1
        self.stats.accepted += 1
        self._high_deviation_count = 0
        self._high_rtt_count = 0

    def _add_sample(self, offset_us: int, alpha: float, beta: float) -> None:
        previous = self.offset_us
        if self.sequence == 0:
            self.offset_us = float(offset_us)
            return
        self.offset_us = alpha * offset_us + (1.0 - alpha) * (self.offset_us + self.skew)
        self.skew = beta * (self.offset_us - previous) + (1.0 - beta) * self.skew

    def sync_stamp(self, usec: int, arrival_us: int) -> int:
        """FC time (µs) of a companion stamp; the arrival time until converged (PX4)."""
        if self.converged:
            return int(usec + int(self.offset_us))
        return arrival_us
