"""The flight controller's side of TIMESYNC, seen from the companion (PX4 facts, cited).

PX4 converts the `usec` of our vision messages with its own TIMESYNC estimate of our clock
(Timesync.cpp `sync_stamp`), fed by *its* requests, which the link answers with our clock.
Two PX4 constants (Timesync.hpp) decide whether that works:
- CONVERGENCE_WINDOW = 500 accepted answers before PX4 uses the offset at all: 50 s at the
  Onboard mode's 10 Hz TIMESYNC stream (mavlink_main.cpp). `FcTimesyncBoost` asks for a
  faster stream with MAV_CMD_SET_MESSAGE_INTERVAL on message 111 (PX4's set_message_interval
  treats TIMESYNC like any stream) and puts the default back (interval 0) once it has
  answered enough requests, or when the link closes first (a short `rotorloc params` run
  must not leave a 200 Hz stream on the vehicle);
- MAX_RTT_SAMPLE = 10 ms: answers with a longer round trip are discarded. Over a path that
  slow (a MAVLink router such as MAVProxy, measured 20-80 ms on a loaded host) PX4 never
  converges and stamps every estimate on arrival. Our own round trips to the FC cross the
  same path, so `slow_path` says so from the link's clock map.
Until PX4's filter has converged, `sync_stamp` returns the arrival time: an estimate sent then
is fused as if it had no age (EKF2_EV_DELAY 0 in firmware_params/). `FcTimesyncBoost.px4_synced`
is the companion's view of that filter: enough answers sent over a path inside the gate since the
link came up or the FC rebooted (each resets PX4's filter or may have: a new boot's does).
The publisher holds its estimates until then (`PublishConfig.hold_until_fc_synced`).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

log = logging.getLogger("rotorloc.link")

MAVLINK_MSG_ID_TIMESYNC = 111
PX4_CONVERGENCE_WINDOW = 500  # Timesync.hpp CONVERGENCE_WINDOW
RESTORE_AFTER_ANSWERS = PX4_CONVERGENCE_WINDOW + 100  # margin for answers PX4 refused
SYNCED_AFTER_ANSWERS = RESTORE_AFTER_ANSWERS  # answers inside the gate before PX4 can stamp ours
PX4_MAX_RTT_SAMPLE_S = 0.010  # Timesync.hpp MAX_RTT_SAMPLE


class FcTimesyncBoost:
    """Speed up PX4's TIMESYNC stream after each connection until its filter can converge."""

    def __init__(self, boost_hz: float, send_interval: Callable[[float], None]):
        self.boost_hz = boost_hz
        self._send_interval = send_interval  # (interval µs) → SET_MESSAGE_INTERVAL(111, …)
        self.active = False
        self.answered_since_connect = 0
        self.answered_in_gate = 0  # … while our own round trips were inside PX4's gate

    def on_connected(self) -> None:
        """The link came up, or the FC rebooted (its filter and its stream rates start over)."""
        self.answered_since_connect = 0
        self.answered_in_gate = 0
        if self.boost_hz > 0:
            self.active = True
            self._send_interval(1e6 / self.boost_hz)

    def on_answered(self, in_gate: bool = True) -> None:
        """One of PX4's requests answered; `in_gate`: our round trips are under PX4's gate now
        (an answer over a slower path is one PX4 discards)."""
        self.answered_since_connect += 1
        self.answered_in_gate += int(in_gate)
        if self.active and self.answered_since_connect >= RESTORE_AFTER_ANSWERS:
            self.active = False
            self._send_interval(0.0)  # 0: PX4's default rate

    @property
    def px4_synced(self) -> bool:
        """PX4's TIMESYNC filter has (as far as we can tell) converged: it stamps our `usec`."""
        return self.answered_in_gate >= SYNCED_AFTER_ANSWERS

    def on_close(self) -> bool:
        """True if the FC still runs the fast stream and should be told to stop it now."""
        was_active, self.active = self.active, False
        return was_active


def slow_path(clock_map: Any) -> bool:
    """True when our round trips to the FC exceed PX4's TIMESYNC gate (PX4 cannot sync)."""
    est = clock_map.estimate()
    return est is not None and est.n_samples >= 8 and est.rtt_median_s >= PX4_MAX_RTT_SAMPLE_S
