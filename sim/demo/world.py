"""The simulated world of the demo: one clock, the true flight, the mock flight controller,
and what the microphones hear — all functions of the same world time t.

`SimWorld` owns a real-time `WorldClock` and runs `MockFlightController` on it (in
process, over real UDP), so the FC's telemetry and the audio come from one state:
the flight script's true pose and the FC's rotor bank (shaft angles through the
shaft-angle loop). `WorldMicrophones.render(t0, n)` gives the microphone samples of
[t0, t0 + n/rate) from the forward model (`sim.synthesis.spectrum`, band-limited, any
rate), with the pose cross-faded linearly from the block's start to its end (continuous
across blocks; the error against the moving-source field is second order in the pose change
over one block).

The room: `sim.demo.DEMO_ROOM` unless a scene is given. In the 3-D room (`sim.demo.ROOM_3D`,
setup `room3d-5x5x3`: the paper's 5 m × 5 m plan and walls, a concrete floor and a plasterboard
ceiling 3 m up, image sources to order 2, microphones 0.1 m below the rotor plane) the flight's
height z (sim.mock_fc.flight, 1.2 m at the start) is the drone's height above the floor, and the
poses the forward model renders are (x, y, z, azimuth). In the paper's 2-D room
(`sim.demo.PAPER_ROOM`, `Scene()`) they are (x, y, azimuth) and z only reaches the flight
controller's telemetry.

Rotor angles the microphones hear. With θ_r(t) the rotor's shaft angle, the forward model
renders time τ = t − t_ref with a T_p-periodic phase Q(τ) such that θ = Ω τ + Q(τ):
- a running plan (t_ref = its start): Q(τ) = K_r + φ_ss,r(τ), φ_ss the loop's periodic
  steady state of the plan (`sim.phase_loop.realize_phase`) and K_r matched to the rotor
  bank's angle at the block, θ_r(t_blk) — so the plan's hover-rate correction and the
  loop's noise and transients enter block by block;
- otherwise (t_ref = 0): Q constant = θ_r(t_blk) − Ω t_blk.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from rotorloc.sim.demo import DEMO_ROOM
from rotorloc.sim.mock_fc.clock import WorldClock
from rotorloc.sim.mock_fc.server import MockFcConfig, MockFlightController
from rotorloc.sim.modulation import phase as plan_phase
from rotorloc.sim.phase_loop import realize_phase
from rotorloc.sim.scene import Scene
from rotorloc.sim.synthesis import spectrum


@dataclass
class WorldConfig:
    flight_script: str = "hover:2;yaw:360:12;move:1.5,3.5,1.2:4;yaw:0:8;move:2.5,2.5,1.2:4"
    audio_rate_hz: float = 48000.0
    noise_std: float = 0.0  # white sensor noise added to each microphone sample
    seed: int = 0
    # The airframe as built (the scene gives the rest: its sources, microphone positions, walls, room
    # size): microphone m's complex gain (M,) and rotor r's encoder offset (R,) — the microphones hear
    # the shaft at the angle the FC reports + the offset. None: as the model says.
    mic_gains: tuple[complex, ...] | None = None
    encoder_offset_rad: tuple[float, ...] | None = None


class WorldMicrophones:
    """Microphone audio of the world at absolute world time (thread-safe for one reader)."""

    def __init__(
        self,
        scene: Scene,
        fc: MockFlightController,
        rate_hz: float,
        noise_std: float = 0.0,
        seed: int = 0,
        mic_gains: tuple[complex, ...] | None = None,
        encoder_offset_rad: tuple[float, ...] | None = None,
    ):
        self.scene = scene
        self.mic_gains = None if mic_gains is None else torch.as_tensor(np.asarray(mic_gains, dtype=np.complex128))
        self.encoder_offset = None if encoder_offset_rad is None else np.asarray(encoder_offset_rad, dtype=float)
        self.fc = fc
        self.rate_hz = rate_hz
        self.st = scene.tensors(torch.float32)
        self.omega = scene.drone.shaft_rate_rad_s
        self.n_grid = scene.period_samples
        self.noise_std = noise_std
        self._rng = np.random.default_rng(seed)
        self._ss_key: tuple | None = None
        self._ss: np.ndarray | None = None
        self._tables: dict[tuple, torch.Tensor] = {}

    def _steady_state(self, beta: np.ndarray, period_s: float) -> np.ndarray:
        key = (beta.tobytes(), period_s)
        if key != self._ss_key:
            tau = torch.arange(self.n_grid, dtype=torch.float64) * period_s / self.n_grid
            cmd = plan_phase(torch.from_numpy(beta), tau, period_s)  # (R, N)
            self._ss = realize_phase(cmd, math.inf, period_s).numpy()
            self._ss_key = key
        return self._ss

    def rotor_phase(self, t_blk: float) -> tuple[np.ndarray, float]:
        """(Q (R, N) on the period grid, t_ref) for a block around world time t_blk: the angle the
        microphones hear (the FC's + `encoder_offset_rad`)."""
        q, t_ref = self._reported_phase(t_blk)
        if self.encoder_offset is not None:
            q = q + self.encoder_offset[:, None]
        return q, t_ref

    def _reported_phase(self, t_blk: float) -> tuple[np.ndarray, float]:
        state = self.fc.rotors.state()
        cmd = self.fc.contract.command
        if cmd.mode == "plan" and t_blk >= cmd.t_start:
            ss = self._steady_state(cmd.beta, cmd.period_s)
            grid_t = np.arange(self.n_grid) * cmd.period_s / self.n_grid
            tau_now = (state.t - cmd.t_start) % cmd.period_s
            tau_blk = t_blk - cmd.t_start
            ss_now = np.array([np.interp(tau_now, grid_t, s, period=cmd.period_s) for s in ss])
            rate_c = self.fc.contract.hover_rate_rad_s
            k = state.angle_rad + rate_c * (t_blk - state.t) - ss_now - self.omega * tau_blk
            q = np.remainder(k, 2 * math.pi)[:, None] + ss
            return q, cmd.t_start
        k = state.angle_rad + state.rate_rad_s * (t_blk - state.t) - self.omega * t_blk
        return np.repeat(np.remainder(k, 2 * math.pi)[:, None], self.n_grid, axis=1), 0.0

    def _time_table(self, bins: torch.Tensor, n: int, dtype: torch.dtype) -> torch.Tensor:
        """(Q, n) exp(i2π b k / (rate T_p)), cached for the last few (bins, n)."""
        key = (bins.cpu().numpy().tobytes(), n, dtype)
        table = self._tables.pop(key, None)
        if table is None:
            k = torch.arange(n, dtype=torch.float64)
            arg = torch.remainder(bins.double()[:, None] * k[None, :] / (self.rate_hz * self.scene.period_s), 1.0)
            table = torch.exp(2j * math.pi * arg).to(dtype)
        self._tables[key] = table  # most recent last
        while len(self._tables) > 4:
            self._tables.pop(next(iter(self._tables)))
        return table

    def warm_up(self, beta: np.ndarray, period_s: float) -> None:
        """Render one modulated block of this plan now: the forward model's first call for a
        modulation costs seconds (measured 2.1–6 s, its caches are per scene and per band of
        the phase), which in flight would stall the microphones once the plan starts."""
        ss = self._steady_state(np.asarray(beta, dtype=np.float64), period_s)
        poses = torch.tensor([self.pose(0.0), self.pose(0.0)], dtype=torch.float32)
        with torch.no_grad():
            spectrum(self.st, poses, torch.as_tensor(ss, dtype=torch.float32))
            spectrum(self.st, poses, torch.zeros_like(torch.as_tensor(ss, dtype=torch.float32)))

    def pose(self, t: float) -> tuple[float, ...]:
        """The forward model's pose at world time t: (x, y, z, α) in a 3-D room, else (x, y, α)."""
        p = self.fc.flight.pose(max(t, 0.0))
        if self.st.dim == 3:
            return p.x_m, p.y_m, p.z_m, p.azimuth_rad
        return p.x_m, p.y_m, p.azimuth_rad

    def render(self, t0: float, n: int) -> np.ndarray:
        """(M, n) samples at world times t0 + k / rate."""
        t1 = t0 + n / self.rate_hz
        q, t_ref = self.rotor_phase(0.5 * (t0 + t1))
        poses = torch.tensor([self.pose(t0), self.pose(t1)], dtype=torch.float32)
        with torch.no_grad():
            amp, bins = spectrum(self.st, poses, torch.as_tensor(q, dtype=torch.float32))
        if self.mic_gains is not None:  # (2, M, Q) positive-frequency amplitudes: × g_m
            amp = amp * self.mic_gains.to(amp.dtype)[None, :, None]
        # exp(i2π b τ/T_p) at τ = τ₀ + k/rate splits into a factor per bin for the block's
        # start and a table in k kept across blocks: one matmul per block instead of
        # Q × n complex exponentials (those were most of the cost once the spectrum got fast).
        start = torch.remainder(bins.double() * (t0 - t_ref) / self.scene.period_s, 1.0)
        y = ((amp * torch.exp(2j * math.pi * start).to(amp.dtype)) @ self._time_table(bins, n, amp.dtype)).real
        k = torch.arange(n, dtype=torch.float64)
        u = (k / n).to(y.dtype)
        out = ((1 - u) * y[0] + u * y[1]).numpy()
        if self.noise_std > 0:
            out = out + self._rng.normal(0.0, self.noise_std, out.shape).astype(out.dtype)
        return out


class SimWorld:
    """`async with SimWorld(cfg, scene) as w:` — the mock FC listens on `w.fc.port`; the scene
    defaults to `DEMO_ROOM`."""

    def __init__(
        self,
        cfg: WorldConfig | None = None,
        scene: Scene | None = None,
        fc_config: MockFcConfig | None = None,
    ):
        self.cfg = cfg or WorldConfig()
        if scene is None:
            from rotorloc.sim.config import load_scene

            scene = load_scene(DEMO_ROOM)
        self.scene = scene
        self.clock = WorldClock()
        fc_cfg = fc_config or MockFcConfig(flight_script=self.cfg.flight_script)
        self.fc = MockFlightController(fc_cfg, self.clock)
        c = self.cfg
        self.mics = WorldMicrophones(
            self.scene, self.fc, c.audio_rate_hz, c.noise_std, c.seed, c.mic_gains, c.encoder_offset_rad
        )

    def world_time(self, host_s: float) -> float:
        return (host_s - self.clock.host_time_of_world(0.0)) * self.clock.rate

    def render_host(self, host_s: float, n: int) -> np.ndarray:
        """(n, M) frames captured from host monotonic time `host_s` on (the device view)."""
        return self.mics.render(self.world_time(host_s), n).T

    async def __aenter__(self) -> SimWorld:
        await self.fc.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.fc.close()
