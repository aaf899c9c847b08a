"""The 3-D search's height prior, from the barometer alone, and the gate on published heights.

Why not the flight controller's height (LOCAL_POSITION_NED): with EKF2 on vision height
(firmware_params/ekf2_vision_height.params, `EKF2_HGT_REF` 3) the first vision height EKF2 fuses
resets its height to it and makes vision the reference, the barometer only bias-estimated
against it (PX4 `ev_height_control.cpp`). EKF2's height is then this companion's own z fed
back. In a 3-D room the likelihood has a near-twin basin along z, where floor and ceiling swap
roles (models.physics.ml_estimator, `prior_height_std_m`). A prior taken from our own output
cannot pull a search out of the twin once a window in it has been published: every later
search is pulled back to it.

PX4's ALTITUDE (141) carries `altitude_monotonic` = `vehicle_air_data.baro_alt_meter`, the
barometer's own altitude, which no fusion touches (streams/ALTITUDE.hpp; 10 Hz on an Onboard
link, mavlink_main.cpp). The prior is that altitude plus an offset (height above the floor −
barometric altitude):

- learnt from LOCAL_POSITION_NED while this companion has published no height (EKF2's height is
  then the barometer's, or a previous run's vision height);
- then followed slowly (time constant `follow_s`) towards accepted estimates that agree with it
  within `gate_m`, so that the barometer's drift (dm over minutes indoors) does not build up;
- its σ, which the search's basin choice uses (`MaximumLikelihoodLocalizer.fit(height_prior_std_m=)`),
  starts at `sigma_m` (a barometer's offset indoors: a few dm) and falls towards `learnt_sigma_m` as
  the offset follows the estimates, growing again with the barometer's walk while none is accepted.
  With 0.1 m and a 0.05 m bias the 3-D ML is 0.82 × the bound at 20 dB, with 0.3 m and a 0.2 m
  bias 1.68 × (benchmarks/RESULTS.md, "128 windows, and the height prior's σ");
- an estimate farther than `gate_m` from it (the twin basin is ≈ 2·|z − midpoint| away) neither
  moves it nor is published; the localizer drops its track and searches around the barometer.

Without an ALTITUDE stream the prior is LOCAL_POSITION_NED's height, which feeds back as above
when EKF2 is on vision height (logged once).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

log = logging.getLogger("rotorloc.height_prior")


@dataclass
class HeightPrior:
    gate_m: float = 0.5  # an estimate's z this far from the prior is not published (0: no gate)
    follow_s: float = 30.0  # time constant of the offset's following of accepted estimates
    sigma_m: float = 0.3  # the prior's σ before its offset has followed any estimate
    learnt_sigma_m: float = 0.1  # … and after it has followed them for ≫ follow_s
    walk_m_per_sqrt_s: float = 0.01  # the barometer's drift while no estimate is accepted
    offset_m: float | None = None  # height above the floor − the barometer's altitude
    published: bool = False  # a height of ours has reached the flight controller
    followed_s: float = 0.0  # FC time over which the offset has followed accepted estimates
    _last_follow_s: float | None = None
    _warned: bool = False

    def prior_m(self, baro_altitude_m: float | None, local_height_m: float | None) -> float | None:
        """The prior height (m above the floor), or None when the FC gives none."""
        baro = baro_altitude_m if baro_altitude_m is not None and math.isfinite(baro_altitude_m) else None
        local = local_height_m if local_height_m is not None and math.isfinite(local_height_m) else None
        if baro is None:
            if local is not None and not self._warned:
                self._warned = True
                log.warning(
                    "no ALTITUDE from the flight controller: the height prior is LOCAL_POSITION_NED's, "
                    "which is this companion's own z when EKF2 fuses vision height"
                )
            return local
        if self.offset_m is None or not self.published:
            if local is None:
                return None
            self.offset_m = local - baro
        return baro + self.offset_m

    def std_m(self, fc_s: float) -> float:
        """The prior's σ at FC time `fc_s` (m)."""
        s0, s1 = self.sigma_m**2, self.learnt_sigma_m**2
        var = s1 + (s0 - s1) * math.exp(-self.followed_s / self.follow_s)
        if self._last_follow_s is not None:
            var += self.walk_m_per_sqrt_s**2 * max(fc_s - self._last_follow_s, 0.0)
        return min(math.sqrt(var), self.sigma_m)

    def accept(self, z_m: float, prior_m: float | None, fc_s: float) -> bool:
        """Is an estimate at height `z_m` (FC time `fc_s`) consistent with the prior? If so the
        offset follows it a little (`follow_s`)."""
        if prior_m is None or self.gate_m <= 0:
            return True
        if abs(z_m - prior_m) > self.gate_m:
            return False
        if self.offset_m is not None and self._last_follow_s is not None:
            dt = max(fc_s - self._last_follow_s, 0.0)
            self.offset_m += (1 - math.exp(-dt / self.follow_s)) * (z_m - prior_m)
            self.followed_s += min(dt, self.follow_s)  # (a long gap: the walk, in std_m)
        self._last_follow_s = fc_s
        return True
