"""MAVLink 2 signing for both ends of the link (MAVLink message signing, mavlink.io guide).

The signing timestamp counts 10 µs units since 2015-01-01 00:00:00 UTC. The key file holds
the 32 raw key bytes or 64 hexadecimal characters (whitespace around them ignored); it should
be readable by its owner only.

pymavlink's own check (`MAVLink.check_signature` in the generated dialect) has three holes
this module closes, each against the MAVLink 2 signing spec ("Timestamp handling",
"Accepting signed packets"):
- it stores a frame's timestamp *before* it checks the signature, so one forged frame with
  timestamp 2⁴⁸−1 makes every later genuine frame of that (link id, system, component)
  stream "old": the peer is locked out. Here the signature is checked first and only a
  correctly signed frame moves a stream's timestamp.
- its state lives in each parser object; the mock flight controller keeps one parser per UDP
  source address, so a correctly signed frame replayed from a new port met a fresh state and
  was accepted. Here one `ClockedSigning` holds the per-stream timestamps for a whole
  endpoint, keyed by (link id, system id, component id) as the spec says, whatever the address.
- `sign_packet` advances the outgoing timestamp by one (10 µs) per frame, starting from the
  wall clock once: a mock that sends 200 frames/s falls behind the clock by ~1 s every 1.2 s,
  and after ~60 s a newly joining receiver refuses it as a stale new stream (the spec's one
  minute window). Here the outgoing timestamp is max(last + 1, clock), so it follows the
  clock (the spec: "should use the system clock … increment by one per message").
"""

from __future__ import annotations

import hashlib
import hmac
import os
import stat
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

SIGNING_EPOCH_UNIX_S = 1420070400  # 2015-01-01T00:00:00Z
TICKS_PER_S = 100_000  # the timestamp counts 10 µs ticks
NEW_STREAM_WINDOW_TICKS = 60 * TICKS_PER_S  # spec: a new stream may lag our clock ≤ 1 minute
KEY_LEN = 32
SIGNATURE_BLOCK_LEN = 13  # link id (1) + timestamp (6) + signature (6)


def signing_timestamp(wall_clock: Callable[[], float] = time.time) -> int:
    """The signing clock now: 10 µs ticks since the signing epoch."""
    return int((wall_clock() - SIGNING_EPOCH_UNIX_S) * TICKS_PER_S)


class ClockedSigning:
    """One endpoint's signing state, shared by all its pymavlink MAVLink objects.

    Stands in for pymavlink's `MAVLinkSigning` (same attribute names, which the generated
    `MAVLink.decode` and `MAVLink_message.sign_packet` read), plus the spec's receive rules in
    `check_signature`. Counters: `forged` (bad signature), `replayed` (timestamp not newer
    than its stream's), `stale` (a new stream more than a minute behind our clock).
    """

    def __init__(
        self,
        key: bytes,
        link_id: int = 0,
        sign_outgoing: bool = True,
        wall_clock: Callable[[], float] = time.time,
    ):
        if len(key) != KEY_LEN:
            raise ValueError(f"MAVLink signing key must be {KEY_LEN} bytes, got {len(key)}")
        if not 0 <= link_id <= 255:
            raise ValueError(f"MAVLink signing link id must be 0..255, got {link_id}")
        self.secret_key = key
        self.link_id = link_id
        self.sign_outgoing = sign_outgoing
        self.allow_unsigned_callback: Callable[[Any, int], bool] | None = None
        self.stream_timestamps: dict[tuple[int, int, int], int] = {}
        self.sig_count = self.badsig_count = self.goodsig_count = 0
        self.unsigned_count = self.reject_count = 0
        self.forged = self.replayed = self.stale = 0
        self._wall_clock = wall_clock
        self._last = 0

    @property
    def timestamp(self) -> int:
        """Our timestamp: never behind the clock, never repeated (sign_packet adds 1)."""
        return max(self._last, signing_timestamp(self._wall_clock))

    @timestamp.setter
    def timestamp(self, value: int) -> None:
        self._last = int(value)

    def check_signature(self, msgbuf: bytearray, src_system: int, src_component: int) -> bool:
        """Accept a signed frame: signature first, then its stream's timestamp (spec order)."""
        block = bytes(msgbuf[-SIGNATURE_BLOCK_LEN:])
        link_id, stamp, signature = block[0], int.from_bytes(block[1:7], "little"), block[7:]
        digest = hashlib.sha256(self.secret_key + bytes(msgbuf[:-6])).digest()[:6]
        if not hmac.compare_digest(digest, signature):
            self.forged += 1
            return False
        stream = (link_id, src_system, src_component)
        last = self.stream_timestamps.get(stream)
        if last is not None and stamp <= last:
            self.replayed += 1
            return False
        if last is None and stamp + NEW_STREAM_WINDOW_TICKS < self.timestamp:
            self.stale += 1
            return False
        self.stream_timestamps[stream] = stamp
        self._last = max(self._last, stamp)  # spec: follow the newest accepted timestamp
        return True

    def install(self, mav: Any) -> None:
        """Make pymavlink MAVLink object `mav` sign with, and verify against, this state."""
        mav.signing = self
        mav.check_signature = self.check_signature  # the instance attribute shadows the method


def configure_signing(
    mav: Any,
    key: bytes,
    link_id: int = 0,
    sign_outgoing: bool = True,
    wall_clock: Callable[[], float] = time.time,
) -> ClockedSigning:
    """Sign outgoing frames with `key` and accept only frames signed with it; the state."""
    signing = ClockedSigning(key, link_id, sign_outgoing, wall_clock)
    signing.install(mav)
    return signing


def read_signing_key(path: str | Path) -> bytes:
    """The 32-byte secret key in `path`; ValueError says what the file should hold."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise FileNotFoundError(f"MAVLink signing key file not found: {path}") from None
    if len(raw) == KEY_LEN:
        key = raw
    else:
        text = raw.strip()
        try:
            key = bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            key = b""
        if len(key) != KEY_LEN:
            raise ValueError(
                f"MAVLink signing key file {path} holds {len(raw)} bytes; expected {KEY_LEN} raw "
                f"bytes or {2 * KEY_LEN} hex characters"
            )
    if os.name == "posix" and path.stat().st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        import warnings

        warnings.warn(f"MAVLink signing key {path} is readable by group/others; chmod 600 it", stacklevel=2)
    return key
