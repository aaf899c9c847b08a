"""A recording of a simulated flight, written in simulated time (no real-time loop).

The simulated world (sim.demo.world: the flight script's true pose, the mock flight
controller's rotor bank and phase-plan contract, the microphones from the forward model)
runs on a stepped `WorldClock`, and what the companion would have received is written as a
recording (companion.recording) with the truth: the mock's own telemetry frames at its
stream rates, the microphones in blocks stamped as a capture device would, TIMESYNC
exchanges, and a plan uploaded and activated through the mock's MAVLink handler with the
companion's own encoders — so `rotorloc localize` on it runs exactly what it runs on a
recording from flight, on a machine of any speed.

Host (companion) time is world time plus `host_offset_s`; the FC's clock is the world
clock's (boot offset, drift).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from rotorloc.companion.commander import load_plan
from rotorloc.companion.config import (
    AudioConfig,
    CompanionConfig,
    LocalizerConfig,
    ModulationConfig,
    config_to_toml,
    validate,
)
from rotorloc.companion.mavlink.link import LinkConfig
from rotorloc.companion.recording import Recorder
from rotorloc.sim.config import load_scene
from rotorloc.sim.demo.world import WorldMicrophones
from rotorloc.sim.governor import govern
from rotorloc.sim.mavlink_dialect.plan_wire import plan_checksum, plan_rotor_messages
from rotorloc.sim.mock_fc.clock import WorldClock
from rotorloc.sim.mock_fc.server import MockFcConfig, MockFlightController

COMPANION_ADDR = ("simulated-companion", 0)


@dataclass
class SimulatedFlight:
    flight_script: str = "hover:600"  # sim.mock_fc.flight
    duration_s: float = 6.0
    plan: str = "preset:slow_sine"
    plan_start_s: float = 1.0  # world time the plan is activated (it starts on the next shaft-index mark)
    scene: str = "reference"
    audio_rate_hz: float = 48000.0
    block_frames: int = 4096
    noise_std: float = 0.05  # per audio sample (the demo's ≈ 20 dB)
    host_offset_s: float = 1000.0  # companion clock − world clock
    link_latency_s: float = 0.002  # FC frame → companion arrival
    timesync_rate_hz: float = 2.0
    truth_rate_hz: float = 50.0
    step_s: float = 1e-3  # the mock's control loop
    seed: int = 0
    # the airframe as built (sim.demo.world.WorldConfig): microphone m's complex gain (M,) and
    # rotor r's encoder offset (R,); None: as the model says (calibration_flight.field_airframe)
    mic_gains: tuple[complex, ...] | None = None
    encoder_offset_rad: tuple[float, ...] | None = None


def _handle(fc: MockFlightController, companion_mav: object, parser: object, msg: object) -> None:
    """Deliver one companion message to the mock FC as its UDP handler would get it."""
    fc._handle(parser.decode(bytearray(msg.pack(companion_mav))), COMPANION_ADDR)


def _index_mark_fc_s(fc: MockFlightController, omega: float, earliest_fc_s: float) -> float:
    """First FC time ≥ earliest at which rotor 0's nominal angle is 0 mod 2π (as the commander)."""
    s = fc.rotors.state()
    fc_now = fc.clock.fc_time_s(s.t)
    nu = float(np.remainder(s.angle_rad[0] - s.phase_rad[0], 2 * math.pi))
    revs = math.ceil((nu + omega * (earliest_fc_s - fc_now)) / (2 * math.pi))
    return fc_now + (2 * math.pi * revs - nu) / omega


def simulate_recording(path: str | Path, flight: SimulatedFlight | None = None) -> Path:
    """Write the recording of `flight` (default: `SimulatedFlight()`) to `path`; returns the path."""
    flight = flight or SimulatedFlight()
    scene = load_scene(flight.scene)
    clock = WorldClock(real_time=False)
    fc = MockFlightController(MockFcConfig(flight_script=flight.flight_script, seed=flight.seed), clock)
    mics = WorldMicrophones(
        scene, fc, flight.audio_rate_hz, flight.noise_std, flight.seed, flight.mic_gains, flight.encoder_offset_rad
    )
    cfg = validate(
        CompanionConfig(
            link=LinkConfig(url="udpout://127.0.0.1:14580"),
            audio=AudioConfig(rate_hz=flight.audio_rate_hz, block_frames=flight.block_frames),
            modulation=ModulationConfig(plan=flight.plan),
            localizer=LocalizerConfig(scene=flight.scene),
        )
    )
    plan, _ = govern(load_plan(flight.plan), fc.config.limits)
    cmav = fc.d.MAVLink(None, srcSystem=cfg.link.system_id, srcComponent=cfg.link.component_id)
    parser = fc.d.MAVLink(None)
    n_mics = mics.st.mics_body.shape[0]
    rec = Recorder(path, n_mics, flight.audio_rate_hz, config_to_toml(cfg), flight.scene)
    host = flight.host_offset_s
    due = {name: 0.0 for name, rate in fc.rates_hz.items() if rate > 0}
    next_sync = next_beat = 0.0
    next_truth = 0.0
    block_t0 = 0.0
    block_s = flight.block_frames / flight.audio_rate_hz
    plan_sent = False
    try:
        for _ in range(int(round(flight.duration_s / flight.step_s))):
            t = clock.advance(flight.step_s)
            fc.rotors.advance_to(t)
            fc.contract.tick(t)
            if t >= next_beat:  # the companion's HEARTBEAT: the contract's owner liveness
                _handle(fc, cmav, parser, cmav.heartbeat_encode(18, 8, 0, 0, 4))  # ONBOARD_CONTROLLER, INVALID
                next_beat += 1.0
            for name in due:
                if t >= due[name]:
                    frame = fc.build_message(name).pack(fc.mav)
                    rec.add_mavlink(frame, host + t + flight.link_latency_s)
                    due[name] += 1.0 / fc.rates_hz[name]
            if t >= next_sync:
                half = 0.5 * flight.link_latency_s
                rec.add_timesync(host + t - half, clock.fc_time_s(t), host + t + half)
                next_sync += 1.0 / flight.timesync_rate_hz
            if not plan_sent and t >= flight.plan_start_s:
                ts, tc = fc.config.system_id, fc.config.component_id
                for m in plan_rotor_messages(cmav, plan.beta, plan.offset_rad, plan.period_s, 1, ts, tc):
                    _handle(fc, cmav, parser, m)
                omega = fc.config.limits.shaft_rate_rad_s
                start_fc = _index_mark_fc_s(fc, omega, clock.fc_time_s(t) + cfg.modulation.start_lead_s)
                crc = plan_checksum(plan.beta, plan.offset_rad, plan.period_s)
                start_us = int(round(start_fc * 1e6))
                _handle(fc, cmav, parser, cmav.rotorloc_phase_plan_activate_encode(ts, tc, 1, crc, start_us))
                rec.add_plan(json.dumps(plan.to_dict()), start_us * 1e-6, 1)
                plan_sent = True
            if t >= block_t0 + block_s:
                block = mics.render(block_t0, flight.block_frames).T  # (n, M)
                rec.add_audio(block, host + block_t0, host + t, False, False)
                block_t0 += block_s
            if t >= next_truth:
                p = fc.flight.pose(t)
                rec.add_truth(clock.fc_time_s(t), np.array([p.x_m, p.y_m, p.z_m, p.azimuth_rad]))
                next_truth += 1.0 / flight.truth_rate_hz
    finally:
        rec.close()
    if rec.error:
        raise OSError(f"simulated recording {path}: {rec.error}")
    return Path(path)
