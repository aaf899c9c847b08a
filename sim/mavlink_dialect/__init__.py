"""The project MAVLink dialect (rotorloc.xml) and the wire-level helpers both ends share.

Lives under `sim/` because the mock flight controller (sim/mock_fc) and the companion link
(companion/mavlink) both speak it, and `sim/` imports neither of the others (STYLE.md).
"""

from rotorloc.sim.mavlink_dialect.build import DIALECT_XML, DialectError, load_dialect

__all__ = ["DIALECT_XML", "DialectError", "load_dialect"]
