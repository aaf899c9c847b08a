"""The localization network of paper §IV-A and its rotor-phase twin branch (§VI-C).

    signals (B, M, T) ─ STFT → (log-magnitude, phase) per mic ─ + time & mic embeddings
        ─ Conv3d, kernel = stride (3, 3, 2) ─ Transformer encoder ─────────────┐
    azimuth α (B,) ─ (cos α, sin α) ─ MLP ─────────────────────────────────────┤ concat
    phases (B, R, N) ─ STFT → (log-magnitude, phase) per rotor ─ + time & rotor ├─ MLP ─ encoder
        embeddings ─ Conv3d ─ Transformer encoder ─────────────────────────────┘   ─ mean ─ linear
                                                                            → (x, y) relative units

The STFT phase enters as (cos, sin): the angle itself jumps by 2π at the branch cut. The
window is normalised by its RMS over all microphones so the network sees level
ratios between microphones, not the room's overall gain.
"""

from __future__ import annotations

import torch
from rotorloc.models.neural.config import NetConfig
from torch import nn

FEATURES = 3  # log-magnitude, cos(phase), sin(phase)
RMS_FLOOR = 1e-8


def stft_features(x: torch.Tensor, cfg: NetConfig) -> torch.Tensor:
    """x (B, C, T) → (B, 3, F, frames, C): log(1 + |X|), cos ∠X, sin ∠X per channel C."""
    b, c, t = x.shape
    window = torch.hann_window(cfg.win_length, dtype=x.dtype, device=x.device)
    spec = torch.stft(
        x.reshape(b * c, t),
        cfg.n_fft,
        cfg.hop,
        cfg.win_length,
        window,
        center=True,
        return_complex=True,
    )  # (B·C, F, frames)
    if cfg.freq_bins is not None:
        spec = spec[:, : cfg.freq_bins]
    mag = spec.abs()
    # ∠X as a unit phasor; where |X| ≈ 0 the phase is undefined and the phasor fades to 0.
    phasor = spec / (mag + 1e-6)
    feats = torch.stack([torch.log1p(mag), phasor.real, phasor.imag], 1)  # (B·C, 3, F, frames)
    f, n_frames = feats.shape[-2:]
    return feats.reshape(b, c, FEATURES, f, n_frames).permute(0, 2, 3, 4, 1)  # (B, 3, F, frames, C)


def stft_shape(cfg: NetConfig, samples: int) -> tuple[int, int]:
    """(frequency bins kept, frames) of `stft_features` for `samples` input samples."""
    bins = cfg.n_fft // 2 + 1 if cfg.freq_bins is None else min(cfg.freq_bins, cfg.n_fft // 2 + 1)
    return bins, 1 + samples // cfg.hop


def phase_channels(phases: torch.Tensor, harmonics: tuple[int, ...]) -> torch.Tensor:
    """phases (B, R, N) rad → the phase branch's channels: the radians themselves when
    `harmonics` is empty (paper), else (B, R·2K, N) = cos kφ_r, sin kφ_r, pairs adjacent."""
    if not harmonics:
        return phases
    k = torch.as_tensor(harmonics, dtype=phases.dtype, device=phases.device)
    arg = phases[:, :, None, :] * k[:, None]  # (B, R, K, N)
    pairs = torch.stack([torch.cos(arg), torch.sin(arg)], 3)  # (B, R, K, 2, N)
    return pairs.reshape(phases.shape[0], -1, phases.shape[-1])


def common_offset(phases: torch.Tensor, reference: torch.Tensor) -> torch.Tensor:
    """(B,) circular mean over rotors of each rotor's constant (measured − reference), rad."""
    d = phases - reference.to(phases.dtype)  # (B, R, N)
    c = torch.atan2(torch.sin(d).mean(-1), torch.cos(d).mean(-1))  # (B, R)
    return torch.atan2(torch.sin(c).sum(-1), torch.cos(c).sum(-1))


def rotate_harmonics(signals: torch.Tensor, angle: torch.Tensor, cfg: NetConfig) -> torch.Tensor:
    """Each bin of the period-periodic window multiplied by e^{−i·2h·angle} of its nearest
    source harmonic 2h (bin 2h·period_revs): the sound of shaft angles θ_r − angle, exact
    while the harmonics' modulation bands do not overlap. signals (B, M, T), angle (B,)."""
    n, t = cfg.phase_samples, signals.shape[-1]
    spec = torch.fft.rfft(signals[..., :n], dim=-1)  # (B, M, n/2+1)
    orders = torch.as_tensor(cfg.source_orders, dtype=signals.dtype, device=signals.device)
    q = torch.arange(spec.shape[-1], device=signals.device, dtype=signals.dtype)
    nearest = (q[:, None] - orders[None] * cfg.period_revs).abs().argmin(-1)  # (Q,)
    rot = torch.polar(torch.ones_like(angle)[:, None], -orders[nearest][None] * angle[:, None])  # (B, Q)
    out = torch.fft.irfft(spec * rot[:, None, :], n=n, dim=-1)
    return out[..., torch.arange(t, device=signals.device) % n]


def encoder(cfg: NetConfig, layers: int) -> nn.TransformerEncoder:
    layer = nn.TransformerEncoderLayer(
        cfg.d_model, cfg.n_heads, cfg.ff_dim, cfg.dropout, batch_first=True, norm_first=True
    )
    return nn.TransformerEncoder(layer, layers, enable_nested_tensor=False)


class RunningStandardizer(nn.Module):
    """(x − μ) / √(σ² + floor²) per element, μ and σ² running averages over training batches.

    The direct sound from the rotors to the ring is the same in every pose (body frame); the
    position lives in the few-percent changes the wall reflections add. Without removing the
    common part, those changes are too small for the network to find (a ridge regression on
    standardised inputs does; the unstandardised network stays at the grid-centre answer).
    """

    def __init__(self, shape: tuple[int, ...], momentum: float = 0.02, floor: float = 1e-2) -> None:
        super().__init__()
        self.momentum, self.floor = momentum, floor
        self.register_buffer("mean", torch.zeros(shape))
        self.register_buffer("var", torch.ones(shape))
        self.register_buffer("batches", torch.zeros((), dtype=torch.long))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.training:
            with torch.no_grad():
                bm, bv = x.mean(0), x.var(0, unbiased=False)
                m = 1.0 if int(self.batches) == 0 else self.momentum
                self.mean += m * (bm - self.mean)
                self.var += m * (bv - self.var)
                self.batches += 1
        return (x - self.mean) / (self.var + self.floor**2).sqrt()


class SpectralBranch(nn.Module):
    """STFT frames of C channels (mics or rotors) + learned time and channel embeddings,
    Conv3d with kernel = stride, Transformer encoder → tokens (B, L, d)."""

    def __init__(self, cfg: NetConfig, channels: int, samples: int, layers: int, standardize: bool) -> None:
        super().__init__()
        self.cfg = cfg
        bins, frames = stft_shape(cfg, samples)
        shape = (FEATURES, bins, frames, channels)
        self.standardize = RunningStandardizer(shape) if standardize else nn.Identity()
        kf, kt, kc = cfg.conv_kernel
        if bins < kf or frames < kt or channels < kc:
            raise ValueError(
                f"STFT grid ({bins} bins, {frames} frames, {channels} channels) is "
                f"smaller than the Conv3d kernel {cfg.conv_kernel}"
            )
        # Embeddings summed to the STFT frames (paper §IV-A): one per frame, one per channel.
        self.time_embedding = nn.Parameter(torch.zeros(1, FEATURES, bins, frames, 1))
        self.channel_embedding = nn.Parameter(torch.zeros(1, FEATURES, bins, 1, channels))
        nn.init.normal_(self.time_embedding, std=0.02)
        nn.init.normal_(self.channel_embedding, std=0.02)
        self.conv = nn.Conv3d(FEATURES, cfg.d_model, cfg.conv_kernel, stride=cfg.conv_kernel)
        self.n_tokens = (bins // kf) * (frames // kt) * (channels // kc)
        self.encoder = encoder(cfg, layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        feats = self.standardize(stft_features(x, self.cfg))  # (B, 3, F, frames, C)
        feats = feats + self.time_embedding + self.channel_embedding
        tokens = self.conv(feats)  # (B, d, F/3, frames/3, C/2)
        tokens = tokens.flatten(2).transpose(1, 2)  # (B, L, d)
        return self.encoder(tokens)  # (B, L, d)


def mlp(sizes: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
        layers.append(nn.Linear(a, b))
        if i < len(sizes) - 2:
            layers.append(nn.GELU())
    return nn.Sequential(*layers)


class Localizer(nn.Module):
    """(signals (B, M, T), phases (B, R, N), azimuth (B,)) → position (B, 2) in relative units;
    with `cfg.height_output` (3-D rooms) also the barometer input and (B, 3) out."""

    def __init__(self, cfg: NetConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.signal_branch = SpectralBranch(
            cfg, cfg.n_mics, cfg.signal_samples, cfg.signal_layers, cfg.standardize_inputs
        )
        # Radians (paper) are not standardised: without phase noise they do not vary between
        # poses. Phasors are (they vary with the rotors' constants).
        phase_channels = cfg.n_rotors * (2 * len(cfg.phase_harmonics) if cfg.phase_harmonics else 1)
        self.phase_branch = (
            SpectralBranch(
                cfg,
                phase_channels,
                cfg.phase_samples,
                cfg.phase_layers,
                cfg.standardize_inputs and bool(cfg.phase_harmonics),
            )
            if cfg.use_phase_branch
            else None
        )
        # (cos α, sin α), in a 3-D room also the barometer's height and its flag (height_input)
        self.azimuth_mlp = mlp([2 + 2 * cfg.height_output, *cfg.azimuth_hidden, cfg.d_model])
        self.fusion_mlp = mlp([cfg.d_model, cfg.ff_dim, cfg.d_model])
        self.fusion = encoder(cfg, cfg.fusion_layers)
        self.norm = nn.LayerNorm(cfg.d_model)
        self.head = nn.Linear(cfg.d_model, 3 if cfg.height_output else 2)

    def forward(
        self,
        signals: torch.Tensor,
        phases: torch.Tensor,
        azimuth_rad: torch.Tensor,
        reference_phases: torch.Tensor | None = None,
        height_in: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """reference_phases (R, N): the plan's noise-free realized phases, needed (and only
        used) with `align_common_offset`. height_in (B, 2): the barometer input of a 3-D
        network (`height_input`; None: no barometer, as flag 0)."""
        cfg = self.cfg
        if height_in is not None and not cfg.height_output:
            raise ValueError("height_in: this network was built for a 2-D room (no height input)")
        if signals.dim() != 3 or signals.shape[1:] != (cfg.n_mics, cfg.signal_samples):
            raise ValueError(f"signals must be (B, {cfg.n_mics}, {cfg.signal_samples}), got {tuple(signals.shape)}")
        if cfg.align_common_offset:
            if reference_phases is None:
                raise ValueError("align_common_offset: pass the plan's realized phases (reference_phases)")
            c = common_offset(phases, reference_phases)  # (B,)
            signals = rotate_harmonics(signals, c.to(signals.dtype), cfg)
            phases = phases - c[:, None, None].to(phases.dtype)
        rms = signals.square().mean(dim=(1, 2), keepdim=True).sqrt().clamp_min(RMS_FLOOR)
        tokens = [self.signal_branch(signals / rms)]  # (B, Ls, d)
        if self.phase_branch is not None:
            if phases.dim() != 3 or phases.shape[1:] != (cfg.n_rotors, cfg.phase_samples):
                raise ValueError(f"phases must be (B, {cfg.n_rotors}, {cfg.phase_samples}), got {tuple(phases.shape)}")
            tokens.append(self.phase_branch(phase_channels(phases, cfg.phase_harmonics)))  # (B, Lp, d)
        az = torch.stack([torch.cos(azimuth_rad), torch.sin(azimuth_rad)], -1).to(signals.dtype)
        if cfg.height_output:
            h = torch.zeros(len(az), 2, dtype=az.dtype, device=az.device) if height_in is None else height_in
            az = torch.cat([az, h.to(az.dtype).reshape(len(az), 2)], -1)  # (B, 4)
        tokens.insert(0, self.azimuth_mlp(az)[:, None, :])  # (B, 1, d)
        x = torch.cat(tokens, 1)  # (B, 1 + Ls + Lp, d)
        x = x + self.fusion_mlp(x)
        x = self.fusion(x)  # (B, L, d)
        out = self.head(self.norm(x.mean(1)))  # (B, 2), 3-D (B, 3)
        if cfg.body_frame_output:
            # The head predicts the offset from the grid centre in the body frame, where the
            # sound field lives; rotating it by the known azimuth gives the room frame.
            c, s = torch.cos(azimuth_rad).to(out.dtype), torch.sin(azimuth_rad).to(out.dtype)
            xy = 0.5 + torch.stack([c * out[:, 0] - s * out[:, 1], s * out[:, 0] + c * out[:, 1]], -1)
            out = xy if not cfg.height_output else torch.cat([xy, 0.5 + out[:, 2:]], -1)
        return out  # (B, 2) room frame, relative units; 3-D (B, 3): z relative to its own span

    def _frame(self, like: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(origin, span) per coordinate of `like` (B, 2) or, 3-D, (B, 3)."""
        cfg = self.cfg
        origin, span = list(cfg.origin_m), [cfg.span_m, cfg.span_m]
        if like.shape[-1] == 3:
            origin, span = origin + [cfg.z_origin_m], span + [cfg.z_span_m]
        elif like.shape[-1] != 2:
            raise ValueError(f"positions must have 2 (x, y) or 3 (x, y, z) columns, got {like.shape[-1]}")
        kw = {"dtype": like.dtype, "device": like.device}
        return torch.tensor(origin, **kw), torch.tensor(span, **kw)

    def to_metres(self, relative: torch.Tensor) -> torch.Tensor:
        """Relative units (paper) → room-frame metres."""
        if relative.shape[-1] == 2:  # the paper's frame, as trained (bitwise as before)
            origin = torch.tensor(self.cfg.origin_m, dtype=relative.dtype, device=relative.device)
            return origin + self.cfg.span_m * relative
        origin, span = self._frame(relative)
        return origin + span * relative

    def to_relative(self, position_m: torch.Tensor) -> torch.Tensor:
        if position_m.shape[-1] == 2:
            origin = torch.tensor(self.cfg.origin_m, dtype=position_m.dtype, device=position_m.device)
            return (position_m - origin) / self.cfg.span_m
        origin, span = self._frame(position_m)
        return (position_m - origin) / span


def height_input(prior_m: torch.Tensor, cfg: NetConfig) -> torch.Tensor:
    """(B, 2): the barometer's height in the output's relative units about the middle of the
    allowed heights, and 1 where it is known (NaN: not known, both inputs 0)."""
    known = torch.isfinite(prior_m)
    w = torch.where(known, (prior_m - cfg.z_origin_m) / cfg.z_span_m - 0.5, 0.0)
    return torch.stack([w, known.to(w.dtype)], -1).float()


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def describe(cfg: NetConfig) -> str:
    bins, frames = stft_shape(cfg, cfg.signal_samples)
    n = count_parameters(Localizer(cfg))
    return f"STFT {bins}×{frames}, d={cfg.d_model}, {n / 1e6:.2f} M parameters"
