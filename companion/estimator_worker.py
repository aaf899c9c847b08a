"""The estimator in its own process, so that a slow localizer (seconds per window on the
physics-based one) never holds the interpreter lock the link, the telemetry and the
commander need. One worker; each window is sent as numpy arrays, the answer is
(position (2,), or (x, y, z) from a 3-D estimator, ok, the measured audio-to-telemetry offset,
why not ok, the estimator's covariance (D, D) or None). torch in the worker uses one thread (two
cores are shared)."""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import logging
import math
import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np

log = logging.getLogger(__name__)

_ESTIMATOR: Any = None
_TENSORS: Any = None
# position (2,) or (3,), ok, alignment offset δ̂ (s) or NaN, why not ok, the estimator's covariance (D, D) or None
Result = tuple[np.ndarray, bool, float, str, np.ndarray | None]


@dataclass(frozen=True)
class WorkerSpec:
    """What the worker process loads (`companion.estimator.load_estimator`'s arguments) and at what
    priority: the daemon's `[localizer]` and `[sched]` (companion.config)."""

    estimator: str  # "physics", "neural", …
    scene: str  # a `sim.config.load_scene` name or file
    checkpoint: str | None = None  # the neural estimator's checkpoint folder
    nice: int | None = None  # the worker's niceness, below the daemon's real-time parts (config.SchedConfig)
    calibration: str | None = None  # a calibration file the estimator applies
    drift_tracking: bool = False  # the physics estimator tracks the calibration's drift online


def _init(spec: WorkerSpec) -> None:
    global _ESTIMATOR, _TENSORS
    import torch

    if spec.nice is not None:  # below the daemon's real-time parts (config.SchedConfig)
        with contextlib.suppress(PermissionError):
            os.setpriority(os.PRIO_PROCESS, 0, max(spec.nice, os.getpriority(os.PRIO_PROCESS, 0)))
    from rotorloc.companion.alignment import ALIGNMENT_DTYPE
    from rotorloc.companion.estimator import load_estimator
    from rotorloc.sim.config import load_scene

    torch.set_num_threads(1)
    sc = load_scene(spec.scene)
    _ESTIMATOR = load_estimator(spec.estimator, sc, spec.checkpoint, spec.calibration, spec.drift_tracking)
    _TENSORS = sc.tensors(ALIGNMENT_DTYPE)
    warm_up(_ESTIMATOR, sc)


def _warm_window(scene: Any) -> tuple[list[float], Any]:
    """The warm-ups' window: the room's centre (x, y, and in a 3-D room the mid-height z), at
    yaw 0, and slow_sine's phases (R, N) for it."""
    import torch
    from rotorloc.sim.presets import preset

    c = list(np.asarray(scene.room.vertices_m).mean(0))
    if scene.room.is_3d:
        c.append(0.5 * (scene.room.floor_m + scene.room.ceiling_m))
    return c, torch.as_tensor(preset("slow_sine").phase_samples(scene.period_samples), dtype=torch.float32)


def warm_up(est: Any, scene: Any) -> None:
    """Estimates on synthesized windows, nominal and modulated, so the first real window is not
    seconds late: the modulated one builds the rotors' tabulated radiation to the Taylor orders
    a phase plan needs (≈ 1 s, `sim.scene.SceneTensors.radiation_table`). Not the alignment
    measurement's float64 tables: the worker builds those as its next job (`_warm_alignment`),
    since warming them here delayed the first estimate on the JACK path."""
    import torch
    from rotorloc.models.harness import estimate_keywords
    from rotorloc.sim.synthesis import synthesize

    c, ph = _warm_window(scene)
    st, pose = scene.tensors(torch.float32), torch.tensor([[*c, 0.0]])
    nominal = torch.zeros(1, scene.drone.n_rotors, scene.period_samples)
    modulated = ph[None]
    prior = {}  # a 3-D room's search around the FC's height (run_window), as the companion calls it
    if scene.room.is_3d and "height_prior_m" in estimate_keywords(est):
        prior = {"height_prior_m": torch.tensor([c[2]], dtype=torch.float64)}
    frozen = getattr(est, "frozen", contextlib.nullcontext)  # a drift tracker learns nothing from these
    for ph in (nominal, modulated) if modulated.shape[1] == nominal.shape[1] else (nominal,):
        with frozen():
            est.estimate(synthesize(st, pose, ph[0]), ph, torch.zeros(1), **prior)


def body_reach_m(scene: Any) -> float:
    """How far the airframe reaches from its centre in the rotor plane (m): its farthest microphone
    or rotor tip (`scene.mics`, `scene.drone`'s rotor centres and blade radius). A fix nearer a
    wall than this puts the body through the wall: not a fix. (The reference airframe: the
    microphone ring, 0.9144 m; a smaller airframe may fly nearer.)"""
    mics = np.asarray(scene.mics.positions_m, dtype=float)[:, :2]
    rotors = np.asarray(scene.drone.rotor_centres_m, dtype=float)[:, :2]
    tips = np.hypot(rotors[:, 0], rotors[:, 1]) + scene.drone.rotor_radius_m
    return float(max(np.hypot(mics[:, 0], mics[:, 1]).max(), tips.max()))


def fix_inside(scene: Any, pos: np.ndarray) -> bool:
    """Whether a fix (x, y) — (x, y, z) from a 3-D estimator — leaves the whole body inside the
    room: `body_reach_m` from every wall, and in a 3-D room the microphones' height over the rotor
    plane clear of floor and ceiling."""
    import torch
    from rotorloc.models.physics.ml_starts import inside_walls

    if not np.all(np.isfinite(pos)):
        return False
    p, room = torch.as_tensor(np.asarray(pos, dtype=float)[None]), scene.room
    inside = bool(inside_walls(room, p, body_reach_m(scene))[0])
    if room.is_3d and p.shape[-1] == 3:
        below = abs(scene.mics.height_above_rotors_m)
        inside &= bool(room.contains(p, margin_m=-math.inf, vertical_margin_m=below)[0])
    return inside


def run_window(
    est: Any,
    st: Any,
    signals: np.ndarray,
    phases: np.ndarray,
    azimuth_rad: float,
    start_m: np.ndarray | None = None,
    height_prior_m: float | None = None,
    height_prior_std_m: float | None = None,
) -> Result:
    """Estimate, then measure the alignment at the estimate (companion.alignment), against the
    estimator's own model of the window where it corrects it (a calibrated one's `model_window`).

    A full search in a 3-D room takes `height_prior_m` (the flight controller's own height,
    barometric: companion.localizer) where the estimator accepts one (the physics one:
    `MaximumLikelihoodLocalizer.fit(height_prior_m=)`, which searches around it and picks the
    basin nearest it, z still fitted from the audio); other estimators search without it.

    Tracking (companion.estimator_mode): with `start_m` (the last accepted position) an
    estimator that offers `fit(..., initial_m=)` (the physics one) refines from there alone
    instead of searching its coarse grid and restarting near walls: 34–45 ms against 43–62 ms
    a window idle, 100–235 ms against 250–800 ms at load 5, same error (benchmarks/RESULTS.md,
    "Companion daemon in the loop"). A tracking fit that does not converge or fails its χ²
    test is not ok ("tracking lost"): the localizer searches the next window, this one is not
    searched again (a worker behind the windows has no time for both)."""
    import torch
    from rotorloc.companion.alignment import measure_offset
    from rotorloc.models.harness import Estimate, estimate_keywords
    from rotorloc.models.physics.lm_solver import FitStatus

    sig = torch.as_tensor(signals, dtype=torch.float32)[None]
    ph = torch.as_tensor(phases, dtype=torch.float32)[None]
    az = torch.tensor([azimuth_rad], dtype=torch.float32)
    if start_m is not None and hasattr(est, "fit"):
        with torch.no_grad():
            r = est.fit(sig, ph, az, initial_m=torch.as_tensor(start_m, dtype=torch.float64).reshape(1, 1, -1))
        status = FitStatus(int(r.status[0]))
        lost = "" if status == FitStatus.CONVERGED else f"tracking lost: {status.name.lower()}"
        out = Estimate(r.position_m, getattr(r, "covariance_m2", None), r.status == int(FitStatus.CONVERGED), (lost,))
    elif height_prior_m is not None and "height_prior_m" in (params := estimate_keywords(est)):
        prior = {"height_prior_m": torch.tensor([height_prior_m], dtype=torch.float64)}
        if height_prior_std_m is not None and "height_prior_std_m" in params:
            prior["height_prior_std_m"] = height_prior_std_m
        out = est.estimate(sig, ph, az, **prior)
    else:
        out = est.estimate(sig, ph, az)
    pos = out.position_m[0].detach().double().numpy()
    delta = math.nan
    ok = bool(out.ok[0])
    why = "" if ok else ((getattr(out, "why", None) or ("",))[0] or "the estimator says so")
    cov = getattr(out, "covariance_m2", None)
    cov = None if cov is None else cov[0].detach().double().numpy()[: len(pos), : len(pos)]
    if cov is not None and not np.all(np.isfinite(cov)):
        cov = None
    if st is None:
        return pos, ok, delta, why, cov
    if not fix_inside(st.scene, pos):
        return pos, False, delta, "outside the room", cov  # (with the body's margin): not a fix
    if hasattr(est, "model_window"):  # a calibrated estimator: its model, the window it corrects
        st, signals, phases = est.model_window(signals, phases, st.dtype)
    with contextlib.suppress(ValueError):  # the model refuses the pose: no measurement
        z = float(pos[2]) if len(pos) == 3 else None
        x, y, rate = float(pos[0]), float(pos[1]), st.scene.model_rate_hz
        delta = measure_offset(st, signals, phases, x, y, azimuth_rad, rate, z_m=z)
    return pos, ok, delta, why, cov


def _warm_alignment() -> None:
    """The alignment measurement's float64 tables (`warm_up` leaves them: 1.2 s of CPU on the
    paper's room's first window, idle), built as the worker's next job once it is ready: the
    daemon starts the plan on ready, so they are built while the first window is recorded
    instead of after it (at load 4 the first estimate of a 30 s JACK demo flight never came)."""
    import torch
    from rotorloc.companion.alignment import measure_offset
    from rotorloc.sim.synthesis import synthesize

    sc = _TENSORS.scene
    c, ph = _warm_window(sc)
    if ph.shape[0] != sc.drone.n_rotors:  # slow_sine is a four-rotor plan: the first window builds them
        return
    signals = synthesize(sc.tensors(torch.float32), torch.tensor([[*c, 0.0]]), ph)[0].numpy()
    z = c[2] if len(c) == 3 else None
    measure_offset(_TENSORS, signals, ph.numpy(), c[0], c[1], 0.0, sc.model_rate_hz, z_m=z)


def _ping() -> bool:
    """Loaded; True when the estimator offers `fit(..., initial_m=)` (tracking: `run_window`)."""
    return _ESTIMATOR is not None and hasattr(_ESTIMATOR, "fit")


def _estimate(
    signals: np.ndarray,
    phases: np.ndarray,
    azimuth_rad: float,
    start_m: np.ndarray | None,
    height_m: float | None,
    height_std_m: float | None,
) -> Result:
    return run_window(_ESTIMATOR, _TENSORS, signals, phases, azimuth_rad, start_m, height_m, height_std_m)


def _log_failure(f: concurrent.futures.Future) -> None:
    exc = None if f.cancelled() else f.exception()
    # a worker that failed to load says so at the first window; a window measures it again
    if exc is not None and not isinstance(exc, concurrent.futures.process.BrokenProcessPool):
        log.warning("warming the alignment measurement failed: %s: %s", type(exc).__name__, exc)


class ProcessEstimator:
    """`await worker.estimate(signals (M, T), phases (R, N), azimuth)` in a worker process that
    loads the estimator of `spec`."""

    def __init__(self, spec: WorkerSpec):
        self.name = spec.estimator
        ctx = multiprocessing.get_context("spawn")
        self._pool = ProcessPoolExecutor(1, mp_context=ctx, initializer=_init, initargs=(spec,))
        self._ready = self._pool.submit(_ping)  # start the worker (load, warm-up) now, not at the first window
        self.alignment_warmed = self._pool.submit(_warm_alignment)  # next, behind the load
        self.alignment_warmed.add_done_callback(_log_failure)

    async def wait_ready(self, timeout_s: float) -> bool:
        """Until the worker has loaded and warmed up (True), or `timeout_s` has passed (False);
        a worker that failed to load is ready too: its error reaches the first window."""
        done, _ = await asyncio.get_running_loop().run_in_executor(
            None, concurrent.futures.wait, [self._ready], timeout_s
        )
        return bool(done)

    @property
    def can_track(self) -> bool:
        """The worker's estimator offers `fit(..., initial_m=)`, as it reported once loaded (until then: no)."""
        f = self._ready
        return f.done() and not f.cancelled() and f.exception() is None and bool(f.result())

    async def estimate(
        self,
        signals: np.ndarray,
        phases: np.ndarray,
        azimuth_rad: float,
        start_m: np.ndarray | None = None,
        height_prior_m: float | None = None,
        height_prior_std_m: float | None = None,
    ) -> Result:
        loop = asyncio.get_running_loop()
        return await loop.run_in_executor(
            self._pool, _estimate, signals, phases, azimuth_rad, start_m, height_prior_m, height_prior_std_m
        )

    def close(self) -> None:
        # A window in flight (seconds on the physics estimator) must not delay the exit:
        # the worker holds no state worth keeping.
        procs = list(getattr(self._pool, "_processes", {}).values())
        self._pool.shutdown(wait=False, cancel_futures=True)
        for p in procs:
            p.terminate()


class ThreadEstimator:
    """The same interface around an estimator object, run in a thread (tests, neural)."""

    def __init__(self, estimator: Any, scene_tensors: Any = None):
        self.estimator = estimator
        self.st = scene_tensors  # None: no alignment measurement
        self.name = getattr(estimator, "name", "estimator")
        self.can_track = hasattr(estimator, "fit")

    async def estimate(
        self,
        signals: np.ndarray,
        phases: np.ndarray,
        azimuth_rad: float,
        start_m: np.ndarray | None = None,
        height_prior_m: float | None = None,
        height_prior_std_m: float | None = None,
    ) -> Result:
        return await asyncio.to_thread(
            run_window,
            self.estimator,
            self.st,
            signals,
            phases,
            azimuth_rad,
            start_m,
            height_prior_m,
            height_prior_std_m,
        )

    def close(self) -> None:
        pass
