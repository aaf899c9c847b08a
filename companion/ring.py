"""Thread-safe ring buffer of multichannel audio with capture timestamps and gap marks.

The PortAudio callback (a C thread) calls `write(block, adc_time_s, overflow)`: a copy
and a few integer updates under a lock, nothing slow. Frames get absolute indices from
the first one written. Each block's ADC time (host monotonic seconds) is kept, so any
frame index maps to a capture time; when a block's time is later than the previous
block's end by more than `gap_tolerance_frames`, the missing frames are skipped in the
index (the ring stays time-consistent) and the skipped range is recorded as a gap. An
input overflow reported by PortAudio marks the block itself as a gap. Readers (asyncio)
ask for a frame range and get it only if it is still held, with a flag saying whether
any gap touches it — a window with a gap is discarded, never silently used.
"""

from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass

import numpy as np


@dataclass
class RingStats:
    frames: int = 0  # frames written
    blocks: int = 0
    gaps: int = 0  # discontinuities and overflows
    gap_frames: int = 0  # frames lost in discontinuities
    overflows: int = 0  # blocks PortAudio flagged input_overflow
    settling: int = 0  # blocks stamped while the capture clock settled (unusable, not gaps)
    last_write_host_s: float = float("nan")


class AudioRing:
    def __init__(self, channels: int, rate_hz: float, capacity_frames: int, gap_tolerance_frames: int = 64):
        if channels < 1 or capacity_frames < 1:
            raise ValueError("AudioRing needs ≥ 1 channel and ≥ 1 frame of capacity")
        self.channels = channels
        self.rate_hz = float(rate_hz)
        self.capacity = int(capacity_frames)
        self.gap_tolerance_frames = int(gap_tolerance_frames)
        self._buf = np.zeros((self.capacity, channels), dtype=np.float32)
        self._lock = threading.Lock()
        self._end = 0  # absolute index one past the newest frame
        self._stamps: deque[tuple[int, float]] = deque(maxlen=4096)  # (first frame, ADC time)
        self._gaps: deque[tuple[int, int]] = deque(maxlen=1024)  # [start, end) frame ranges
        self.stats = RingStats()
        self.recorder = None  # companion.recording.Recorder: every block written is also recorded

    # --- writer (any thread) ----------------------------------------------------------------

    def write(
        self,
        block: np.ndarray,
        adc_time_s: float,
        overflow: bool = False,
        host_now_s: float = float("nan"),
        settling: bool = False,
    ) -> None:
        """Append (n, channels) frames captured from ADC time `adc_time_s` (host seconds).
        `settling`: the stamp is not trusted yet (kept out of every window, like a gap, but
        counted apart: a stream's first blocks are not a fault)."""
        n = block.shape[0]
        with self._lock:
            if self._stamps:
                f0, t0 = self._stamps[-1]
                expected = t0 + (self._end - f0) / self.rate_hz
                jump = int(round((adc_time_s - expected) * self.rate_hz))
                if jump > self.gap_tolerance_frames:
                    self._gaps.append((self._end, self._end + jump))
                    self._end += jump
                    self.stats.gaps += 1
                    self.stats.gap_frames += jump
            start = self._end
            if overflow:
                self._gaps.append((start, start + n))
                self.stats.gaps += 1
                self.stats.overflows += 1
            elif settling:
                self._gaps.append((start, start + n))
                self.stats.settling += 1
            idx = (start + np.arange(n)) % self.capacity
            self._buf[idx] = block
            self._stamps.append((start, float(adc_time_s)))
            self._end = start + n
            self.stats.frames += n
            self.stats.blocks += 1
            self.stats.last_write_host_s = host_now_s
        if self.recorder is not None:
            self.recorder.add_audio(block, adc_time_s, host_now_s, overflow, settling)

    def mark_gap(self) -> None:
        """The stream broke (device lost): whatever comes next is not continuous with this."""
        with self._lock:
            self._stamps.clear()
            self._gaps.append((self._end, self._end + 1))
            self._end += 1
            self.stats.gaps += 1

    # --- readers ----------------------------------------------------------------------------

    @property
    def end_frame(self) -> int:
        with self._lock:
            return self._end

    def time_of_frame(self, frame: float) -> float | None:
        """Capture time (host s) of a frame index, from the nearest preceding block stamp."""
        with self._lock:
            return self._time_of_frame(frame)

    def _time_of_frame(self, frame: float) -> float | None:
        best = None
        for f0, t0 in reversed(self._stamps):
            best = (f0, t0)
            if f0 <= frame:
                break
        if best is None:
            return None
        return best[1] + (frame - best[0]) / self.rate_hz

    def frame_of_time(self, t_s: float) -> float | None:
        """Fractional frame index captured at host time t_s (nearest block stamp before it)."""
        with self._lock:
            if not self._stamps:
                return None
            best = self._stamps[0]
            for f0, t0 in reversed(self._stamps):
                if t0 <= t_s:
                    best = (f0, t0)
                    break
            return best[0] + (t_s - best[1]) * self.rate_hz

    def read(self, start: int, n: int) -> tuple[np.ndarray, bool] | None:
        """Frames [start, start + n) as (n, channels) and whether a gap touches them;
        None when not all of them are held (not yet written or already overwritten)."""
        with self._lock:
            if start < self._end - self.capacity or start + n > self._end or n <= 0:
                return None
            gap = any(g0 < start + n and g1 > start for g0, g1 in self._gaps)
            idx = (start + np.arange(n)) % self.capacity
            return self._buf[idx].copy(), gap
