"""Connection URLs (MAVSDK style) → pymavlink device strings.

Accepted: `udpin://HOST:PORT` (listen), `udpout://HOST:PORT` (send first; the flight
controller answers to our address), `serial:///dev/ttyX:BAUD` or `serial:///dev/ttyX`
(baud from the config). pymavlink's own forms (`udpin:HOST:PORT`, `udpout:…`, `/dev/tty…`)
pass through unchanged.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

_FORMS = "udpin://HOST:PORT, udpout://HOST:PORT, serial:///dev/ttyX[:BAUD]"


@dataclass(frozen=True)
class LinkUrl:
    kind: str  # "udpin" | "udpout" | "serial"
    device: str  # what pymavlink.mavutil.mavlink_connection takes
    baud: int | None = None


def parse_url(url: str) -> LinkUrl:
    """Parse a link URL; ValueError names the accepted forms."""
    m = re.fullmatch(r"(udpin|udpout|udp)(?:://|:)([^:/]*):(\d+)", url)
    if m:
        kind, host, port = m.groups()
        if kind == "udp":
            raise ValueError(f"link URL {url!r}: 'udp' is ambiguous (deprecated); use udpin:// or udpout://")
        if not host:
            raise ValueError(f"link URL {url!r} needs a host, e.g. {kind}://127.0.0.1:{port}")
        if not 0 <= int(port) <= 65535:
            raise ValueError(f"link URL {url!r}: port {port} is not in 0..65535")
        return LinkUrl(kind, f"{kind}:{host}:{port}")
    m = re.fullmatch(r"(?:serial://)?(/[^:]+)(?::(\d+))?", url)
    if m:
        path, baud = m.groups()
        return LinkUrl("serial", path, int(baud) if baud else None)
    raise ValueError(f"cannot parse link URL {url!r}; expected one of {_FORMS}")
