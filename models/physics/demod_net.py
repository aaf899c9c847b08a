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

In a 3-D room (`DemodNetConfig.scene` a 3-D setup): the features are room-free (the
demodulation uses only the measured phases and the harmonics' bins, `RotorDemodulator`), so 3-D
windows give R·M·H features as in 2-D. The network gets a third output w, the height
z = z_c + (Z/2) w over the training heights `height_m`, and two more inputs: the flight
controller's (barometric) height, standardised the same way, and a flag saying it is there.
Along z the floor's and the ceiling's images trade places about mid-height, a twin the audio
alone often cannot tell apart at 20 dB (benchmarks/RESULTS.md, the 3-D ML against its bound);
the barometer, a few dm off, can. Training draws each window's barometer as the truth plus a
uniform bias of ±`prior_bias_m` and Gaussian noise, and leaves it out (flag 0) in a fraction
`prior_missing` of them. Training windows come from the tabulated 3-D model (as the
localizer's own: 5e-7 of the exact sum), ~1 s for 256 windows instead of 30 s.

    rotorloc eval demod-train --scene room3d-5x5x3 --out models/physics/demod_net3d

What the 2-D model costs on 3-D windows and what the 3-D one achieves:
`benchmarks/nets_2d_on_3d.py` (benchmarks/RESULTS.md).
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from rotorloc.models.harness import Estimate, grid_positions, position_span_m, split_positions
from rotorloc.models.physics.demod_features import RotorDemodulator
from rotorloc.models.physics.spectral_model import SpectralModel
from rotorloc.sim.dataset import modulation_phases
from rotorloc.sim.scene import Scene
from torch import nn

SHIPPED_DIR = Path(__file__).resolve().parent / "demod_net"
SHIPPED_DIR_3D = Path(__file__).resolve().parent / "demod_net3d"  # trained in room3d-5x5x3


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
    scene: str = "reference"  # sim/data/setups name: a 3-D room trains (x, y, z) with a height input
    height_m: tuple[float, float] = (1.0, 2.0)  # 3-D: training heights (uniform), the output's span
    prior_bias_m: float = 0.3  # 3-D: the barometer's offset, uniform in ± this
    prior_noise_m: float = 0.05  # … and its noise (Gaussian σ)
    prior_missing: float = 0.2  # … and the fraction of windows trained without it


class DemodMLP(nn.Module):
    """features (B, F) → body-frame offset (B, 2) in units of half the span; with `height`
    (3-D) also the height's (B, 1), from two more inputs (`height_input`)."""

    def __init__(self, n_features: int, cfg: DemodNetConfig, height: bool = False) -> None:
        super().__init__()
        self.height = height
        layers: list[nn.Module] = []
        width = n_features + 2 + 2 * height  # + cos α, sin α (+ the barometer's height, its flag)
        for _ in range(cfg.depth):
            layers += [nn.Linear(width, cfg.hidden), nn.SiLU()]
            width = cfg.hidden
        layers.append(nn.Linear(width, 3 if height else 2))
        self.net = nn.Sequential(*layers)
        self.register_buffer("feat_mean", torch.zeros(n_features))
        self.register_buffer("feat_std", torch.ones(n_features))

    def forward(
        self, feats: torch.Tensor, azimuth_rad: torch.Tensor, height_in: torch.Tensor | None = None
    ) -> torch.Tensor:
        z = (feats - self.feat_mean) / self.feat_std  # (B, F)
        az = torch.stack([torch.cos(azimuth_rad), torch.sin(azimuth_rad)], -1)  # (B, 2)
        x = [z, az] if not self.height else [z, az, height_in]
        return self.net(torch.cat(x, -1))  # (B, 2 or 3)


def height_input(prior_m: torch.Tensor, centre_m: float, half_m: float) -> torch.Tensor:
    """(B, 2): the barometer's height standardised like the output, and 1 where it is known
    (NaN: not known, both inputs 0)."""
    known = torch.isfinite(prior_m)
    w = torch.where(known, (prior_m - centre_m) / half_m, 0.0)
    return torch.stack([w, known.to(w.dtype)], -1).float()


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
        model = self.model = self.demod.model
        if scene.room.is_3d:  # the exact 3-D sum takes 30 s for 256 windows, the table ~1 s
            model = self.model = SpectralModel(scene, dataclasses.replace(model.cfg, tabulated=True))
        self.mod = model.modulation(self.phases.to(model.cfg.dtype))
        self.fold = model.support(self.mod.n)
        self.g, _ = self.demod.design(self.phases)  # (1, 2U, 2RH)

    def features(self, poses: torch.Tensor, snr_db: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
        """(B, F) for poses (B, 3), 3-D (B, 4), at sensor SNRs (B,) dB (inf = noiseless)."""
        model = self.model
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


def _poses(positions: np.ndarray, n: int, gen: torch.Generator, height_m: tuple[float, float] | None) -> torch.Tensor:
    """(n, 3) poses (x, y, α) at random grid positions and azimuths; with `height_m`, (n, 4)
    (x, y, z, α) at uniform heights."""
    idx = torch.randint(len(positions), (n,), generator=gen)
    az = 2 * math.pi * torch.rand(n, generator=gen)
    cols = [torch.as_tensor(positions, dtype=torch.float32)[idx]]
    if height_m is not None:
        cols.append(height_m[0] + (height_m[1] - height_m[0]) * torch.rand(n, 1, generator=gen))
    return torch.cat([*cols, az[:, None]], -1)


@dataclass(frozen=True)
class _Frame:
    """Where the outputs live: the horizontal centre and half-span, the height's (3-D)."""

    centre: torch.Tensor
    half: float
    z_centre: float = math.nan
    z_half: float = math.nan

    def position(self, out: torch.Tensor, azimuth_rad: torch.Tensor) -> torch.Tensor:
        xy = body_to_room(out[:, :2], azimuth_rad, self.centre, self.half)
        if out.shape[1] == 2:
            return xy
        return torch.cat([xy, self.z_centre + self.z_half * out[:, 2:3]], -1)


def train_demod_net(cfg: DemodNetConfig, scene: Scene | None = None, log=print) -> tuple[DemodMLP, dict]:
    """Train on this CPU; returns the network and a summary (timings, validation RMS)."""
    from rotorloc.sim.config import load_scene

    scene = scene or (Scene() if cfg.scene == "reference" else load_scene(cfg.scene))
    three_d = scene.room.is_3d
    gen = torch.Generator().manual_seed(cfg.seed)
    torch.manual_seed(cfg.seed)
    grid = grid_positions(scene, cfg.n_side, cfg.margin_m)
    split = split_positions(len(grid), (0.8, 0.1, 0.1), cfg.split_seed)
    windows = SpectralWindows(scene, cfg.modulation)
    frame = _Frame(torch.as_tensor((grid.max(0) + grid.min(0)) / 2, dtype=torch.float32), position_span_m(grid) / 2)
    if three_d:
        lo, hi = cfg.height_m
        if not scene.room.floor_m < lo < hi < scene.room.ceiling_m:
            raise ValueError(f"height_m {cfg.height_m}: must lie between the floor and the ceiling")
        frame = dataclasses.replace(frame, z_centre=(lo + hi) / 2, z_half=(hi - lo) / 2)
    t0 = time.perf_counter()

    def draw(positions: np.ndarray, n: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        poses = _poses(positions, n, gen, cfg.height_m if three_d else None)
        noisy = torch.rand(n, generator=gen) < cfg.noisy_fraction
        lo, hi = cfg.snr_range_db
        snr = torch.where(noisy, lo + (hi - lo) * torch.rand(n, generator=gen), math.inf)
        feats = torch.cat(
            [
                windows.features(poses[i : i + cfg.sim_batch], snr[i : i + cfg.sim_batch], gen)
                for i in range(0, n, cfg.sim_batch)
            ]
        )
        if not three_d:
            return feats, poses, None
        bias = cfg.prior_bias_m * (2 * torch.rand(n, generator=gen) - 1)
        prior = poses[:, 2] + bias + cfg.prior_noise_m * torch.randn(n, generator=gen)
        prior = torch.where(torch.rand(n, generator=gen) < cfg.prior_missing, math.nan, prior)
        return feats, poses, height_input(prior, frame.z_centre, frame.z_half)

    x_tr, p_tr, h_tr = draw(grid[split["train"]], cfg.train_windows)
    x_va, p_va, h_va = draw(grid[split["val"]], cfg.val_windows)
    t_data = time.perf_counter() - t0
    log(f"simulated {len(x_tr)} + {len(x_va)} windows in {t_data:.0f} s")

    net = DemodMLP(x_tr.shape[1], cfg, height=three_d)
    net.feat_mean.copy_(x_tr.mean(0))
    net.feat_std.copy_(x_tr.std(0).clamp_min(1e-12))
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    steps = cfg.epochs * math.ceil(len(x_tr) / cfg.batch)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps)
    history = []
    t1 = time.perf_counter()
    d = 3 if three_d else 2  # position columns of a pose; the azimuth follows

    def predict(x: torch.Tensor, p: torch.Tensor, h: torch.Tensor | None) -> torch.Tensor:
        return frame.position(net(x, p[:, d], h), p[:, d])

    for epoch in range(cfg.epochs):
        net.train()
        perm = torch.randperm(len(x_tr), generator=gen)
        for i in range(0, len(x_tr), cfg.batch):
            j = perm[i : i + cfg.batch]
            pred = predict(x_tr[j], p_tr[j], None if h_tr is None else h_tr[j])
            loss = (pred - p_tr[j, :d]).pow(2).sum(-1).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
        if epoch % 5 == 4 or epoch == cfg.epochs - 1:
            net.eval()
            with torch.no_grad():
                e = predict(x_va, p_va, h_va) - p_va[:, :d]
                rms = float(e[:, :2].pow(2).sum(-1).mean().sqrt())
                rms_z = float(e[:, 2].pow(2).mean().sqrt()) if three_d else math.nan
            history.append(
                {"epoch": epoch + 1, "val_rms_m": rms, "val_rms_z_m": rms_z, "seconds": time.perf_counter() - t1}
            )
            z_note = f", z {100 * rms_z:.1f} cm" if three_d else ""
            log(f"epoch {epoch + 1}: validation RMS {100 * rms:.1f} cm{z_note} ({time.perf_counter() - t1:.0f} s)")
    summary = {
        "parameters": sum(p.numel() for p in net.parameters()),
        "simulate_seconds": t_data,
        "train_seconds": time.perf_counter() - t1,
        "history": history,
        "torch_threads": torch.get_num_threads(),
        "centre_m": frame.centre.tolist(),
        "half_span_m": frame.half,
    }
    if three_d:
        summary |= {"height_centre_m": frame.z_centre, "height_half_span_m": frame.z_half}
    return net.eval(), summary


def save(net: DemodMLP, cfg: DemodNetConfig, summary: dict, out: str | Path) -> Path:
    from safetensors.torch import save_file

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    save_file({k: v.contiguous() for k, v in net.state_dict().items()}, str(out / "model.safetensors"))
    meta = {"format": "rotorloc.demod_net/1", "config": asdict(cfg), "room_3d": net.height, "summary": summary}
    (out / "model.json").write_text(json.dumps(meta, indent=1))
    return out


class DemodNetEstimator:
    """The `models.harness.Estimator`: demodulate with the measured phases, then the MLP. A
    3-D model (trained in a 3-D room) gives (x, y, z) and takes the flight controller's height
    (`height_prior_m`, as the companion passes the physics localizer's; without it the network
    is told it has none)."""

    name = "demod-net"

    def __init__(self, net: DemodMLP, scene: Scene, frame: _Frame, modulation: str) -> None:
        if net.height != scene.room.is_3d:
            trained, given = ("a 3-D", "a 2-D") if net.height else ("a 2-D", "a 3-D")
            raise ValueError(f"demod-net: trained in {trained} room, asked to localize in {given} one")
        self.net, self.demod = net.eval(), RotorDemodulator(scene)
        self.modulation = modulation  # the one it was trained on (its features need it)
        self.frame = frame

    @torch.no_grad()
    def estimate(
        self,
        signals: torch.Tensor,
        phases: torch.Tensor,
        azimuth_rad: torch.Tensor,
        height_prior_m: torch.Tensor | None = None,
    ) -> Estimate:
        b = signals.shape[0]
        feats = flat_features(self.demod.features(signals, phases.expand(b, *phases.shape[-2:])))
        az = azimuth_rad.float().reshape(b)
        h = None
        if self.net.height:
            nan = torch.full((b,), math.nan, device=feats.device)
            prior = nan if height_prior_m is None else torch.as_tensor(height_prior_m, device=feats.device)
            h = height_input(prior.float().reshape(-1).expand(b), self.frame.z_centre, self.frame.z_half)
        pos = self.frame.position(self.net(feats, az, h), az)
        return Estimate(pos, None, torch.ones(b, dtype=torch.bool))

    @classmethod
    def load(cls, directory: str | Path | None = None, scene: Scene | None = None) -> DemodNetEstimator:
        """The model in `directory` (default: the shipped one for the scene's room, 2-D or 3-D)."""
        from safetensors.torch import load_file

        scene = scene or Scene()
        d = Path(directory) if directory is not None else (SHIPPED_DIR_3D if scene.room.is_3d else SHIPPED_DIR)
        meta_path = d / "model.json"
        if not meta_path.exists():
            raise FileNotFoundError(f"{meta_path}: no demod-net model (train one: rotorloc eval demod-train)")
        meta = json.loads(meta_path.read_text())
        if meta.get("format") != "rotorloc.demod_net/1":
            raise ValueError(f"{meta_path}: format {meta.get('format')!r}, expected 'rotorloc.demod_net/1'")
        c = meta["config"]
        cfg = DemodNetConfig(
            **{**c, "snr_range_db": tuple(c["snr_range_db"]), "height_m": tuple(c.get("height_m", (1.0, 2.0)))}
        )
        state = load_file(str(d / "model.safetensors"))
        net = DemodMLP(state["feat_mean"].shape[0], cfg, height=bool(meta.get("room_3d", False)))
        net.load_state_dict(state)
        s = meta["summary"]
        frame = _Frame(
            torch.tensor(s["centre_m"], dtype=torch.float32),
            s["half_span_m"],
            s.get("height_centre_m", math.nan),
            s.get("height_half_span_m", math.nan),
        )
        return cls(net, scene, frame, cfg.modulation)
