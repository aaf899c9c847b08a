"""The flight-controller side's safety holes, each against the mock flight controller in process on a stepped
world clock (deterministic: no sockets, no sleeping). Each test failed on the mock that ran
its own Python plan logic, and passes with the firmware core (firmware/) inside it."""

from __future__ import annotations

import math
import time

import numpy as np
from rotorloc.sim.governor import govern
from rotorloc.sim.limits import PhysicalLimits
from rotorloc.sim.mavlink_dialect.params_wire import MAV_PARAM_TYPE_INT32 as I32
from rotorloc.sim.mavlink_dialect.params_wire import MAV_PARAM_TYPE_REAL32 as F32
from rotorloc.sim.mavlink_dialect.params_wire import encode_param_value
from rotorloc.sim.mavlink_dialect.plan_wire import plan_checksum, plan_rotor_messages
from rotorloc.sim.mock_fc.clock import WorldClock
from rotorloc.sim.mock_fc.server import MockFcConfig, MockFlightController
from rotorloc.sim.phase_plan import PhasePlan
from rotorloc.sim.presets import slow_sine

OWNER = (1, 191)  # the companion (MAV_COMP_ID_ONBOARD_COMPUTER)
ADDR = ("127.0.0.1", 9)
DT = 1e-3  # the mock's control loop


def _fc() -> MockFlightController:
    return MockFlightController(MockFcConfig(), clock=WorldClock(real_time=False))


def _fly(fc: MockFlightController, plan: PhasePlan, plan_id: int = 5) -> None:
    for msg in plan_rotor_messages(fc.mav, plan.beta, plan.offset_rad, plan.period_s, plan_id, 1, 1):
        fc._on_plan_rotor(msg, ADDR, OWNER)
    crc = plan_checksum(plan.beta, plan.offset_rad, plan.period_s)
    fc._on_plan_activate(fc.mav.rotorloc_phase_plan_activate_encode(1, 1, plan_id, crc, 0), ADDR, OWNER)


def _heartbeat(fc: MockFlightController) -> None:
    msg = fc.mav.heartbeat_encode(18, 8, 0, 0, 0)
    msg._header.srcSystem, msg._header.srcComponent = OWNER  # as the owner sent it
    fc._handle(msg, ADDR)


def _commanded_speed(fc: MockFlightController, t: float) -> np.ndarray:
    """What the motors are asked for at world time t: base rate + commanded deviation."""
    return fc._base_rate(t) + fc.contract.command.at(np.array([t]))[1][:, 0]


def _step(fc: MockFlightController, seconds: float, heartbeats: bool = True) -> list[np.ndarray]:
    speeds = []
    for i in range(int(round(seconds / DT))):
        t = fc.clock.advance(DT)
        fc.rotors.advance_to(t)
        speeds.append(_commanded_speed(fc, t))
        fc.contract.tick(t)
        if heartbeats and i % 1000 == 0:
            _heartbeat(fc)
    return speeds


def test_no_control_loop_step_exceeds_the_acceleration_limit_at_start_switch_or_stop() -> None:
    # At every start, switch and stop the commanded speed jumped 2.5–2.9 rad/s in
    # one 1 ms step (the hover rate switched between Ω and Ω_c): ≈ 2,890 rad/s² against 2,094.
    limits = PhysicalLimits()
    deep, _ = govern(PhasePlan(slow_sine().beta * 20.0))  # at the 2 % thrust-correction limit
    fc = _fc()
    speeds = _step(fc, 0.1)
    _fly(fc, deep, plan_id=5)
    speeds += _step(fc, 1.5)
    _fly(fc, slow_sine(), plan_id=6)  # switch
    speeds += _step(fc, 1.5)
    _fly(fc, deep, plan_id=7)
    speeds += _step(fc, 1.0)
    stop = fc.mav.rotorloc_phase_plan_stop_encode(1, 1, 0)
    fc._on_plan_stop(stop, ADDR, OWNER)
    speeds += _step(fc, 0.5)
    speed = np.array(speeds)  # (steps, R)
    accel = np.abs(np.diff(speed, axis=0)) / DT
    assert np.max(accel) <= limits.max_accel_rad_s2 * (1 + 1e-5), np.max(accel)
    assert np.max(np.abs(speed - limits.shaft_rate_rad_s)) > 35.0  # the plans were flown
    np.testing.assert_allclose(speed[-1], limits.shaft_rate_rad_s, atol=1e-9)  # nominal again
    low, high = limits.rate_range_rad_s
    assert np.all((speed >= low) & (speed <= high))


def test_only_the_owners_heartbeat_keeps_a_plan_alive() -> None:
    # Any frame from the owner fed the watchdog, so position messages alone kept a
    # plan alive indefinitely.
    fc = _fc()
    _fly(fc, slow_sine())
    tmo = float(fc.params.value("RLC_WDOG_TMO"))
    for _ in range(int(2 * tmo / 0.05)):
        t = fc.clock.advance(0.05)
        msg = fc.mav.vision_position_estimate_encode(int(t * 1e6), 1.0, 2.0, -1.0, 0, 0, 0)
        msg._header.srcSystem, msg._header.srcComponent = OWNER
        fc._handle(msg, ADDR)
        fc.rotors.advance_to(t)
        fc.contract.tick(t)
    assert fc.contract.active_plan_id == 0 and fc.contract.watchdog_trips == 1
    # ... while HEARTBEATs alone do.
    _fly(fc, slow_sine(), plan_id=8)
    _step(fc, 3 * tmo, heartbeats=True)
    assert fc.contract.active_plan_id == 8 and fc.contract.watchdog_trips == 1


def _param_set(fc: MockFlightController, name: str, value: float, param_type: int) -> float:
    msg = fc.mav.param_set_encode(1, 1, name.encode(), encode_param_value(value, param_type), param_type)
    fc.param_protocol.on_set(msg, ADDR, OWNER)
    return fc.params.value(name)


def test_parameters_refuse_nan_and_weakening_while_a_plan_runs() -> None:
    # PARAM_SET RLC_WDOG_TMO = NaN from any peer disabled the watchdog.
    fc = _fc()
    assert _param_set(fc, "RLC_WDOG_TMO", math.nan, F32) == 3.0
    assert _param_set(fc, "RLC_ACC_MAX", math.inf, F32) == 4000.0
    assert _param_set(fc, "RLC_WDOG_TMO", 2.0, F32) == 2.0  # a valid value is taken
    _fly(fc, slow_sine())
    assert _param_set(fc, "RLC_WDOG_TMO", 5.0, F32) == 2.0  # weaker: refused while flying
    assert _param_set(fc, "RLC_RPM_MIN", 100.0, F32) == 700.0
    assert _param_set(fc, "RLC_RPM_MAX", 2300.0, F32) == 2300.0  # tighter: fine
    assert fc.contract.active_plan_id == 5
    # A tightened limit the running plan breaks stops it (slow sine peaks at 1469 rpm).
    assert _param_set(fc, "RLC_RPM_MAX", 1450.0, F32) == 1450.0
    assert fc.contract.active_plan_id == 0
    ack = fc.contract.tick(fc.clock.now())
    assert ack is not None and (ack.stage, ack.reason) == ("FINISHED", "MOTOR_RPM_HIGH")


def test_rlc_en_zero_stops_a_running_plan() -> None:
    fc = _fc()
    _fly(fc, slow_sine())
    _step(fc, 0.5)
    assert fc.contract.state(fc.clock.now()) == "ACTIVE"
    assert _param_set(fc, "RLC_EN", 0, I32) == 0
    assert fc.contract.active_plan_id == 0
    ack = fc.contract.tick(fc.clock.now())
    assert ack is not None and (ack.stage, ack.reason) == ("FINISHED", "DISABLED")
    speeds = np.array(_step(fc, 0.3))
    np.testing.assert_allclose(speeds[-1], PhysicalLimits().shaft_rate_rad_s, atol=1e-9)


def test_the_fc_side_plan_check_costs_well_under_a_control_budget() -> None:
    # The check cost ≈ 179 ms per activation inside the mock's event loop. The
    # core's check is O(R·K²) with no grid: 16 harmonics cost microseconds (measured in
    # benchmarks/bench_firmware_core.py); 5 ms here leaves room for a loaded CI machine.
    rng = np.random.default_rng(3)
    beta = rng.normal(0.0, 0.05, (4, 16))
    fc = _fc()
    costs = []
    for plan_id in range(1, 8):
        plan = PhasePlan(beta * plan_id, period_s=0.5)
        msgs = plan_rotor_messages(fc.mav, plan.beta, plan.offset_rad, plan.period_s, plan_id, 1, 1)
        for msg in msgs:
            fc._on_plan_rotor(msg, ADDR, OWNER)
        crc = plan_checksum(plan.beta, plan.offset_rad, plan.period_s)
        activate = fc.mav.rotorloc_phase_plan_activate_encode(1, 1, plan_id, crc, 0)
        fc.rotors.advance_to(fc.clock.now())  # the shaft simulation is not the check
        start = time.perf_counter()
        fc._on_plan_activate(activate, ADDR, OWNER)
        costs.append(time.perf_counter() - start)
        fc.clock.advance(0.01)
    assert fc.contract.active_plan_id == 7
    assert sorted(costs)[len(costs) // 2] < 5e-3, costs
