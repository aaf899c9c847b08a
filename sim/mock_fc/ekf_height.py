"""EKF2's height as LOCAL_POSITION_NED reports it, and the barometer's own (ALTITUDE).

PX4 (src/modules/ekf2/EKF/aid_sources/external_vision/ev_height_control.cpp, height_control.cpp):
with `EKF2_HGT_REF` 3 (vision) and bit 1 of `EKF2_EV_CTRL` set, the first vision height EKF2
fuses resets its height to the sample and makes vision the height reference; the barometer is
then fused only through its bias estimator, so EKF2's height follows the companion's z. When
the vision heights stop for `hgt_fusion_timeout_max` the reference falls back to the barometer
(`checkHeightSensorRefFallback`), with the height kept continuous by the bias learnt meanwhile.
Otherwise (the default, `EKF2_HGT_REF` 0) EKF2's height is the barometer's.

Modelled here: that switch, with EKF2's height equal to the latest fused vision height (EKF2's
own smoothing and its innovation gate are left out). ALTITUDE's `altitude_monotonic` is
`vehicle_air_data.baro_alt_meter` (streams/ALTITUDE.hpp), the barometer's own altitude, which
no fusion touches: the site's barometric altitude plus the true height plus the barometer's
error (mock_fc.baro). The companion's height prior reads that one (companion.height_prior).
"""

from __future__ import annotations

import math

from rotorloc.sim.mock_fc.baro import BaroHeight
from rotorloc.sim.mock_fc.params import ParamTable

HGT_REF_VISION = 3  # EKF2_HGT_REF: 0 baro, 1 GNSS, 2 range, 3 vision
EV_CTRL_VPOS = 2  # EKF2_EV_CTRL bit 1: vertical position
EV_HEIGHT_TIMEOUT_S = 5.0  # EKF2's hgt_fusion_timeout_max
SITE_BARO_ALTITUDE_M = 480.0  # the room's floor in the barometer's standard atmosphere


class EkfHeight:
    """Heights (m, up from the room's floor) for world time t, in the order they are queried."""

    def __init__(self, baro: BaroHeight, params: ParamTable) -> None:
        self.baro = baro
        self.params = params
        self._vision: tuple[float, float] | None = None  # (world time, height) last fused
        self._bias_m = 0.0  # EKF2's height − the barometer's, learnt while vision was the reference

    def _vision_reference(self) -> bool:
        p = self.params
        return int(p.value("EKF2_HGT_REF")) == HGT_REF_VISION and bool(int(p.value("EKF2_EV_CTRL")) & EV_CTRL_VPOS)

    def on_vision(self, height_m: float, t: float) -> None:
        """A vision sample EKF2 fuses (NED down = −height), arrived at world time t."""
        if math.isfinite(height_m) and self._vision_reference():
            self._vision = (t, height_m)

    def local_height_m(self, t: float, true_height_m: float) -> float:
        """LOCAL_POSITION_NED's height (−down)."""
        baro = true_height_m + self.baro.error_m(t)
        if self._vision is not None and self._vision_reference():
            t_v, h_v = self._vision
            if t - t_v <= EV_HEIGHT_TIMEOUT_S:
                self._bias_m = h_v - baro
                return h_v
        return baro + self._bias_m

    def baro_altitude_m(self, t: float, true_height_m: float) -> float:
        """ALTITUDE's `altitude_monotonic`: the barometer's altitude, no fusion in it."""
        return SITE_BARO_ALTITUDE_M + true_height_m + self.baro.error_m(t)
