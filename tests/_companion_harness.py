"""A mock flight controller and an in-process companion on 127.0.0.1 for fault tests."""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass

import numpy as np
import torch
from rotorloc.companion.capture import InProcessSource
from rotorloc.companion.config import AudioConfig, CompanionConfig, LocalizerConfig, ModulationConfig, SchedConfig
from rotorloc.companion.daemon import Companion
from rotorloc.companion.mavlink.link import LinkConfig
from rotorloc.models.harness import Estimate
from rotorloc.sim.mock_fc.server import MockFcConfig, MockFlightController

RATE = 8000.0
BLOCK = 512
TIMEOUT_S = 15.0  # generous: the 2-core machine is shared; each wait ends as soon as it holds


class FixedEstimator:
    """Test double for plumbing only: answers the room centre, ok (no localization claimed)."""

    name = "fixed"

    def __init__(self, fail: bool = False):
        self.fail = fail
        self.calls = 0

    def estimate(self, signals, phases, azimuth_rad):
        self.calls += 1
        if self.fail:
            raise RuntimeError("estimator exploded")
        b = signals.shape[0]
        return Estimate(torch.full((b, 2), 2.5), None, torch.ones(b, dtype=torch.bool))


class ToneDevice:
    """In-process microphones: tones, or NaN, or gone (raises), switchable at run time."""

    def __init__(self):
        self.mode = "ok"  # ok | nan | gone

    def render(self, host_s: float, n: int) -> np.ndarray:
        if self.mode == "gone":
            raise OSError("device unplugged")
        t = host_s + np.arange(n) / RATE
        x = 0.1 * np.sin(2 * np.pi * 141.0 * t)[:, None] * np.ones(8)
        return np.full_like(x, np.nan) if self.mode == "nan" else x


def companion_config(port: int) -> CompanionConfig:
    return CompanionConfig(
        # 2.5 s: the mock beats at 1 Hz, so 1 s declared the link lost at any late beat on a loaded machine.
        link=LinkConfig(url=f"udpout://127.0.0.1:{port}", link_timeout_s=2.5, reconnect_backoff_s=(0.1, 0.5)),
        audio=AudioConfig(
            source="inprocess", rate_hz=RATE, block_frames=BLOCK, stall_timeout_s=0.4, reopen_backoff_s=0.2
        ),
        modulation=ModulationConfig(retry_after_fault_s=0.3),
        localizer=LocalizerConfig(aggregate_min_windows=1),
        sched=SchedConfig(nice=0),  # the test machine is shared: no raised priority in tests
    )


def mock_fc(port: int = 0) -> MockFlightController:
    return MockFlightController(MockFcConfig(port=port, flight_script="hover:600"))


def record_times(fc: MockFlightController, handler: str) -> list[float]:
    """Times (monotonic) at which the mock's `handler` (e.g. `_on_plan_stop`) received a message."""
    times: list[float] = []
    orig = getattr(fc, handler)

    def on_message(msg, addr, sender):
        times.append(time.monotonic())
        orig(msg, addr, sender)

    setattr(fc, handler, on_message)
    return times


def record_stops(fc: MockFlightController) -> list[float]:
    """Times (monotonic) at which the mock received ROTORLOC_PHASE_PLAN_STOP."""
    return record_times(fc, "_on_plan_stop")


def record_traffic(fc: MockFlightController) -> list[tuple[str, float]]:
    """(message type, monotonic time) of everything the mock receives from the companion."""
    seen: list[tuple[str, float]] = []
    orig = fc._handle

    def handle(msg, addr):
        seen.append((msg.get_type(), time.monotonic()))
        orig(msg, addr)

    fc._handle = handle
    return seen


def plan_state(fc: MockFlightController) -> str:
    return fc.contract.state(fc.clock.now())


async def wait_until(pred: Callable[[], bool], timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        await asyncio.sleep(0.05)


def make_companion(fc: MockFlightController, device: ToneDevice, estimator: FixedEstimator | None = None) -> Companion:
    cfg = companion_config(fc.port)
    source = InProcessSource(device.render, RATE, BLOCK)
    return Companion(cfg, audio_source=source, estimator=estimator or FixedEstimator())


@dataclass
class Running:
    """A mock FC and a companion running against it (`running_companion`). A test that
    restarts the FC puts the new one in `fc`: that one is closed at the end."""

    fc: MockFlightController
    comp: Companion
    task: asyncio.Task


@contextlib.asynccontextmanager
async def running_companion(
    device: ToneDevice | None = None,
    estimator: FixedEstimator | None = None,
    *,
    prepare: Callable[[Companion], None] | None = None,
    wait_active: bool = True,
    stop_timeout_s: float = 5.0,
) -> AsyncIterator[Running]:
    """The mock FC, then the companion (`prepare` adjusts it before it runs), until the plan is
    ACTIVE (`wait_active`); at the end the companion is stopped as SIGTERM does and the FC closed."""
    fc = mock_fc()
    await fc.start()
    comp = make_companion(fc, device or ToneDevice(), estimator)
    if prepare is not None:
        prepare(comp)
    r = Running(fc, comp, asyncio.create_task(comp.run(install_signals=False)))
    try:
        if wait_active:
            await wait_until(lambda: plan_state(fc) == "ACTIVE", TIMEOUT_S, "modulation to start")
        yield r
    finally:
        comp.stop_event.set()
        with contextlib.suppress(Exception):
            await asyncio.wait_for(r.task, stop_timeout_s)
        await r.fc.close()
