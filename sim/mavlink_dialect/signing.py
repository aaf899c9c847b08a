"""MAVLink 2 signing set-up on a pymavlink MAVLink object (MAVLink message signing).

The signing timestamp counts 10 µs units since 2015-01-01 00:00:00 UTC; a receiver rejects
frames whose timestamp goes backwards per (link id, system, component), so it starts from
the wall clock.
"""

from __future__ import annotations

import time
from typing import Any

SIGNING_EPOCH_UNIX_S = 1420070400  # 2015-01-01T00:00:00Z


def signing_timestamp() -> int:
    return int((time.time() - SIGNING_EPOCH_UNIX_S) * 1e5)


def configure_signing(mav: Any, key: bytes, link_id: int = 0, sign_outgoing: bool = True) -> None:
    """Sign outgoing frames with `key` and accept only frames signed with it."""
    if len(key) != 32:
        raise ValueError(f"MAVLink signing key must be 32 bytes, got {len(key)}")
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = sign_outgoing
    mav.signing.link_id = link_id
    mav.signing.timestamp = signing_timestamp()
    mav.signing.allow_unsigned_callback = None
