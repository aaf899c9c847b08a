"""Real MAVSDK 4.x (mavsdk.asyncio, native core) against the mock flight controller.

Checks: MAVSDK discovers the mock as a PX4 autopilot (it requests AUTOPILOT_VERSION and
HOME_POSITION on connect), reads attitude, its mocap plugin's VISION_POSITION_ESTIMATE
reaches the sink, and its MavlinkDirect plugin, loaded with the project XML, exchanges
every project message with pymavlink in both directions — a frame whose CRC extra differed
would be dropped by the receiver, so agreement is what makes these exchanges succeed.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math

import numpy as np
import pytest
from _mavlink_harness import run

pytest.importorskip("mavsdk.asyncio", reason="MAVSDK 4.x (pip install 'rotorloc[mavsdk]') not installed")

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync  # noqa: E402
from mavsdk.asyncio.plugins.mocap import MocapAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402
from mavsdk.plugins.mavlink_direct import MavlinkMessage  # noqa: E402
from mavsdk.plugins.mocap import AngleBody, Covariance, PositionBody, VisionPositionEstimate  # noqa: E402
from rotorloc.sim.mavlink_dialect import DIALECT_XML  # noqa: E402
from rotorloc.sim.mavlink_dialect.plan_wire import plan_checksum  # noqa: E402
from rotorloc.sim.mock_fc.server import MockFcConfig, MockFlightController  # noqa: E402
from rotorloc.sim.presets import slow_sine  # noqa: E402


async def _next(gen, timeout_s: float = 3.0):  # noqa: ANN001, ANN202
    return await asyncio.wait_for(gen.__anext__(), timeout_s)


class _Collected:
    """Subscribe now (MAVSDK's async generators subscribe at their first step) and queue."""

    def __init__(self, gen) -> None:  # noqa: ANN001
        self.gen, self.queue = gen, asyncio.Queue()
        self.task = asyncio.create_task(self._pump())

    async def _pump(self) -> None:
        async for item in self.gen:
            self.queue.put_nowait(item)

    async def get(self, timeout_s: float = 3.0):  # noqa: ANN201
        return await asyncio.wait_for(self.queue.get(), timeout_s)

    async def close(self) -> None:
        self.task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await self.task


def test_mavsdk_connects_reads_attitude_sends_vision_and_speaks_the_dialect() -> None:
    async def scenario() -> None:
        async with MockFlightController(MockFcConfig()) as fc:
            cfg = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
            async with Mavsdk(cfg) as mavsdk:
                await mavsdk.add_any_connection(f"udpout://127.0.0.1:{fc.port}")
                system = await mavsdk.first_autopilot(timeout_s=5.0)
                assert system is not None, "MAVSDK did not discover the mock autopilot"
                d = fc.d

                telemetry = TelemetryAsync(system)
                gen = telemetry.subscribe_attitude_euler()
                att = await _next(gen)
                await gen.aclose()
                # Truth at the message's own FC time (time_boot_ms): a loaded host may deliver
                # it late, which is no error of the mock's.
                truth = fc.flight.pose(fc.clock.world_time_of_fc(att.timestamp_us * 1e-6))
                assert abs(math.remainder(math.radians(att.yaw_deg) - truth.yaw_ned_rad, 2 * math.pi)) < 0.01
                assert abs(att.roll_deg) < 1e-6 and abs(att.pitch_deg) < 1e-6
                wanted = {d.MAVLINK_MSG_ID_AUTOPILOT_VERSION, d.MAVLINK_MSG_ID_HOME_POSITION}
                for _ in range(30):  # MAVSDK asks for both (home: once telemetry is used), retries until answered
                    if wanted <= set(fc.stats.requested_messages):
                        break
                    await asyncio.sleep(0.1)
                assert wanted <= set(fc.stats.requested_messages), fc.stats.requested_messages

                mocap = MocapAsync(system)
                sent = []
                for _ in range(20):
                    n, e, dn = fc.flight.pose(fc.clock.now()).ned_m
                    sent.append((n + 0.02, e))
                    await mocap.set_vision_position_estimate(
                        VisionPositionEstimate(
                            0,
                            PositionBody(n + 0.02, e, dn),
                            AngleBody(0.0, 0.0, truth.yaw_ned_rad),
                            Covariance([math.nan]),
                            0,
                        )
                    )
                    await asyncio.sleep(0.02)
                await asyncio.sleep(0.2)
                s = fc.sink.summary()
                assert s["count"] == 20 and s["rms_error_xy_m"] == pytest.approx(0.02, abs=1e-3)

                direct = MavlinkDirectAsync(system)
                await direct.load_custom_xml(DIALECT_XML.read_text())
                # FC (pymavlink) → MAVSDK: telemetry in the project dialect.
                gen = direct.subscribe_message("ROTORLOC_ROTOR_PHASE")
                phase = json.loads((await _next(gen)).fields_json)
                await gen.aclose()
                assert phase["valid"] == 15 and len(phase["angle"]) == 4
                assert all(abs(w - 147.4) < 5.0 for w in phase["angular_velocity"])
                # MAVSDK → FC and back: upload, activate and stop a plan by hand-built JSON.
                plan = slow_sine()
                acks = _Collected(direct.subscribe_message("ROTORLOC_PHASE_PLAN_ACK"))
                await asyncio.sleep(0.1)  # let the subscription start
                results = []
                for r in range(4):
                    beta = list(plan.beta[r]) + [0.0] * 6
                    fields = dict(
                        target_system=1,
                        target_component=1,
                        plan_id=21,
                        rotor_index=r,
                        n_rotors=4,
                        n_harmonics=10,
                        period_s=plan.period_s,
                        beta=beta,
                        offset_rad=0.0,
                    )
                    await direct.send_message(
                        MavlinkMessage("ROTORLOC_PHASE_PLAN_ROTOR", 0, 0, 1, 1, json.dumps(fields))
                    )
                    results.append(json.loads((await acks.get()).fields_json))
                assert [a["result"] for a in results] == [1, 1, 1, 0]  # IN_PROGRESS ×3, ACCEPTED
                crc = plan_checksum(plan.beta, np.zeros(4), plan.period_s)
                await direct.send_message(
                    MavlinkMessage(
                        "ROTORLOC_PHASE_PLAN_ACTIVATE",
                        0,
                        0,
                        1,
                        1,
                        json.dumps(
                            dict(
                                target_system=1,
                                target_component=1,
                                plan_id=21,
                                checksum=crc,
                                start_time_usec=0,
                            )
                        ),
                    )
                )
                ack = json.loads((await acks.get()).fields_json)
                assert (ack["stage"], ack["result"], ack["plan_id"]) == (1, 0, 21), ack
                assert fc.contract.active_plan_id == 21
                await direct.send_message(
                    MavlinkMessage(
                        "ROTORLOC_PHASE_PLAN_STOP",
                        0,
                        0,
                        1,
                        1,
                        json.dumps(dict(target_system=1, target_component=1, plan_id=21)),
                    )
                )
                ack = json.loads((await acks.get()).fields_json)
                assert (ack["stage"], ack["result"]) == (2, 0)
                await acks.close()
                # Upstream ESC_STATUS: MAVSDK's built-in definition parses the mock's frames.
                gen = direct.subscribe_message("ESC_STATUS")
                esc = json.loads((await _next(gen)).fields_json)
                await gen.aclose()
                assert all(1300 < rpm < 1520 for rpm in esc["rpm"])
                assert fc.stats.bad_frames == 0

    run(scenario(), 40)
