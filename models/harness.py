"""One evaluation harness for every localizer (neural, physics-based, …).

Test sets are drawn from the paper's position grid, split **by position** (the authors
split by pose file, so a test position appeared in training at other azimuths). Each
window is simulated by the forward model from the commanded modulation through the
shaft-angle loop (phase noise) and the sensor noise; the estimator sees the microphone
signals, the realized (measured) rotor phases and the azimuth — paper §IV.

Errors are reported in metres and in the paper's relative units (divided by the span of
allowed positions, 3.14 m in the reference room), for single windows and aggregated by
the geometric median over all azimuths at a position (paper §VII).
"""

from __future__ import annotations

import functools
import inspect
import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import NamedTuple, Protocol

import numpy as np
import torch
from rotorloc.models.aggregation import geometric_median
from rotorloc.sim.dataset import GridSpec, pose_grid
from rotorloc.sim.noise import add_sensor_noise
from rotorloc.sim.phase_loop import realize_phase
from rotorloc.sim.scene import Scene, SceneTensors
from rotorloc.sim.synthesis import synthesize


@dataclass(frozen=True)
class EvalConfig:
    n_side: int = 63  # positions per side of the grid (paper: 63)
    margin_m: float = 0.93
    n_azimuths: int = 64
    split_fractions: tuple[float, float, float] = (0.8, 0.1, 0.1)  # train, val, test
    split_seed: int = 0
    sensor_snr_db: float = math.inf
    phase_snr_db: float = math.inf
    noise_seed: int = 1234
    max_positions: int | None = None  # evaluate on the first N test positions only
    batch: int = 64


class Estimate(NamedTuple):
    position_m: torch.Tensor  # (B, 2) room frame
    covariance_m2: torch.Tensor | None  # (B, 2, 2)
    ok: torch.Tensor  # (B,) bool — False: the estimator reports failure for that window
    why: tuple[str, ...] | None = None  # per window, why it is not ok ("" where ok); None: not said


class Estimator(Protocol):
    name: str

    def estimate(self, signals: torch.Tensor, phases: torch.Tensor, azimuth_rad: torch.Tensor) -> Estimate:
        """signals (B, M, T) model rate; phases (B, R, N) measured rotor phases over the
        window's period; azimuth_rad (B,)."""
        ...


def estimate_keywords(est: object) -> frozenset[str]:
    """The parameters `est.estimate` takes (read once per estimator class, not per window): which
    optional inputs (the flight controller's height prior) a caller may pass it."""
    cls = type(est)
    if getattr(cls, "estimate", None) is None:  # an instance attribute: nothing to cache by
        return frozenset(inspect.signature(est.estimate).parameters)  # type: ignore[attr-defined]
    return _class_keywords(cls)


@functools.cache
def _class_keywords(cls: type) -> frozenset[str]:
    return frozenset(inspect.signature(cls.estimate).parameters)  # type: ignore[attr-defined]


def grid_positions(scene: Scene, n_side: int = 63, margin_m: float = 0.93) -> np.ndarray:
    """(P, 2) allowed positions of the grid, position-major as in `sim.dataset.pose_grid`."""
    return pose_grid(scene, GridSpec(n_side=n_side, n_azimuth=1, margin_m=margin_m))[:, :2]


def position_span_m(positions: np.ndarray) -> float:
    """The paper's relative unit: the span of allowed positions (3.14 m in the 5 m room)."""
    return float((positions.max(0) - positions.min(0)).max())


def spread_test_positions(
    scene: Scene, n: int | None, n_side: int = 63, margin_m: float = 0.93, fractions=(0.8, 0.1, 0.1), seed: int = 0
) -> np.ndarray:
    """n test positions spread evenly over the (sorted) test split, not its first n (which all
    lie along one wall); None = all of them."""
    grid = grid_positions(scene, n_side, margin_m)
    test = grid[split_positions(len(grid), fractions, seed)["test"]]
    n = len(test) if n is None else min(n, len(test))
    return test[np.linspace(0, len(test) - 1, n).round().astype(int)]


def split_positions(n_positions: int, fractions=(0.8, 0.1, 0.1), seed: int = 0) -> dict[str, np.ndarray]:
    """Disjoint index sets {train, val, test} over positions (never over poses)."""
    if abs(sum(fractions) - 1) > 1e-9 or min(fractions) < 0:
        raise ValueError(f"split fractions {fractions} must be ≥ 0 and sum to 1")
    perm = np.random.default_rng(seed).permutation(n_positions)
    n_train = int(round(fractions[0] * n_positions))
    n_val = int(round(fractions[1] * n_positions))
    return {
        "train": np.sort(perm[:n_train]),
        "val": np.sort(perm[n_train : n_train + n_val]),
        "test": np.sort(perm[n_train + n_val :]),
    }


def simulate_windows(
    st: SceneTensors,
    positions: torch.Tensor,
    azimuths: torch.Tensor,
    commanded_phases: torch.Tensor | None,
    sensor_snr_db: float | torch.Tensor = math.inf,
    phase_snr_db: float | torch.Tensor = math.inf,
    generator: torch.Generator | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """(signals (B, M, T), realized phases (B, R, N)) for poses (positions (B, 2), azimuths (B,)).

    Differentiable with respect to the commanded phases (noise in the forward pass only).
    """
    b = positions.shape[0]
    n_rot, n_grid = st.src_body.shape[0], st.scene.period_samples
    if commanded_phases is None:
        commanded_phases = torch.zeros(n_rot, n_grid, dtype=st.dtype)
    cmd = commanded_phases.to(st.dtype)
    cmd = cmd.expand(b, n_rot, n_grid) if cmd.dim() == 2 else cmd
    realized = realize_phase(cmd, phase_snr_db, st.scene.period_s, generator=generator)
    poses = torch.cat([positions.to(st.dtype), azimuths.to(st.dtype)[:, None]], -1)
    signals = synthesize(st, poses, realized)
    if not (isinstance(sensor_snr_db, float) and math.isinf(sensor_snr_db)):
        signals = add_sensor_noise(signals, sensor_snr_db, generator)
    return signals, realized


@dataclass
class EvalReport:
    estimator: str
    modulation: str
    config: dict
    span_m: float
    positions_m: np.ndarray  # (P, 2) truth
    azimuths_rad: np.ndarray  # (J,)
    estimates_m: np.ndarray  # (P, J, 2)
    ok: np.ndarray  # (P, J) bool
    aggregated_m: np.ndarray  # (P, 2) geometric median over the azimuths that succeeded
    seconds_per_window: float
    extra: dict = field(default_factory=dict)

    def errors_m(self) -> np.ndarray:
        return np.linalg.norm(self.estimates_m - self.positions_m[:, None, :], axis=-1)  # (P, J)

    def metrics(self) -> dict:
        err = self.errors_m()
        single = float(np.sqrt(np.mean(err[self.ok] ** 2))) if self.ok.any() else math.nan
        agg_err = np.linalg.norm(self.aggregated_m - self.positions_m, axis=-1)
        has = self.ok.any(1)
        agg = float(np.sqrt(np.mean(agg_err[has] ** 2))) if has.any() else math.nan
        return {
            "rms_single_m": single,
            "rms_single_rel": single / self.span_m,
            "rms_aggregated_m": agg,
            "rms_aggregated_rel": agg / self.span_m,
            "median_single_m": float(np.median(err[self.ok])) if self.ok.any() else math.nan,
            # every window with a finite estimate, refused ones included (what a mismatched
            # model-based estimator would have reported without its residual test)
            "rms_single_all_m": float(np.sqrt(np.mean(err[np.isfinite(err)] ** 2)))
            if np.isfinite(err).any()
            else math.nan,
            "failure_rate": float(1 - self.ok.mean()),
            "windows": int(self.ok.size),
            "positions": int(len(self.positions_m)),
            "seconds_per_window": self.seconds_per_window,
        }

    def summary(self) -> dict:
        return {
            "estimator": self.estimator,
            "modulation": self.modulation,
            "config": self.config,
            "span_m": self.span_m,
            **self.metrics(),
            **self.extra,
        }

    def save_npz(self, path: str | Path) -> None:
        np.savez(
            path,
            positions_m=self.positions_m,
            azimuths_rad=self.azimuths_rad,
            estimates_m=self.estimates_m,
            ok=self.ok,
            aggregated_m=self.aggregated_m,
        )


def evaluate(
    estimator: Estimator,
    scene: Scene,
    commanded_phases: torch.Tensor | None,
    modulation_name: str,
    cfg: EvalConfig = EvalConfig(),
    split: str = "test",
    positions: np.ndarray | None = None,
    dtype: torch.dtype = torch.float32,
    progress: bool = False,
) -> EvalReport:
    """Run `estimator` on every (position, azimuth) window of a split; aggregate per position."""
    from tqdm import tqdm

    grid = grid_positions(scene, cfg.n_side, cfg.margin_m)
    span = position_span_m(grid)
    if positions is None:
        idx = split_positions(len(grid), cfg.split_fractions, cfg.split_seed)[split]
        positions = grid[idx]
    if cfg.max_positions is not None:
        positions = positions[: cfg.max_positions]
    az = 2 * np.pi * np.arange(cfg.n_azimuths) / cfg.n_azimuths
    pos_all = np.repeat(positions, len(az), 0)
    az_all = np.tile(az, len(positions))
    st = scene.tensors(dtype)
    gen = torch.Generator().manual_seed(cfg.noise_seed)
    est = np.zeros((len(pos_all), 2))
    ok = np.zeros(len(pos_all), dtype=bool)
    t_est = 0.0
    for i in tqdm(range(0, len(pos_all), cfg.batch), disable=not progress, desc=estimator.name):
        p = torch.as_tensor(pos_all[i : i + cfg.batch], dtype=dtype)
        a = torch.as_tensor(az_all[i : i + cfg.batch], dtype=dtype)
        with torch.no_grad():
            sig, ph = simulate_windows(st, p, a, commanded_phases, cfg.sensor_snr_db, cfg.phase_snr_db, gen)
        t0 = time.perf_counter()
        out = estimator.estimate(sig, ph, a)
        t_est += time.perf_counter() - t0
        est[i : i + cfg.batch] = out.position_m.detach().double().numpy()
        ok[i : i + cfg.batch] = out.ok.numpy() & np.isfinite(est[i : i + cfg.batch]).all(1)
    est = est.reshape(len(positions), len(az), 2)
    ok = ok.reshape(len(positions), len(az))
    agg = np.zeros((len(positions), 2))
    for k in range(len(positions)):
        pts = est[k][ok[k]]
        agg[k] = geometric_median(torch.as_tensor(pts)).numpy() if len(pts) else np.nan
    cfg_dict = {k: (v if not isinstance(v, float) or math.isfinite(v) else "inf") for k, v in asdict(cfg).items()}
    return EvalReport(
        estimator.name, modulation_name, cfg_dict, span, positions, az, est, ok, agg, t_est / max(1, len(pos_all))
    )


def _cm_with_interval(row: dict, key: str) -> str:
    """`row[key + "_m"]` in cm, with the interval `row[key + "_ci_m"]` where the row has one."""
    value, ci = row[f"{key}_m"], row.get(f"{key}_ci_m")
    if ci is None or not math.isfinite(value):  # no interval where every window was refused
        return f"{100 * value:.2f}"
    return f"{100 * value:.2f} [{100 * ci[0]:.2f}, {100 * ci[1]:.2f}]"


def write_table(reports: list[EvalReport], out_dir: str | Path, name: str = "results") -> tuple[Path, Path]:
    """`<name>.json` (all metrics) and `<name>.md` (a Markdown table) in out_dir."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rows = [r.summary() for r in reports]
    (out / f"{name}.json").write_text(json.dumps(rows, indent=2, default=float))
    head = (
        "| estimator | modulation | sensor SNR | RMS single (cm) | RMS single (rel) "
        "| RMS aggregated (cm) | RMS aggregated (rel) | failures |"
    )
    lines = [head, "|" + "---|" * 8]
    for r in rows:
        lines.append(
            f"| {r['estimator']} | {r['modulation']} | {r['config']['sensor_snr_db']} | "
            f"{_cm_with_interval(r, 'rms_single')} | {r['rms_single_rel']:.4f} | "
            f"{_cm_with_interval(r, 'rms_aggregated')} | {r['rms_aggregated_rel']:.4f} | "
            f"{100 * r['failure_rate']:.1f} % |"
        )
    if any("rms_single_ci_m" in r for r in rows):
        lines += ["", "[brackets]: 95 % interval, bootstrap over the test positions (models.neural.intervals)."]
    (out / f"{name}.md").write_text("\n".join(lines) + "\n")
    return out / f"{name}.json", out / f"{name}.md"
