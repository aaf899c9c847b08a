"""MAVLink 2 message signing key from a file (MAVLink signing: 32-byte secret key).

The file holds either the 32 raw key bytes or 64 hexadecimal characters (whitespace
around them ignored). It should be readable by the companion's user only.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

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
