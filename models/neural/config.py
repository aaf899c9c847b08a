"""Configuration dataclasses of the neural localizer and its training, and their TOML files.

Every hyper-parameter lives here with its default and unit; `configs/train/*.toml` only
override fields. Two named network sizes: `paper` (34.4 M parameters, paper §VIII-A, for a
GPU) and `small` (≈ 1 M, trainable on a laptop CPU).
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rotorloc.sim.config_types import check_value
from rotorloc.sim.constants import PERIOD_REVS, PERIOD_SAMPLES, WINDOW_SAMPLES


@dataclass(frozen=True)
class NetConfig:
    """Sizes of the localizer (paper §IV-A; code defaults where the paper is silent)."""

    n_mics: int = 8
    n_rotors: int = 4
    n_fft: int = 128  # 128 samples = one revolution: the source harmonics fall on bins 1, 2, 4, 6
    hop: int = 64
    win_length: int = 128
    freq_bins: int | None = 12  # keep the lowest bins (the sound is band-limited); None: all
    conv_kernel: tuple[int, int, int] = (3, 3, 2)  # = stride, over (frequency, frame, mic/rotor)
    d_model: int = 96  # token width after the Conv3d (paper: 1024)
    n_heads: int = 4
    ff_dim: int = 192  # Transformer feed-forward width (paper: hidden 1024)
    signal_layers: int = 2  # encoder of the microphone branch
    phase_layers: int = 1  # encoder of the rotor-phase twin branch
    fusion_layers: int = 1  # encoder after concatenation (paper: 3)
    azimuth_hidden: tuple[int, ...] = (48, 96)  # MLP (cos α, sin α) → … → d (paper: 256, 512)
    dropout: float = 0.0
    use_phase_branch: bool = True
    # How the rotor phases enter their branch. () — the paper: the STFT of φ_r in radians.
    # (k, …): the STFT of cos kφ_r and sin kφ_r for each k (2R·len(k) channels, (cos, sin)
    # pairs adjacent so that the Conv3d's channel stride 2 takes one pair). The sound depends
    # on φ only through exp(i 2h φ), 2h = 1, 2, 4, 6 (sim.constants.HARMONICS), and a measured
    # rotor constant is known only mod 2π: radians put a 2π jump where the physics has none.
    phase_harmonics: tuple[int, ...] = ()
    # Remove the rotors' common constant exactly before the network (network.align_common):
    # c̄ = circular mean over rotors of (measured − plan) phase; the signal's band around
    # each source harmonic 2h is rotated by e^{−i2h c̄} and c̄ taken off the phases. The
    # network then sees only the rotors' constants relative to each other. Needs the plan.
    align_common_offset: bool = False
    source_orders: tuple[int, ...] = (1, 2, 4, 6)  # 2h of sim.constants.HARMONICS
    period_revs: int = PERIOD_REVS  # revolutions per period: harmonic 2h sits on bin 2h·period_revs
    # Not in the paper, both needed to learn on a CPU budget (see network.py):
    standardize_inputs: bool = True  # running per-element standardisation of the STFT features
    body_frame_output: bool = True  # head predicts the body-frame offset, rotated by α
    signal_samples: int = WINDOW_SAMPLES  # window length (model rate)
    phase_samples: int = PERIOD_SAMPLES  # rotor phase samples per period
    # Relative units (paper): position_m = origin_m + span_m · output; set from the scene grid.
    origin_m: tuple[float, float] = (0.93, 0.93)
    span_m: float = 3.14
    # 3-D rooms (set by `train.resolve_config` from a scene with a floor and a ceiling): a third
    # output, the height z = z_origin_m + z_span_m · output (its own origin and span: the
    # allowed heights are not the plan's), and the flight controller's (barometric) height
    # as two more inputs of the azimuth MLP (`network.height_input`: standardised like the
    # output, and a flag, 1 where it is known). Along z the floor's and the ceiling's images
    # trade places about mid-height, a twin the audio alone often cannot tell apart.
    height_output: bool = False
    z_origin_m: float = 0.0
    z_span_m: float = 1.0


NET_PRESETS: dict[str, NetConfig] = {
    "small": NetConfig(),
    # Paper §VIII-A and the authors' code: STFT n_fft 400 / hop 100 / window 20, Conv3d
    # (3,3,2) → 1024 channels, 3-layer fusion encoder with hidden 1024 (token and feed-forward
    # width). 34.4 M parameters; REFERENCE.md's ≈ 38 M is the authors' code, whose remaining
    # widths the paper does not give (a feed-forward width of 1280 would reach 37.5 M).
    "paper": NetConfig(
        n_fft=400,
        hop=100,
        win_length=20,
        freq_bins=None,
        d_model=1024,
        n_heads=8,
        ff_dim=1024,
        signal_layers=1,
        phase_layers=1,
        fusion_layers=3,
        azimuth_hidden=(256, 512),
    ),
    "tiny": NetConfig(
        d_model=32,
        n_heads=2,
        ff_dim=64,
        signal_layers=1,
        phase_layers=1,
        fusion_layers=1,
        azimuth_hidden=(16, 32),
    ),  # tests only
}


@dataclass(frozen=True)
class TrainConfig:
    """One training run: data, schedule (paper §VI-C), optimiser, penalties, noise."""

    name: str = "small"
    net: NetConfig = field(default_factory=NetConfig)
    scene: str = "reference"  # a `sim.config.load_scene` name or TOML path
    source: str = "simulate"  # "simulate" (fresh poses each step) or "hdf5" (phases fixed)
    dataset_path: str | None = None  # for source = "hdf5": a `rotorloc sim dataset` file
    n_side: int = 63  # position grid (paper: 63 × 63); split by position
    margin_m: float = 0.93
    split_fractions: tuple[float, float, float] = (0.8, 0.1, 0.1)
    split_seed: int = 0
    batch_size: int = 50  # global, split across DDP ranks (paper: 50)
    steps_per_epoch: int = 4064  # paper: 0.8 · 254,016 / 50
    # Not in the paper: the network alone first, on the initial plan, so that the phases'
    # gradients come from a network that already localizes (0 = the paper's schedule).
    warmup_epochs: int = 0
    # Paper schedule: 4 × 25 single-rotor epochs, 25 joint, 35 with the phases frozen.
    rotor_cycle_epochs: int = 25
    joint_epochs: int = 25
    frozen_epochs: int = 35
    aggregate_epochs: int = 0  # then train through the geometric median (paper §VII)
    aggregate_azimuths: int = 8  # J windows per position in that stage
    network_lr: float = 1e-5  # paper
    phase_lr: float = 1e-3  # paper
    phase_lr_halving_epochs: int = 20  # halve every 20 epochs from the joint stage (paper)
    n_harmonics: int = 10  # K (paper)
    init_modulation: str = "offset"  # preset whose β (and offsets) start the plan; "zero"
    penalty_scale: float = 1e-4  # × the paper-weighted ℓ_phys: β in rad/s makes it O(10²)
    sensor_snr_db: tuple[float, float] | None = None  # uniform range per window; None = none
    phase_snr_db: tuple[float, float] | None = None
    # Noise curriculum (not in the paper): the sensor-SNR range starts `sensor_snr_ramp_db`
    # higher and comes down linearly to `sensor_snr_db` over the first `sensor_snr_ramp_epochs`.
    sensor_snr_ramp_epochs: int = 0
    sensor_snr_ramp_db: float = 0.0
    # Add a per-rotor constant uniform on [−π, π) to every window's phases (simulated and seen):
    # real shaft angles are not aligned, and the companion measures each rotor's constant.
    random_rotor_offsets: bool = False
    # …as a common constant U[−π, π) plus per-rotor U[−spread, spread] (π: independent rotors)
    rotor_offset_spread_rad: float = math.pi
    # Keep Σ_k β_rk² equal over rotors (plan_param.equalize_rates_): one hover-rate
    # correction for all rotors, so that their constants do not drift apart in flight.
    equal_rotor_rates: bool = False
    # Start from another run's network and phase plan (not its optimizer): a run directory,
    # relative to the working directory. Its network config must equal `net`.
    init_from: str | None = None
    seed: int = 0
    # 3-D scenes only: training heights, uniform (None: the ML's allowed heights, its
    # `vertical_margin_m` from the floor and the ceiling); the barometer input of each window
    # is the truth + U[±prior_bias_m] + N(0, prior_noise_m²), left out (flag 0) in a fraction
    # `prior_missing` of them — the demod-net's augmentation (models/physics/demod_net.py).
    height_m: tuple[float, float] | None = None
    prior_bias_m: float = 0.3
    prior_noise_m: float = 0.05
    prior_missing: float = 0.2
    val_windows: int = 128  # validation windows (fixed poses of the val positions)
    val_every_epochs: int = 1
    checkpoint_every_epochs: int = 1
    threads: int | None = None  # torch.set_num_threads; None = leave as is

    @property
    def total_epochs(self) -> int:
        return (
            self.warmup_epochs
            + self.net.n_rotors * self.rotor_cycle_epochs
            + self.joint_epochs
            + self.frozen_epochs
            + self.aggregate_epochs
        )

    def to_dict(self) -> dict[str, Any]:
        return _jsonable(dataclasses.asdict(self))


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    return value


def _build(cls: type, data: dict[str, Any], base: Any, where: str) -> Any:
    """`base` with the keys of `data` replaced, each checked against its field's type."""
    names = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(names))
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {unknown}; valid keys: {sorted(names)}")
    hints = typing.get_type_hints(cls)
    values = {}
    for key, value in data.items():
        if isinstance(value, str) and value.lower() in ("inf", "+inf"):
            value = math.inf
        elif isinstance(value, list):
            value = [math.inf if isinstance(v, str) and v.lower() in ("inf", "+inf") else v for v in value]
        values[key] = check_value(value, hints[key], f"{where}: {key}")
    return dataclasses.replace(base, **values)


def net_config_from_dict(data: dict[str, Any], where: str = "net") -> NetConfig:
    """NetConfig from a mapping; an optional `preset` key names the base size."""
    data = dict(data)
    preset = data.pop("preset", "small")
    if preset not in NET_PRESETS:
        raise ValueError(f"{where}: unknown net preset {preset!r}; choose one of {sorted(NET_PRESETS)}")
    return _build(NetConfig, data, NET_PRESETS[preset], where)


def train_config_from_dict(data: dict[str, Any], where: str = "config") -> TrainConfig:
    """TrainConfig from a mapping with an optional `[net]` table (see `configs/train/`)."""
    data = dict(data)
    net = net_config_from_dict(data.pop("net", {}), f"{where} [net]")
    for key in ("sensor_snr_db", "phase_snr_db", "height_m"):
        value = data.get(key)
        if value is not None and (not isinstance(value, (list, tuple)) or len(value) != 2):
            raise ValueError(f"{where}: {key} must be [low, high] or absent, got {value!r}")
    return _build(TrainConfig, data, TrainConfig(net=net), where)


def load_train_config(path: str | Path) -> TrainConfig:
    """Read a training TOML file; unknown keys are errors (they would be silently ignored)."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"training config {path} does not exist (see configs/train/)")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{path}: not valid TOML ({exc})") from None
    return train_config_from_dict(data, str(path))
