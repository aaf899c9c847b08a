"""Evaluation report of a trained neural localizer on the shared harness (paper §VIII).

    rotorloc train-report --run runs/small-ship --posthoc out/runs/small-posthoc \
        --positions 24 --azimuths 64 --out reports/neural/small/report

Writes `main.{json,md}` (single and aggregated RMS, post-hoc vs trained through the
geometric median), `error_map.png` (paper Fig. 4: per-position mean and 1σ ellipse of the
single-window estimates, and the aggregated estimate), `robustness.{json,md,png}` (Fig. 5:
room area, aspect, shear, γ, sensor SNR, phase SNR) — all on test positions only.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
from rotorloc.models.aggregation import geometric_median
from rotorloc.models.harness import (
    EvalConfig,
    EvalReport,
    evaluate,
    grid_positions,
    position_span_m,
    split_positions,
    write_table,
)
from rotorloc.models.neural.data import rotor_offsets, simulate_offset_windows
from rotorloc.models.neural.estimator import NeuralEstimator
from rotorloc.models.neural.intervals import rms_interval
from rotorloc.sim.config import load_scene

SCENE_SWEEPS = {
    "area": ["scaled-0.5", "reference", "scaled-2.0"],
    "aspect": ["aspect-0.5", "reference", "aspect-2.0"],
    "shear": ["reference", "sheared-22.5", "sheared-45.0"],
    "gamma": ["gamma-0.05", "reference", "gamma-0.95"],
}
SNR_SWEEP_DB = [5.0, 15.0, 25.0, 35.0, math.inf]
SPREAD_SWEEP_RAD = [0.0, 0.05, 0.1, 0.25, 0.5]  # per-rotor constants about their common one


OFFSET_SEED = 4321  # the test windows' rotor constants (same for every model and modulation)


def sweep_axis(labels: list[str]) -> tuple[np.ndarray, list[str]]:
    """Real-valued x positions of a numeric sweep's settings (uneven steps stay uneven), with
    "∞" one mean step past the largest finite value: a noiseless setting is not a category."""
    values = np.array([float(v) for v in labels])
    finite = values[np.isfinite(values)]
    step = float(np.diff(np.sort(finite)).mean()) if len(finite) > 1 else 1.0
    xs = np.where(np.isfinite(values), values, (finite.max() if len(finite) else 0.0) + step)
    return xs, ["∞" if not np.isfinite(v) else f"{v:g}" for v in values]


def test_positions(scene, cfg: EvalConfig) -> np.ndarray:
    """`cfg.max_positions` test positions spread evenly over the test split (not its first N,
    which all lie along one wall: the split is sorted)."""
    grid = grid_positions(scene, cfg.n_side, cfg.margin_m)
    test = grid[split_positions(len(grid), cfg.split_fractions, cfg.split_seed)["test"]]
    n = len(test) if cfg.max_positions is None else min(cfg.max_positions, len(test))
    return test[np.linspace(0, len(test) - 1, n).round().astype(int)]


def test_offsets(n_windows: int, n_rotors: int, spread_rad: float = math.pi) -> torch.Tensor:
    """(n, R, 1) rotor constants of the test windows (`data.rotor_offsets`: common U[−π, π)
    plus per-rotor U[−spread, spread]), fixed by OFFSET_SEED."""
    gen = torch.Generator().manual_seed(OFFSET_SEED)
    return rotor_offsets(n_windows, n_rotors, gen, torch.float64, spread_rad)


def evaluate_neural(
    est: NeuralEstimator, scene, cfg: EvalConfig, positions: np.ndarray, spread_rad: float | None = None
) -> tuple[EvalReport, torch.Tensor | None]:
    """`models.harness.evaluate` (same windows, noise and aggregation) with, for a model
    trained so, per-window rotor constants (`test_offsets`) — the companion's situation —
    of the per-rotor spread it was trained with unless `spread_rad` says otherwise.
    Returns the report and the constants (P·J, R, 1), or None."""
    if not est.random_offsets:
        cfg = dataclasses.replace(cfg, max_positions=None)
        phases = est.commanded_phases(scene.period_samples)
        return evaluate(est, scene, phases, est.plan.name, cfg, positions=positions), None
    az = 2 * np.pi * np.arange(cfg.n_azimuths) / cfg.n_azimuths
    pos_all, az_all = np.repeat(positions, len(az), 0), np.tile(az, len(positions))
    st = scene.tensors(torch.float32)
    cmd = est.commanded_phases(scene.period_samples)  # (R, N)
    spread = est.offset_spread_rad if spread_rad is None else spread_rad
    offsets = test_offsets(len(pos_all), cmd.shape[0], spread)
    gen = torch.Generator().manual_seed(cfg.noise_seed)
    est_m, ok, t_est = np.zeros((len(pos_all), 2)), np.zeros(len(pos_all), dtype=bool), 0.0
    for i in range(0, len(pos_all), cfg.batch):
        p = torch.as_tensor(pos_all[i : i + cfg.batch], dtype=torch.float32)
        a = torch.as_tensor(az_all[i : i + cfg.batch], dtype=torch.float32)
        with torch.no_grad():
            sig, ph = simulate_offset_windows(
                st, p, a, cmd, offsets[i : i + cfg.batch], cfg.sensor_snr_db, cfg.phase_snr_db, gen
            )
        t0 = time.perf_counter()
        out = est.estimate(sig, ph, a)
        t_est += time.perf_counter() - t0
        est_m[i : i + cfg.batch] = out.position_m.double().numpy()
        ok[i : i + cfg.batch] = out.ok.numpy() & np.isfinite(est_m[i : i + cfg.batch]).all(1)
    est_m, ok = est_m.reshape(len(positions), len(az), 2), ok.reshape(len(positions), len(az))
    agg = np.full((len(positions), 2), np.nan)
    for k in range(len(positions)):
        if ok[k].any():
            agg[k] = geometric_median(torch.as_tensor(est_m[k][ok[k]])).numpy()
    cfg_dict = {k: (v if not isinstance(v, float) or math.isfinite(v) else "inf") for k, v in asdict(cfg).items()}
    cfg_dict["rotor_offsets"] = f"common U[-pi, pi) + per-rotor U[-{spread:g}, {spread:g}], seed {OFFSET_SEED}"
    span = position_span_m(grid_positions(scene, cfg.n_side, cfg.margin_m))
    report = EvalReport(
        est.name, est.plan.name, cfg_dict, span, positions, az, est_m, ok, agg, t_est / max(1, len(pos_all))
    )
    return report, offsets


def evaluate_named_scene(
    est: NeuralEstimator, scene_name: str, cfg: EvalConfig, spread_rad: float | None = None
) -> EvalReport:
    """`est` on the test positions of the named scene, with the centre-of-grid guess's RMS."""
    scene = load_scene(scene_name)
    report, _ = evaluate_neural(est, scene, cfg, test_positions(scene, cfg), spread_rad)
    report.extra["scene"] = scene_name
    # what answering the middle of the allowed grid for every window would score
    centre = grid_positions(scene, cfg.n_side, cfg.margin_m).mean(0)
    report.extra["centre_guess_rms_m"] = float(np.sqrt(np.mean(np.sum((report.positions_m - centre) ** 2, -1))))
    return report


def error_map(reports: dict[str, EvalReport], path: Path) -> Path:
    """Paper Fig. 4: truth, mean single estimate with its 1σ ellipse, aggregated estimate."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Ellipse

    fig, axes = plt.subplots(1, len(reports), figsize=(5 * len(reports), 5), squeeze=False)
    for ax, (title, rep) in zip(axes[0], reports.items(), strict=True):
        for k, truth in enumerate(rep.positions_m):
            pts = rep.estimates_m[k][rep.ok[k]]
            mean, cov = pts.mean(0), np.cov(pts.T) if len(pts) > 2 else np.eye(2) * 1e-6
            vals, vecs = np.linalg.eigh(cov)
            angle = math.degrees(math.atan2(vecs[1, 1], vecs[0, 1]))
            ax.add_patch(
                Ellipse(
                    mean,
                    2 * math.sqrt(max(vals[1], 0)),
                    2 * math.sqrt(max(vals[0], 0)),
                    angle=angle,
                    fill=False,
                    color="tab:blue",
                    lw=0.8,
                )
            )
            ax.plot(*zip(truth, rep.aggregated_m[k], strict=True), color="tab:red", lw=0.8)
        ax.scatter(*rep.positions_m.T, s=8, c="k", label="truth")
        ax.scatter(*rep.aggregated_m.T, s=8, c="tab:red", label="geometric median")
        m = rep.metrics()
        ax.set_title(
            f"{title}\nRMS single {100 * m['rms_single_m']:.1f} cm, aggregated {100 * m['rms_aggregated_m']:.1f} cm",
            fontsize=9,
        )
        ax.set_xlim(0, 5)
        ax.set_ylim(0, 5)
        ax.set_aspect("equal")
        ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def robustness(est: NeuralEstimator, cfg: EvalConfig, out: Path) -> dict[str, list[str]]:
    """Paper Fig. 5: the model trained in the reference room, tested in changed rooms / noise.

    Returns the settings that could not be simulated (the forward model refuses phase
    noise too wide-band for its period grid), with the reason.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    settings: dict[str, list[tuple[str, str, EvalConfig, float | None]]] = {
        sweep: [(s, s, cfg, None) for s in scenes] for sweep, scenes in SCENE_SWEEPS.items()
    }
    for key in ("sensor_snr_db", "phase_snr_db"):
        settings[key] = [(f"{v:g}", "reference", dataclasses.replace(cfg, **{key: v}), None) for v in SNR_SWEEP_DB]
    if est.random_offsets:  # not in the paper: the rotors' constants drift apart in flight
        settings["rotor_spread_rad"] = [(f"{v:g}", "reference", cfg, v) for v in SPREAD_SWEEP_RAD]
    rows: list[EvalReport] = []
    skipped: dict[str, list[str]] = {}
    fig, axes = plt.subplots(2, 4, figsize=(15, 7))
    for ax in axes.flat[len(settings) :]:
        ax.set_visible(False)
    for ax, (sweep, items) in zip(axes.flat, settings.items(), strict=False):
        labels, single, agg, centre = [], [], [], []
        for label, scene, c, spread in items:
            try:
                rep = evaluate_named_scene(est, scene, c, spread)
            except ValueError as exc:
                skipped.setdefault(sweep, []).append(f"{label}: {exc}")
                single.append([math.nan] * 3)
                agg.append([math.nan] * 3)
                centre.append(math.nan)
            else:
                rep.extra["sweep"], rep.extra["setting"] = sweep, label
                rep.extra["rms_single_ci_m"] = list(rms_interval(rep))
                rep.extra["rms_aggregated_ci_m"] = list(rms_interval(rep, aggregated=True))
                rows.append(rep)
                m = rep.metrics()
                single.append([m["rms_single_m"], *rep.extra["rms_single_ci_m"]])
                agg.append([m["rms_aggregated_m"], *rep.extra["rms_aggregated_ci_m"]])
                centre.append(rep.extra["centre_guess_rms_m"])
            labels.append(label)
        xs, ticks = sweep_axis(labels) if sweep not in SCENE_SWEEPS else (labels, None)
        for values, marker, label in ((single, "o-", "single window"), (agg, "s-", "aggregated")):
            v = 100 * np.array(values)  # (n, 3): RMS, interval low, high
            ax.errorbar(xs, v[:, 0], yerr=[v[:, 0] - v[:, 1], v[:, 2] - v[:, 0]], fmt=marker, capsize=3, label=label)
        ax.plot(xs, 100 * np.array(centre), "k:", label="answering the grid's centre")
        if ticks is not None:
            ax.set_xticks(xs, ticks)
        ax.set_title(sweep, fontsize=9)
        ax.set_ylabel("RMS error (cm)")
        ax.tick_params(labelsize=7)
        ax.legend(fontsize=7)
    write_table(rows, out, "robustness")
    lines = [
        f"{cfg.max_positions} test positions × {cfg.n_azimuths} azimuths per setting; [brackets]: 95 % "
        "interval, bootstrap over the positions (`models.neural.intervals`); centre: the RMS of "
        "answering the middle of the allowed grid for every window.",
        "",
        "| sweep | setting | RMS single (cm) | RMS aggregated (cm) | RMS single (rel) | centre (cm) |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        m, (s_lo, s_hi), (a_lo, a_hi) = r.metrics(), r.extra["rms_single_ci_m"], r.extra["rms_aggregated_ci_m"]
        lines.append(
            f"| {r.extra['sweep']} | {r.extra['setting']} | {100 * m['rms_single_m']:.1f} "
            f"[{100 * s_lo:.1f}, {100 * s_hi:.1f}] | {100 * m['rms_aggregated_m']:.1f} "
            f"[{100 * a_lo:.1f}, {100 * a_hi:.1f}] | {m['rms_single_rel']:.3f} "
            f"| {100 * r.extra['centre_guess_rms_m']:.1f} |"
        )
    lines += [f"| {k} | skipped: {v} | | | | |" for k, vs in skipped.items() for v in vs]
    (out / "robustness.md").write_text("\n".join(lines) + "\n")
    fig.tight_layout()
    fig.savefig(out / "robustness.png", dpi=110)
    plt.close(fig)
    return skipped


def write_robustness(
    run: Path, out: Path, posthoc: Path | None = None, sweep_positions: int = 8, sweep_azimuths: int = 16
) -> list[Path]:
    """Only the robustness sweep of `write_report` (of `posthoc` if given, with its own plan,
    else of `run`): `robustness.{json,md,png}`, and its entries in an existing `report.json`."""
    out.mkdir(parents=True, exist_ok=True)
    if posthoc is not None:
        est = NeuralEstimator.load(posthoc, name="neural-small (post-hoc aggregation)")
    else:
        est = NeuralEstimator.load(run, name="neural-small (trained through aggregation)")
    skipped = robustness(est, EvalConfig(n_azimuths=sweep_azimuths, max_positions=sweep_positions), out)
    meta_path = out / "report.json"
    meta = json.loads(meta_path.read_text()) if meta_path.exists() else {"run": str(run)}
    meta.update(
        posthoc=str(posthoc) if posthoc else None,
        sweep_positions=sweep_positions,
        sweep_azimuths=sweep_azimuths,
        robustness_skipped=skipped,
    )
    meta_path.write_text(json.dumps(meta, indent=1, default=float))
    return [out / "robustness.json", out / "robustness.md", out / "robustness.png", meta_path]


def write_report(
    run: Path,
    out: Path,
    positions: int,
    azimuths: int,
    posthoc: Path | None = None,
    sweep_positions: int = 8,
    sweep_azimuths: int = 16,
) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    est = NeuralEstimator.load(run, name="neural-small (trained through aggregation)")
    cfg = EvalConfig(n_azimuths=azimuths, max_positions=positions)
    main = {"trained through aggregation": evaluate_named_scene(est, "reference", cfg)}
    if posthoc is not None:
        ph = NeuralEstimator.load(posthoc, name="neural-small (post-hoc aggregation)")
        ph.plan = est.plan
        main = {"post-hoc aggregation": evaluate_named_scene(ph, "reference", cfg), **main}
    write_table(list(main.values()), out, "main")
    paths = [out / "main.json", out / "main.md", error_map(main, out / "error_map.png")]
    sweep_cfg = EvalConfig(n_azimuths=sweep_azimuths, max_positions=sweep_positions)
    skipped = robustness(ph if posthoc is not None else est, sweep_cfg, out)
    paths += [out / "robustness.json", out / "robustness.md", out / "robustness.png"]
    meta = {
        "run": str(run),
        "posthoc": str(posthoc) if posthoc else None,
        "positions": positions,
        "azimuths": azimuths,
        "sweep_positions": sweep_positions,
        "sweep_azimuths": sweep_azimuths,
        "main": {k: r.metrics() for k, r in main.items()},
        "robustness_skipped": skipped,
    }
    (out / "report.json").write_text(json.dumps(meta, indent=1, default=float))
    return [*paths, out / "report.json"]
