"""A small network on the rotor-separable features.

The demodulated amplitudes b_rmh (`demod_features`: rotor r at microphone m in harmonic h,
R·M·H = 128 complex numbers per window, in the body frame) go, with cos α and sin α, through
a multilayer perceptron to the body-frame offset from the room centre (paper §VI's small
model predicts in the body frame too):

    (u, v) = MLP([standardised Re b, Im b; cos α, sin α]),   p = c + (L/2) R(α) (u, v)

(c room centre, L the span of allowed positions, R(α) the rotation by the azimuth). The loss
is the squared error of p in metres. Training windows come straight from the forward model
in its rfft bins (`SpectralModel.rfft_model`, equal to the rfft of `sim.synthesis` to
< 1e-8), with complex white noise of the harness's SNR definition added there, at training
positions of the harness's split (never a test position) and uniform azimuths. Demodulating
against the measured phases makes the features independent of each rotor's phase constant.

    rotorloc eval demod-train --out models/physics/demod_net      # one torch thread, ~10 min

In a 3-D room: the features are room-free (the demodulation uses only the measured phases and
the harmonics' bins, `RotorDemodulator`), so 3-D windows give R·M·H features as today; the
output is (u, v), a 2-D offset, and the shipped model was trained on the 2-D scene's windows
only. What it needs for 3-D: a third output w with its own centre and half-span (the allowed
heights between floor and ceiling, `MaximumLikelihoodLocalizer._box`), training positions
(x, y, z) instead of the harness's 2-D grid (`grid_positions`), and training windows from the
3-D `SpectralModel.rfft_model` (poses (x, y, z, α); in 3-D it has no radiation table and sums
the sources exactly, so generating the 65,536 windows costs more than today's ~10 min).
What the 2-D model costs on 3-D windows (`benchmarks/nets_2d_on_3d.py`, benchmarks/RESULTS.md):
≈ 44 cm RMS at 20–60 dB, against 0.3–8 cm in the room it was trained for.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from rotorloc.models.harness import Estimate, grid_positions, position_span_m, split_positions
from rotorloc.models.physics.demod_features import RotorDemodulator
from rotorloc.sim.dataset import modulation_phases
from rotorloc.sim.scene import Scene
from torch import nn

SHIPPED_DIR = Path(__file__).resolve().parent / "demod_net"


@dataclass(frozen=True)
class DemodNetConfig:
    modulation: str = "offset_quadrature"  # must separate the rotors (gradual_frequency, offset_quadrature)
    hidden: int = 256  # width of each hidden layer
    depth: int = 3  # hidden layers
    train_windows: int = 65536
    val_windows: int = 1024  # at validation positions (split by position)
    epochs: int = 60
    batch: int = 256
    lr: float = 2e-3  # Adam, cosine decay to zero
    weight_decay: float = 1e-5
    noisy_fraction: float = 0.5  # windows with sensor noise; the rest noiseless
    snr_range_db: tuple[float, float] = (15.0, 45.0)  # uniform SNR of the noisy windows
    n_side: int = 63  # the paper's position grid and split (models.harness)
    margin_m: float = 0.93
    split_seed: int = 0
    seed: int = 0
    sim_batch: int = 256  # poses per forward-model call


class DemodMLP(nn.Module):
    """features (B, F) → body-frame offset (B, 2) in units of half the span."""

    def __init__(self, n_features: int, cfg: DemodNetConfig) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        width = n_features + 2  # + cos α, sin α
        for _ in range(cfg.depth):
            layers += [nn.Linear(width, cfg.hidden), nn.SiLU()]
            width = cfg.hidden
        layers.append(nn.Linear(width, 2))
        self.net = nn.Sequential(*layers)
        self.register_buffer("feat_mean", torch.zeros(n_features))
        self.register_buffer("feat_std", torch.ones(n_features))

    def forward(self, feats: torch.Tensor, azimuth_rad: torch.Tensor) -> torch.Tensor:
        z = (feats - self.feat_mean) / self.feat_std  # (B, F)
        az = torch.stack([torch.cos(azimuth_rad), torch.sin(azimuth_rad)], -1)  # (B, 2)
        return self.net(torch.cat([z, az], -1))  # (B, 2)


def flat_features(b: torch.Tensor) -> torch.Tensor:
    """(B, R, M, H) complex → (B, 2 R M H) float32."""
    return torch.view_as_real(b).reshape(b.shape[0], -1).float()


def body_to_room(offset: torch.Tensor, azimuth_rad: torch.Tensor, centre: torch.Tensor, half_span: float):
    """p = c + (L/2) R(α) (u, v): (B, 2) metres."""
    c, s = torch.cos(azimuth_rad), torch.sin(azimuth_rad)
    u, v = offset[:, 0], offset[:, 1]
    return centre + half_span * torch.stack([c * u - s * v, s * u + c * v], -1)


class SpectralWindows:
    """Features of simulated windows at given poses, straight from the rfft-domain model."""

    def __init__(self, scene: Scene, modulation: str) -> None:
        self.scene = scene
        self.demod = RotorDemodulator(scene)
        ph = modulation_phases(modulation, scene)
        n_rot = scene.drone.n_rotors
        self.phases = (torch.zeros(n_rot, scene.period_samples) if ph is None else ph).float()[None]  # (1, R, N)
        model = self.demod.model
        self.mod = model.modulation(self.phases.to(model.cfg.dtype))
        self.fold = model.support(self.mod.n)
        self.g, _ = self.demod.design(self.phases)  # (1, 2U, 2RH)

    def features(self, poses: torch.Tensor, snr_db: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
        """(B, F) for poses (B, 3) at sensor SNRs (B,) dB (inf = noiseless)."""
        model = self.demod.model
        with torch.no_grad():
            s = model.rfft_model(poses[None].to(model.cfg.dtype), self.mod, self.fold)[0]  # (B, M, U)
            n, w = model.n_grid, self.fold[3]
            power = (w * s.abs() ** 2).sum((-2, -1)) / (n * n * s.shape[1])  # P_x, as crb.py
            var = torch.where(torch.isinf(snr_db), 0.0, power * 10.0 ** (-snr_db.clamp(max=300) / 10)) * n
            # E|X_u|² = N σ² per bin: complex, or real at u = 0 and N/2 (w_u = 1)
            re = torch.randn(s.shape, generator=gen)
            im = torch.randn(s.shape, generator=gen) * (w == 2)
            scale = torch.sqrt(var[:, None, None] / torch.where(w == 2, 2.0, 1.0))
            x = s + scale * torch.complex(re, im).to(s.dtype)
            b = self.demod.solve(x, self.g.expand(len(x), -1, -1), self.phases.shape[1])
        return flat_features(b)


def _poses(positions: np.ndarray, n: int, gen: torch.Generator) -> torch.Tensor:
    idx = torch.randint(len(positions), (n,), generator=gen)
    az = 2 * math.pi * torch.rand(n, generator=gen)
    return torch.cat([torch.as_tensor(positions, dtype=torch.float32)[idx], az[:, None]], -1)


def train_demod_net(cfg: DemodNetConfig, scene: Scene | None = None, log=print) -> tuple[DemodMLP, dict]:
    """Train on this CPU; returns the network and a summary (timings, validation RMS)."""
    scene = scene or Scene()
    gen = torch.Generator().manual_seed(cfg.seed)
    torch.manual_seed(cfg.seed)
    grid = grid_positions(scene, cfg.n_side, cfg.margin_m)
    split = split_positions(len(grid), (0.8, 0.1, 0.1), cfg.split_seed)
    windows = SpectralWindows(scene, cfg.modulation)
    t0 = time.perf_counter()

    def draw(positions: np.ndarray, n: int) -> tuple[torch.Tensor, torch.Tensor]:
        poses = _poses(positions, n, gen)
        noisy = torch.rand(n, generator=gen) < cfg.noisy_fraction
        lo, hi = cfg.snr_range_db
        snr = torch.where(noisy, lo + (hi - lo) * torch.rand(n, generator=gen), math.inf)
        feats = torch.cat(
            [
                windows.features(poses[i : i + cfg.sim_batch], snr[i : i + cfg.sim_batch], gen)
                for i in range(0, n, cfg.sim_batch)
            ]
        )
        return feats, poses

    x_tr, p_tr = draw(grid[split["train"]], cfg.train_windows)
    x_va, p_va = draw(grid[split["val"]], cfg.val_windows)
    t_data = time.perf_counter() - t0
    log(f"simulated {len(x_tr)} + {len(x_va)} windows in {t_data:.0f} s")

    net = DemodMLP(x_tr.shape[1], cfg)
    net.feat_mean.copy_(x_tr.mean(0))
    net.feat_std.copy_(x_tr.std(0).clamp_min(1e-12))
    centre = torch.as_tensor((grid.max(0) + grid.min(0)) / 2, dtype=torch.float32)
    half = position_span_m(grid) / 2
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    steps = cfg.epochs * math.ceil(len(x_tr) / cfg.batch)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps)
    history = []
    t1 = time.perf_counter()
    for epoch in range(cfg.epochs):
        net.train()
        perm = torch.randperm(len(x_tr), generator=gen)
        for i in range(0, len(x_tr), cfg.batch):
            j = perm[i : i + cfg.batch]
            pred = body_to_room(net(x_tr[j], p_tr[j, 2]), p_tr[j, 2], centre, half)
            loss = (pred - p_tr[j, :2]).pow(2).sum(-1).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
        if epoch % 5 == 4 or epoch == cfg.epochs - 1:
            net.eval()
            with torch.no_grad():
                pv = body_to_room(net(x_va, p_va[:, 2]), p_va[:, 2], centre, half)
                rms = float((pv - p_va[:, :2]).pow(2).sum(-1).mean().sqrt())
            history.append({"epoch": epoch + 1, "val_rms_m": rms, "seconds": time.perf_counter() - t1})
            log(f"epoch {epoch + 1}: validation RMS {100 * rms:.1f} cm ({time.perf_counter() - t1:.0f} s)")
    summary = {
        "parameters": sum(p.numel() for p in net.parameters()),
        "simulate_seconds": t_data,
        "train_seconds": time.perf_counter() - t1,
        "history": history,
        "torch_threads": torch.get_num_threads(),
        "centre_m": centre.tolist(),
        "half_span_m": half,
    }
    return net.eval(), summary


def save(net: DemodMLP, cfg: DemodNetConfig, summary: dict, out: str | Path) -> Path:
    from safetensors.torch import save_file

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    save_file({k: v.contiguous() for k, v in net.state_dict().items()}, str(out / "model.safetensors"))
    meta = {"format": "rotorloc.demod_net/1", "config": asdict(cfg), "summary": summary}
    (out / "model.json").write_text(json.dumps(meta, indent=1))
    return out


class DemodNetEstimator:
    """The `models.harness.Estimator`: demodulate with the measured phases, then the MLP."""

    name = "demod-net"

    def __init__(self, net: DemodMLP, scene: Scene, centre_m: list[float], half_span_m: float, modulation: str) -> None:
        self.net, self.demod = net.eval(), RotorDemodulator(scene)
        self.modulation = modulation  # the one it was trained on (its features need it)
        self.centre = torch.tensor(centre_m, dtype=torch.float32)
        self.half = half_span_m

    @torch.no_grad()
    def estimate(self, signals: torch.Tensor, phases: torch.Tensor, azimuth_rad: torch.Tensor) -> Estimate:
        b = signals.shape[0]
        feats = flat_features(self.demod.features(signals, phases.expand(b, *phases.shape[-2:])))
        az = azimuth_rad.float().reshape(b)
        pos = body_to_room(self.net(feats, az), az, self.centre, self.half)
        return Estimate(pos, None, torch.ones(b, dtype=torch.bool))

    @classmethod
    def load(cls, directory: str | Path = SHIPPED_DIR, scene: Scene | None = None) -> DemodNetEstimator:
        from safetensors.torch import load_file

        d = Path(directory)
        meta_path = d / "model.json"
        if not meta_path.exists():
            raise FileNotFoundError(f"{meta_path}: no demod-net model (train one: rotorloc eval demod-train)")
        meta = json.loads(meta_path.read_text())
        if meta.get("format") != "rotorloc.demod_net/1":
            raise ValueError(f"{meta_path}: format {meta.get('format')!r}, expected 'rotorloc.demod_net/1'")
        c = meta["config"]
        cfg = DemodNetConfig(**{**c, "snr_range_db": tuple(c["snr_range_db"])})
        state = load_file(str(d / "model.safetensors"))
        net = DemodMLP(state["feat_mean"].shape[0], cfg)
        net.load_state_dict(state)
        s = meta["summary"]
        return cls(net, scene or Scene(), s["centre_m"], s["half_span_m"], cfg.modulation)
