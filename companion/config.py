"""The companion's configuration: one TOML file, one dataclass per section.

Every key is checked against its dataclass: an unknown key, a wrong type or a value out of
range raises `ConfigError` naming the field as `section.key` (e.g. `audio.rate_hz`). The
example with every default is `companion/data/companion.toml`.
"""

from __future__ import annotations

import json
import math
import tomllib
import typing
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from rotorloc.companion.mavlink.link import LinkConfig
from rotorloc.companion.mavlink.urls import parse_url
from rotorloc.sim.config_types import FieldTypeError, check_value


class ConfigError(ValueError):
    """A configuration value that cannot be used; the message names `section.key`."""


@dataclass
class AudioConfig:
    source: str = "portaudio"  # "portaudio" (sounddevice) | "inprocess" (simulation only)
    device: str | int | None = None  # PortAudio device name (substring) or index; None: default
    host_api: str | None = None  # e.g. "JACK", "ALSA": restrict the device search to it
    channel_map: list[int] = field(default_factory=lambda: list(range(8)))  # mic m ← channel
    rate_hz: float = 48000.0  # device rate; resampled to the model rate
    block_frames: int = 1024
    ring_seconds: float = 8.0
    alsa_config: str | None = None  # ALSA_CONFIG_PATH set before PortAudio loads (tests)
    stall_timeout_s: float = 1.0  # no audio this long → device lost, reopen
    reopen_backoff_s: float = 0.5
    device_call_timeout_s: float = 3.0  # a device start/stop (in its thread) taking longer: failed
    gap_tolerance_frames: int = 64  # timestamp jump beyond this → a gap
    # Raw-sample checks of each window (companion.windows.check_capture), before any estimator.
    full_scale: float = 1.0  # the device's largest sample magnitude (PortAudio float32: 1.0)
    clip_level: float = 0.99  # |x| ≥ this × full_scale counts as a clipped sample
    max_clipped_fraction: float = 0.001  # more clipped samples than this in a channel: refused
    max_dc_fraction: float = 0.1  # a channel's mean beyond this × full_scale: DC offset/saturation


@dataclass
class ModulationConfig:
    plan: str = "preset:slow_sine"  # "preset:NAME" or a plan file (sim.phase_plan JSON)
    enabled: bool = True
    require_armed: bool = True
    min_altitude_m: float = 0.3  # allowed band of height above the local origin
    max_altitude_m: float = 3.0
    max_speed_m_s: float = 0.5  # "hovering": horizontal speed below this
    telemetry_timeout_s: float = 0.5  # rotor phase telemetry older than this → fault
    start_lead_s: float = 0.3  # plan start at least this far in the future (FC time)
    retry_after_fault_s: float = 2.0  # wait this long after a fault before modulating again
    plan_id: int = 1


@dataclass
class LocalizerConfig:
    estimator: str = "physics"  # name in models.estimators
    checkpoint: str | None = None  # for estimators that load weights
    scene: str = "reference"  # sim.config.load_scene name or TOML path (geometry, model rate)
    calibration: str | None = None  # `rotorloc calibrate`'s JSON: localize on the calibrated airframe and room
    aggregate_max_age_s: float = 4.0  # aggregate windows this recent
    aggregate_min_windows: int = 3
    aggregate_max_windows: int = 16
    aggregate_odometry: bool = True  # older windows moved by the FC's local position since (aggregate.py)
    min_azimuth_spread_deg: float = 0.0  # health: require windows spanning this many degrees
    max_spread_m: float = 0.5  # health: robust spread of the aggregated windows
    single_window_sigma_m: float = 0.15  # per-window standard deviation where the estimator gives no covariance
    aggregate_sigma_floor_m: float = 0.005  # an estimator's per-window covariance trusted down to this σ
    max_yaw_rate_deg_s: float = 60.0  # windows turning faster than this are discarded
    alignment_tolerance_s: float = 0.002  # audio-to-telemetry alignment the windows accept
    track_max_age_s: float = 1.5  # behind: refine from the last estimate this recent (0: always search)
    height_prior: bool = True  # 3-D rooms: a full search looks around the barometer's height (height_prior.py)
    height_gate_m: float = 0.5  # … and an estimate this far from it is not published (0: no gate)
    height_follow_s: float = 30.0  # … whose offset follows the accepted estimates this slowly
    height_prior_sigma_m: float = 0.3  # … its σ before that (the barometer's offset indoors)
    height_learnt_sigma_m: float = 0.1  # … and once it has followed them
    # with a calibration: follow its drift in flight (models.physics.drift_estimator; physics, 2-D room)
    drift_tracking: bool = True


@dataclass
class PublishConfig:
    room_x_heading_deg: float = 90.0  # heading (clockwise from north) of the room's +x axis
    origin_ned_m: list[float] = field(default_factory=lambda: [0.0, 0.0])  # room (0,0) in NED
    statustext: bool = True
    z_variance_m2: float = 100.0  # sent with a 2-D localizer's fix, whose z is the FC's own (publisher.py)
    # An estimate older than this at send time (FC now − its sample time) is never sent: EKF2
    # drops observations older than EKF2_DELAY_MAX (firmware_params/ekf2_vision.params; a test keeps them equal).
    max_estimate_age_s: float = 0.6
    # Until PX4's TIMESYNC filter has converged it stamps an estimate on arrival, fused as if it
    # had no age (EKF2_EV_DELAY 0): held until then (companion/mavlink/fc_timesync.py). Off only
    # where PX4 can never sync (a router's round trips over its 10 ms gate) and EKF2_EV_DELAY
    # is set to the estimates' latency instead.
    hold_until_fc_synced: bool = True


@dataclass
class LogConfig:
    level: str = "INFO"
    json: bool = True


@dataclass
class ViewConfig:
    mode: str = "none"  # none | spawn | web | save
    path: str | None = None  # the .rrd for mode = "save"
    web_port: int = 9090
    audio_every: int = 4  # log the waveforms of every n-th window
    recording_id: str | None = None  # rerun recording id (default: a fresh one); one id merges streams


@dataclass
class SchedConfig:
    """CPU shares on a loaded machine. The daemon (link, capture, commander: the
    real-time parts) asks for `nice`; the estimator's worker process then drops to
    `estimator_nice`, so a slow window never delays a heartbeat or a STOP. A negative nice
    needs CAP_SYS_NICE (systemd: Nice= or AmbientCapabilities=CAP_SYS_NICE); without it the
    daemon says so and runs at the priority it got."""

    nice: int = -5
    estimator_nice: int = 0


@dataclass
class CompanionConfig:
    link: LinkConfig
    audio: AudioConfig = field(default_factory=AudioConfig)
    modulation: ModulationConfig = field(default_factory=ModulationConfig)
    localizer: LocalizerConfig = field(default_factory=LocalizerConfig)
    publish: PublishConfig = field(default_factory=PublishConfig)
    log: LogConfig = field(default_factory=LogConfig)
    view: ViewConfig = field(default_factory=ViewConfig)
    sched: SchedConfig = field(default_factory=SchedConfig)


_SECTIONS = {
    "link": LinkConfig,
    "audio": AudioConfig,
    "modulation": ModulationConfig,
    "localizer": LocalizerConfig,
    "publish": PublishConfig,
    "log": LogConfig,
    "view": ViewConfig,
    "sched": SchedConfig,
}


def _check_type(value: Any, hint: Any, where: str) -> Any:
    try:
        return check_value(value, hint, where)
    except FieldTypeError as exc:
        raise ConfigError(str(exc)) from None


def _build(cls: type, data: Any, section: str) -> Any:
    if not isinstance(data, dict):
        raise ConfigError(f"[{section}]: expected a table, got {data!r}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(f"{section}.{unknown[0]}: unknown key (known: {', '.join(sorted(names))})")
    kwargs = {k: _check_type(v, hints[k], f"{section}.{k}") for k, v in data.items()}
    try:
        return cls(**kwargs)
    except TypeError as exc:
        raise ConfigError(f"[{section}]: {exc}") from None
    except ValueError as exc:
        msg = str(exc)
        raise ConfigError(msg if msg.startswith(section) else f"{section}.{msg}") from None


def _positive(section: str, obj: Any, *names: str) -> None:
    for n in names:
        v = getattr(obj, n)
        if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
            raise ConfigError(f"{section}.{n} must be a positive number, got {v!r}")


def validate(cfg: CompanionConfig) -> CompanionConfig:
    """Cross-field and range checks; raises ConfigError naming the field."""
    a = cfg.audio
    if a.source not in ("portaudio", "inprocess"):
        raise ConfigError(f"audio.source must be 'portaudio' or 'inprocess', got {a.source!r}")
    _positive("audio", a, "rate_hz", "block_frames", "ring_seconds", "stall_timeout_s", "device_call_timeout_s")
    _positive("audio", a, "full_scale", "clip_level", "max_clipped_fraction", "max_dc_fraction")
    if not a.channel_map or min(a.channel_map) < 0 or len(set(a.channel_map)) != len(a.channel_map):
        raise ConfigError(f"audio.channel_map must list distinct channel indices ≥ 0, got {a.channel_map}")
    m = cfg.modulation
    _positive("modulation", m, "telemetry_timeout_s", "start_lead_s")
    if not m.min_altitude_m < m.max_altitude_m:
        raise ConfigError(
            f"modulation.min_altitude_m ({m.min_altitude_m}) must be below "
            f"modulation.max_altitude_m ({m.max_altitude_m})"
        )
    if not (m.plan.startswith("preset:") or m.plan.endswith(".json")):
        raise ConfigError(f"modulation.plan must be 'preset:NAME' or a plan .json file, got {m.plan!r}")
    if not 1 <= m.plan_id <= 65535:
        raise ConfigError(f"modulation.plan_id must be 1..65535, got {m.plan_id}")
    loc = cfg.localizer
    _positive(
        "localizer",
        loc,
        "aggregate_max_age_s",
        "aggregate_min_windows",
        "aggregate_max_windows",
        "single_window_sigma_m",
        "aggregate_sigma_floor_m",
        "max_spread_m",
        "height_follow_s",
        "height_prior_sigma_m",
        "height_learnt_sigma_m",
    )
    if not loc.height_gate_m >= 0:
        raise ConfigError(f"localizer.height_gate_m must be ≥ 0, got {loc.height_gate_m}")
    if loc.aggregate_min_windows > loc.aggregate_max_windows:
        raise ConfigError("localizer.aggregate_min_windows must be ≤ localizer.aggregate_max_windows")
    _positive("publish", cfg.publish, "max_estimate_age_s")
    if len(cfg.publish.origin_ned_m) != 2:
        raise ConfigError(f"publish.origin_ned_m must be [north, east], got {cfg.publish.origin_ned_m}")
    if cfg.log.level.upper() not in ("DEBUG", "INFO", "WARNING", "ERROR"):
        raise ConfigError(f"log.level must be DEBUG, INFO, WARNING or ERROR, got {cfg.log.level!r}")
    for name in ("nice", "estimator_nice"):
        if not -20 <= getattr(cfg.sched, name) <= 19:
            raise ConfigError(f"sched.{name} must be -20..19, got {getattr(cfg.sched, name)}")
    v = cfg.view
    if v.mode not in ("none", "spawn", "web", "save"):
        raise ConfigError(f"view.mode must be none, spawn, web or save, got {v.mode!r}")
    if v.mode == "save" and not v.path:
        raise ConfigError("view.path is required when view.mode = 'save'")
    return cfg


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(v) if math.isfinite(v) else ("nan" if v != v else ("inf" if v > 0 else "-inf"))
    if isinstance(v, str):
        return json.dumps(v)  # a TOML basic string: the same escapes
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} {v!r} as TOML")


def config_to_toml(cfg: CompanionConfig) -> str:
    """The configuration as a TOML file `load_config` reads back to an equal config (None
    values are left out: they are the defaults)."""
    lines = []
    for name in _SECTIONS:
        lines.append(f"[{name}]")
        for f in fields(getattr(cfg, name)):
            v = getattr(getattr(cfg, name), f.name)
            if v is not None:
                lines.append(f"{f.name} = {_toml_value(v)}")
    return "\n".join(lines) + "\n"


def config_from_dict(data: dict[str, Any], base_dir: Path | None = None) -> CompanionConfig:
    """Build and validate; relative file paths are taken relative to `base_dir`."""
    unknown = sorted(set(data) - set(_SECTIONS))
    if unknown:
        raise ConfigError(f"[{unknown[0]}]: unknown section (known: {', '.join(_SECTIONS)})")
    if "link" not in data or "url" not in data.get("link", {}):
        raise ConfigError('link.url is required, e.g. url = "udpout://127.0.0.1:14580"')
    url = _check_type(data["link"]["url"], str, "link.url")
    try:
        parse_url(url)
    except ValueError as exc:
        raise ConfigError(f"link.url: {exc}") from None
    parts = {name: _build(cls, data.get(name, {}), name) for name, cls in _SECTIONS.items()}
    cfg = CompanionConfig(**parts)
    if base_dir is not None:

        def rel(p: str | None) -> str | None:
            return p if p is None or Path(p).is_absolute() else str(base_dir / p)

        if cfg.modulation.plan.endswith(".json"):
            cfg.modulation.plan = rel(cfg.modulation.plan)
        if cfg.localizer.checkpoint:
            cfg.localizer.checkpoint = rel(cfg.localizer.checkpoint)
        if cfg.localizer.calibration:
            cfg.localizer.calibration = rel(cfg.localizer.calibration)
    return validate(cfg)


def load_config(path: str | Path) -> CompanionConfig:
    """Read and validate a companion TOML file."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"companion config not found: {path}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    return config_from_dict(data, path.parent)
