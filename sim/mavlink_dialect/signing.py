"""MAVLink 2 signing set-up on a pymavlink MAVLink object (MAVLink message signing).

The signing timestamp counts 10 µs units since 2015-01-01 00:00:00 UTC; a receiver rejects
frames whose timestamp goes backwards per (link id, system, component), so it starts from
the wall clock. The key file holds the 32 raw key bytes or 64 hexadecimal characters
(whitespace around them ignored); it should be readable by its owner only.
"""

from __future__ import annotations

import os
import stat
import time
from pathlib import Path
from typing import Any

SIGNING_EPOCH_UNIX_S = 1420070400  # 2015-01-01T00:00:00Z


def signing_timestamp() -> int:
    return int((time.time() - SIGNING_EPOCH_UNIX_S) * 1e5)


def configure_signing(mav: Any, key: bytes, link_id: int = 0, sign_outgoing: bool = True) -> None:
    """Sign outgoing frames with `key` and accept only frames signed with it."""
    if len(key) != KEY_LEN:
        raise ValueError(f"MAVLink signing key must be 32 bytes, got {len(key)}")
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = sign_outgoing
    mav.signing.link_id = link_id
    mav.signing.timestamp = signing_timestamp()
    mav.signing.allow_unsigned_callback = None


KEY_LEN = 32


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

        warnings.warn(
            f"MAVLink signing key {path} is readable by group/others; chmod 600 it", stacklevel=2
        )
    return key
