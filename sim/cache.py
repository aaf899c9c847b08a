"""The per-user cache directory for what rotorloc builds at run time (never committed, never in site-packages).

`$ROTORLOC_CACHE_DIR`, else systemd's `$CACHE_DIRECTORY` of a unit with `CacheDirectory=`, else
`$XDG_CACHE_HOME/rotorloc`, else `~/.cache/rotorloc`. Users: the generated MAVLink dialect
(`sim.mavlink_dialect.build`) and the 3-D radiation tables (`sim.radiation_table3d`), each under a
folder of its own, keyed by a hash of their inputs.
"""

from __future__ import annotations

import os
from pathlib import Path


def cache_root() -> Path:
    """Per-user cache directory."""
    if env := os.environ.get("ROTORLOC_CACHE_DIR"):
        return Path(env)
    if env := os.environ.get("CACHE_DIRECTORY"):  # systemd.exec(5): colon-separated, ours first
        return Path(env.split(":")[0])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "rotorloc"
