"""Training data: fresh poses simulated every step (in a 3-D room at heights, with the
barometer input), or windows read from an HDF5 dataset."""

from __future__ import annotations

import math

import numpy as np
import torch
from rotorloc.models.harness import grid_positions, split_positions
from rotorloc.models.neural.config import TrainConfig
from rotorloc.models.neural.network import height_input
from rotorloc.sim.noise import add_sensor_noise
from rotorloc.sim.phase_loop import realize_phase
from rotorloc.sim.scene import Scene, SceneTensors
from rotorloc.sim.synthesis import synthesize


def split_grid(scene: Scene, n_side: int, margin_m: float, fractions: tuple, seed: int) -> dict[str, np.ndarray]:
    """{train, val, test}: (P, 2) grid positions, split by position (never by pose)."""
    grid = grid_positions(scene, n_side, margin_m)
    return {k: grid[v] for k, v in split_positions(len(grid), fractions, seed).items()}


def epoch_generator(seed: int, rank: int, epoch: int) -> torch.Generator:
    """The data/noise generator of one epoch on one rank: resuming needs no RNG state."""
    return torch.Generator().manual_seed(seed * 1_000_003 + epoch * 7919 + rank * 104_729 + 1)


def sample_poses(
    positions: np.ndarray, n_positions: int, per_position: int, generator: torch.Generator
) -> tuple[torch.Tensor, torch.Tensor]:
    """positions (n·J, 2) drawn from `positions` with J azimuths each: (B, 2), (B,).

    J = 1: azimuths uniform on [0, 2π). J > 1: J equally spaced azimuths with a random
    offset (the aggregation stage: J windows of one position, paper §VII).
    """
    idx = torch.randint(len(positions), (n_positions,), generator=generator)
    pos = torch.as_tensor(positions, dtype=torch.float32)[idx]  # (n, 2)
    offset = torch.rand(n_positions, 1, generator=generator) * (2 * math.pi)
    az = offset + 2 * math.pi * torch.arange(per_position) / per_position  # (n, J)
    return pos.repeat_interleave(per_position, 0), (az % (2 * math.pi)).reshape(-1)


def allowed_heights(scene: Scene) -> tuple[float, float]:
    """(low, high) m: the ML localizer's allowed heights in a 3-D room (its vertical margin)."""
    from rotorloc.models.physics.ml_estimator import MLConfig

    margin = MLConfig().vertical_margin_m
    return (float(scene.room.floor_m + margin), float(scene.room.ceiling_m - margin))


def sample_heights(cfg: TrainConfig, positions: torch.Tensor, per_position: int, gen: torch.Generator):
    """3-D: positions (B, 2) → (B, 3) with a uniform height per position (its J windows
    share it) and the barometer input (B, 2) of each window (TrainConfig.prior_*)."""
    n = len(positions) // per_position
    lo, hi = cfg.height_m
    z = (lo + (hi - lo) * torch.rand(n, 1, generator=gen)).repeat_interleave(per_position, 0)
    b = len(positions)
    prior = z[:, 0] + cfg.prior_bias_m * (2 * torch.rand(b, generator=gen) - 1)
    prior = prior + cfg.prior_noise_m * torch.randn(b, generator=gen)
    prior = torch.where(torch.rand(b, generator=gen) < cfg.prior_missing, math.nan, prior)
    return torch.cat([positions, z.to(positions.dtype)], -1), height_input(prior, cfg.net)


def sample_snr(snr_range: tuple[float, float] | None, n: int, generator: torch.Generator) -> float | torch.Tensor:
    """Per-window SNR (dB) uniform in the range, or inf (no noise)."""
    if snr_range is None:
        return math.inf
    lo, hi = snr_range
    return lo + (hi - lo) * torch.rand(n, generator=generator)


class HDF5Windows:
    """A `rotorloc sim dataset` file restricted to the training positions (phases fixed)."""

    def __init__(self, path: str, positions: np.ndarray) -> None:
        from rotorloc.sim.dataset import PoseDataset

        self.data = PoseDataset(path)
        pos = self.data.poses[:, :2]
        keep = np.zeros(len(pos), dtype=bool)
        for p in positions:
            keep |= np.all(np.abs(pos - p) < 1e-6, axis=1)
        self.index = np.nonzero(keep)[0]
        if len(self.index) == 0:
            raise ValueError(f"{path}: no window lies on a training position of the split")
        phases = self.data.phases
        self.phases = None if phases is None or phases.size == 0 else torch.as_tensor(phases, dtype=torch.float32)

    def batch(self, n: int, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(signals (n, M, T), positions (n, 2), azimuths (n,)) drawn with replacement."""
        pick = torch.randint(len(self.index), (n,), generator=generator).numpy()
        sig, poses = zip(*(self.data[int(self.index[i])] for i in pick), strict=True)
        poses = torch.stack(poses).float()
        return torch.stack(sig).float(), poses[:, :2], poses[:, 2]


def rotor_offsets(
    n: int, n_rotors: int, generator: torch.Generator, dtype=torch.float32, spread_rad: float = math.pi
) -> torch.Tensor:
    """(n, R, 1) per-window rotor constants: a common U[−π, π) plus per-rotor U[−spread,
    spread] (spread π: every rotor uniform on the circle). The shafts' angles are not aligned,
    and the sound is 2π-periodic in each (its lowest source harmonic is the shaft rate, 2h = 1)."""
    common = (2 * torch.rand(n, 1, 1, generator=generator, dtype=dtype) - 1) * math.pi
    own = (2 * torch.rand(n, n_rotors, 1, generator=generator, dtype=dtype) - 1) * spread_rad
    return common + own


def simulate_offset_windows(
    st: SceneTensors,
    positions: torch.Tensor,
    azimuths: torch.Tensor,
    commanded: torch.Tensor,
    offsets: torch.Tensor,
    sensor_snr_db: float | torch.Tensor = math.inf,
    phase_snr_db: float | torch.Tensor = math.inf,
    generator: torch.Generator | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """`models.harness.simulate_windows` with per-window rotor constants (B, R, 1) added to
    the realized phases: after the shaft-angle loop, so that the phase SNR (defined on the
    commanded modulation) means the same with and without them. (B, M, T), (B, R, N)."""
    b = positions.shape[0]
    cmd = commanded.to(st.dtype)
    cmd = cmd.expand(b, *cmd.shape[-2:]) if cmd.dim() == 2 else cmd
    realized = realize_phase(cmd, phase_snr_db, st.scene.period_s, generator=generator)
    realized = realized + offsets.to(st.dtype)
    poses = torch.cat([positions.to(st.dtype), azimuths.to(st.dtype)[:, None]], -1)
    signals = synthesize(st, poses, realized)
    if not (isinstance(sensor_snr_db, float) and math.isinf(sensor_snr_db)):
        signals = add_sensor_noise(signals, sensor_snr_db, generator)
    return signals, realized
