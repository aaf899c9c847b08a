"""Recordings: what the companion receives, in one HDF5 file (format `rotorloc-recording`).

A recording holds everything the localizer needs to run again offline (`rotorloc localize`)
and everything a calibration needs (`rotorloc calibrate`), exactly as the daemon received
it: the raw audio at the capture rate with the stamps it was delivered with, every MAVLink
frame from the flight controller with its arrival time, the TIMESYNC exchanges, the phase
plans that ran and, from the simulated world only, the truth.

Format version 1 (all times in seconds; "host" = the companion's monotonic clock, "FC" = the
flight controller's boot clock; datasets grow along their first axis):

    /                       attrs: format = "rotorloc-recording", version = 1,
                            created_utc (ISO 8601), rotorloc_version, config_toml (the
                            companion's configuration as TOML), scene (its localizer scene)
    /audio/samples          (F, M) float32   frames at `rate_hz`, channels in microphone order
                            attrs: rate_hz, channels
    /audio/blocks           (B, 5) float64   one row per delivered block: first frame, frame
                            count, ADC time (host) of the first frame, host time it arrived,
                            flags (bit 0 overflow, bit 1 settling: stamp not trusted yet)
    /mavlink/frames         (K,) vlen uint8  each frame as it came off the link (MAVLink 2)
    /mavlink/host_s         (K,) float64     its arrival time (host)
    /timesync/exchanges     (X, 3) float64   host send, FC stamp, host receive of each round trip
    /plans/json             (P,) vlen str    each plan that was activated (sim.phase_plan JSON)
    /plans/start            (P, 2) float64   its activation FC time and the plan id
    /plans/stop_fc_s        (S,) float64     FC times (from the clock map) a plan was stopped
    /truth/fc_s             (T,) float64     simulated world only: FC time of each sample
    /truth/pose             (T, 4) float64   x, y, z (room frame, m) and azimuth (rad)

Writes happen on the recorder's own thread (the capture callback and the event loop only
append to a queue: nothing on the safety path waits for the disk). The file is in HDF5's
single-writer/multiple-reader mode and flushed every `flush_s`: a crash loses at most that
much, and whatever was flushed stays readable. A write that fails (a full disk) stops the
recording, is logged once and reported by `Recorder.error`; the daemon flies on.
"""

from __future__ import annotations

import datetime
import logging
import queue
import threading
import time
from dataclasses import dataclass
from importlib.metadata import version as _pkg_version
from pathlib import Path

import h5py
import numpy as np

log = logging.getLogger("rotorloc.recording")

FORMAT = "rotorloc-recording"
VERSION = 1
FLAG_OVERFLOW, FLAG_SETTLING = 1, 2
_STOP = object()


class RecordingError(ValueError):
    """A recording that cannot be used; the message names the file and what is wrong."""


def _grow(ds: h5py.Dataset, rows: np.ndarray | list) -> None:
    n = len(rows)
    if n == 0:
        return
    ds.resize(ds.shape[0] + n, axis=0)
    ds[-n:] = rows


class Recorder:
    """Append-only writer of one recording; every `add_*` is thread-safe and returns at once."""

    def __init__(
        self,
        path: str | Path,
        channels: int,
        rate_hz: float,
        config_toml: str = "",
        scene: str = "",
        flush_s: float = 1.0,
    ) -> None:
        self.path = Path(path)
        self.channels, self.rate_hz, self.flush_s = int(channels), float(rate_hz), flush_s
        self.error: str | None = None
        self._frames = 0
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = h5py.File(self.path, "w", libver="latest")
        self._create(config_toml, scene)
        self._f.swmr_mode = True
        self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
        self._thread.start()

    def _create(self, config_toml: str, scene: str) -> None:
        f = self._f
        f.attrs.update(
            format=FORMAT,
            version=VERSION,
            created_utc=datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
            rotorloc_version=_pkg_version("rotorloc"),
            config_toml=config_toml,
            scene=scene,
        )
        m = self.channels
        a = f.create_dataset("audio/samples", (0, m), np.float32, maxshape=(None, m), chunks=(4096, m))
        a.attrs.update(rate_hz=self.rate_hz, channels=m)
        f.create_dataset("audio/blocks", (0, 5), np.float64, maxshape=(None, 5), chunks=(256, 5))
        f.create_dataset("mavlink/frames", (0,), h5py.vlen_dtype(np.uint8), maxshape=(None,), chunks=(1024,))
        f.create_dataset("mavlink/host_s", (0,), np.float64, maxshape=(None,), chunks=(1024,))
        f.create_dataset("timesync/exchanges", (0, 3), np.float64, maxshape=(None, 3), chunks=(256, 3))
        f.create_dataset("plans/json", (0,), h5py.string_dtype(), maxshape=(None,), chunks=(16,))
        f.create_dataset("plans/start", (0, 2), np.float64, maxshape=(None, 2), chunks=(16, 2))
        f.create_dataset("plans/stop_fc_s", (0,), np.float64, maxshape=(None,), chunks=(16,))
        f.create_dataset("truth/fc_s", (0,), np.float64, maxshape=(None,), chunks=(1024,))
        f.create_dataset("truth/pose", (0, 4), np.float64, maxshape=(None, 4), chunks=(1024, 4))

    # --- producers (any thread) -----------------------------------------------------------

    def add_audio(self, block: np.ndarray, adc_time_s: float, host_s: float, overflow: bool, settling: bool) -> None:
        flags = FLAG_OVERFLOW * bool(overflow) | FLAG_SETTLING * bool(settling)
        self._q.put(("audio", np.array(block, dtype=np.float32, copy=True), adc_time_s, host_s, flags))

    def add_mavlink(self, frame: bytes, host_s: float) -> None:
        self._q.put(("mavlink", np.frombuffer(bytes(frame), np.uint8), host_s))

    def add_timesync(self, local_send_s: float, fc_s: float, local_recv_s: float) -> None:
        self._q.put(("timesync", (local_send_s, fc_s, local_recv_s)))

    def add_plan(self, plan_json: str, start_fc_s: float, plan_id: int) -> None:
        self._q.put(("plan", plan_json, (start_fc_s, float(plan_id))))

    def add_plan_stop(self, fc_s: float) -> None:
        self._q.put(("stop", fc_s))

    def add_truth(self, fc_s: float, pose: np.ndarray) -> None:
        self._q.put(("truth", fc_s, np.asarray(pose, dtype=np.float64).reshape(4)))

    def close(self, timeout_s: float = 10.0) -> None:
        """Write what is queued, close the file; raises nothing (see `error`)."""
        self._q.put(_STOP)
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            self._fail(f"recorder did not finish writing within {timeout_s:.0f} s")

    # --- the writer thread ----------------------------------------------------------------

    def _fail(self, why: str) -> None:
        if self.error is None:
            self.error = why
            log.error("recording %s stopped: %s", self.path, why)

    def _run(self) -> None:
        last_flush = time.monotonic()
        done = False
        while not done:
            batch = [self._q.get()]
            try:
                while len(batch) < 4096:
                    batch.append(self._q.get_nowait())
            except queue.Empty:
                pass
            done = batch[-1] is _STOP
            items = [b for b in batch if b is not _STOP]
            if self.error is None:
                try:
                    self._write(items)
                    if done or time.monotonic() - last_flush >= self.flush_s:
                        self._f.flush()
                        last_flush = time.monotonic()
                except Exception as exc:  # ENOSPC comes as OSError; whatever it is, the daemon flies on
                    self._fail(f"write failed: {type(exc).__name__}: {exc}")
        try:
            self._f.close()
        except (OSError, RuntimeError) as exc:
            self._fail(f"close failed: {exc}")

    def _write(self, items: list[tuple]) -> None:
        f = self._f
        by: dict[str, list] = {}
        for it in items:
            by.setdefault(it[0], []).append(it[1:])
        if "audio" in by:
            blocks, rows = [], []
            for block, adc, host, flags in by["audio"]:
                if block.ndim != 2 or block.shape[1] != self.channels:
                    raise ValueError(f"audio block of shape {block.shape}, recording has {self.channels} channels")
                rows.append((self._frames, block.shape[0], adc, host, flags))
                blocks.append(block)
                self._frames += block.shape[0]
            _grow(f["audio/samples"], np.concatenate(blocks))
            _grow(f["audio/blocks"], np.array(rows, dtype=np.float64))
        if "mavlink" in by:
            ds = f["mavlink/frames"]
            n0 = ds.shape[0]
            ds.resize(n0 + len(by["mavlink"]), axis=0)
            for k, (b, _) in enumerate(by["mavlink"]):  # one by one: h5py broadcasts equal-length rows to 2-D
                ds[n0 + k] = b
            _grow(f["mavlink/host_s"], np.array([t for _, t in by["mavlink"]]))
        if "timesync" in by:
            _grow(f["timesync/exchanges"], np.array([e for (e,) in by["timesync"]]))
        if "plan" in by:
            _grow(f["plans/json"], [j for j, _ in by["plan"]])
            _grow(f["plans/start"], np.array([s for _, s in by["plan"]]))
        if "stop" in by:
            _grow(f["plans/stop_fc_s"], np.array([t for (t,) in by["stop"]]))
        if "truth" in by:
            _grow(f["truth/fc_s"], np.array([t for t, _ in by["truth"]]))
            _grow(f["truth/pose"], np.stack([p for _, p in by["truth"]]))


# --- reading ---------------------------------------------------------------------------------

_SHAPES: dict[str, tuple[int | None, ...]] = {
    "audio/samples": (None, None),
    "audio/blocks": (None, 5),
    "mavlink/frames": (None,),
    "mavlink/host_s": (None,),
    "timesync/exchanges": (None, 3),
    "plans/json": (None,),
    "plans/start": (None, 2),
    "plans/stop_fc_s": (None,),
    "truth/fc_s": (None,),
    "truth/pose": (None, 4),
}


@dataclass
class Recording:
    """A recording read whole into memory and checked (`load`)."""

    path: Path
    version: int
    config_toml: str
    scene: str
    rate_hz: float
    samples: np.ndarray  # (F, M) float32
    blocks: np.ndarray  # (B, 5)
    frames: list[bytes]
    frame_host_s: np.ndarray  # (K,)
    timesync: np.ndarray  # (X, 3)
    plans: list[str]
    plan_start: np.ndarray  # (P, 2)
    plan_stop_fc_s: np.ndarray  # (S,)
    truth_fc_s: np.ndarray  # (T,)
    truth_pose: np.ndarray  # (T, 4)

    @property
    def channels(self) -> int:
        return self.samples.shape[1]

    @property
    def duration_s(self) -> float:
        return self.samples.shape[0] / self.rate_hz


def load(path: str | Path) -> Recording:
    """Read and check a recording; `RecordingError` names what is wrong."""
    path = Path(path)
    if not path.is_file():
        raise RecordingError(f"recording {path}: no such file")
    try:
        f = h5py.File(path, "r", swmr=True)
    except OSError as exc:
        raise RecordingError(f"recording {path}: not a readable HDF5 file ({exc})") from None
    with f:
        if f.attrs.get("format") != FORMAT:
            raise RecordingError(f"recording {path}: not a rotorloc recording (format {f.attrs.get('format')!r})")
        ver = int(f.attrs.get("version", -1))
        if ver != VERSION:
            raise RecordingError(f"recording {path}: format version {ver}, this rotorloc reads version {VERSION}")
        data: dict[str, np.ndarray] = {}
        for name, shape in _SHAPES.items():
            if name not in f:
                raise RecordingError(f"recording {path}: dataset /{name} is missing (truncated or not written)")
            ds = f[name]
            rank_ok = len(ds.shape) == len(shape)
            if not rank_ok or any(s is not None and s != d for s, d in zip(shape, ds.shape, strict=True)):
                raise RecordingError(f"recording {path}: /{name} has shape {ds.shape}, expected {shape}")
            data[name] = ds[()]
        rate = float(f["audio/samples"].attrs.get("rate_hz", float("nan")))
        rec = Recording(
            path=path,
            version=ver,
            config_toml=str(f.attrs.get("config_toml", "")),
            scene=str(f.attrs.get("scene", "")),
            rate_hz=rate,
            samples=data["audio/samples"],
            blocks=data["audio/blocks"],
            frames=[bytes(b) for b in data["mavlink/frames"]],
            frame_host_s=data["mavlink/host_s"],
            timesync=data["timesync/exchanges"],
            plans=[p.decode() if isinstance(p, bytes) else str(p) for p in data["plans/json"]],
            plan_start=data["plans/start"],
            plan_stop_fc_s=data["plans/stop_fc_s"],
            truth_fc_s=data["truth/fc_s"],
            truth_pose=data["truth/pose"],
        )
    _check(rec)
    return rec


def _check(r: Recording) -> None:
    where = f"recording {r.path}"
    if not (np.isfinite(r.rate_hz) and r.rate_hz > 0):
        raise RecordingError(f"{where}: audio rate {r.rate_hz} Hz is not a positive number")
    if r.blocks.size:
        first, count = r.blocks[:, 0], r.blocks[:, 1]
        expect = np.concatenate([[0.0], np.cumsum(count)[:-1]])
        if not np.array_equal(first, expect):
            k = int(np.argmax(first != expect))
            raise RecordingError(f"{where}: audio block {k} starts at frame {first[k]:.0f}, expected {expect[k]:.0f}")
        if first[-1] + count[-1] != r.samples.shape[0]:
            raise RecordingError(
                f"{where}: the audio blocks cover {first[-1] + count[-1]:.0f} frames but "
                f"{r.samples.shape[0]} are stored (truncated while writing)"
            )
    elif r.samples.shape[0]:
        raise RecordingError(f"{where}: {r.samples.shape[0]} audio frames but no block stamps")
    if len(r.frames) != len(r.frame_host_s):
        raise RecordingError(f"{where}: {len(r.frames)} MAVLink frames but {len(r.frame_host_s)} arrival times")
    if len(r.plans) != len(r.plan_start):
        raise RecordingError(f"{where}: {len(r.plans)} plans but {len(r.plan_start)} activation times")
    if len(r.truth_fc_s) != len(r.truth_pose):
        raise RecordingError(f"{where}: {len(r.truth_fc_s)} truth times but {len(r.truth_pose)} poses")
    for name, t in (("MAVLink arrival", r.frame_host_s), ("audio block", r.blocks[:, 3] if r.blocks.size else [])):
        t = np.asarray(t)
        if t.size and (not np.all(np.isfinite(t)) or np.any(np.diff(t) < 0)):
            raise RecordingError(f"{where}: {name} times are not finite and non-decreasing")


def append_truth(path: str | Path, fc_s: np.ndarray, pose: np.ndarray) -> None:
    """Add the simulated world's truth to a closed recording (the companion that wrote it
    never knew it): FC times (T,) and poses (T, 4) = x, y, z, azimuth."""
    fc_s, pose = np.asarray(fc_s, np.float64), np.asarray(pose, np.float64)
    if pose.shape != (len(fc_s), 4):
        raise ValueError(f"truth poses of shape {pose.shape} for {len(fc_s)} times: expected ({len(fc_s)}, 4)")
    with h5py.File(path, "a", libver="latest") as f:
        _grow(f["truth/fc_s"], fc_s)
        _grow(f["truth/pose"], pose)
