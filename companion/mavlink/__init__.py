"""The companion's MAVLink link to the flight controller (pymavlink, project dialect).

- `link.FlightControllerLink(LinkConfig(url, ...))`: asyncio link over UDP or serial; HEARTBEAT
  as MAV_TYPE_ONBOARD_CONTROLLER, TIMESYNC clock mapping (`.clock_map`), reconnection,
  FC system/component filtering, MAVLink 2 signing, send-rate limiting; `.send`,
  `.send_wait`, `.subscribe`, `.recv`, `.wait_connected`, `.stats`.
- `timesync.ClockMapper`: FC clock ↔ local clock, offset and drift with their σ.
- `fc_timesync`: PX4's side of TIMESYNC (it converts our vision `usec` itself): the boosted
  TIMESYNC stream until PX4 can converge, and the round-trip check against PX4's 10 ms gate.
- `plan_client.PlanClient(link)`: upload / activate / stop a PhasePlan (ROTORLOC_PHASE_PLAN_*).
- `params.ParamClient(link)`, `params.read_params_file`: PX4 parameters, QGC `.params` files.
- `urls.parse_url`, `rate_limit.TokenBucket`, `subscription.Subscription`: the small parts.

The dialect itself and the wire helpers both ends share live in `sim/mavlink_dialect`.
"""
