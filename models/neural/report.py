"""Evaluation report of a trained neural localizer on the shared harness (paper §VIII).

    rotorloc train-report --run models/data/neural_small --posthoc out/runs/small-posthoc \
        --positions 24 --azimuths 64 --out models/data/neural_small/report

Writes `main.{json,md}` (single and aggregated RMS, post-hoc vs trained through the
geometric median), `error_map.png` (paper Fig. 4: per-position mean and 1σ ellipse of the
single-window estimates, and the aggregated estimate), `robustness.{json,md,png}` (Fig. 5:
room area, aspect, shear, γ, sensor SNR, phase SNR) — all on test positions only.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np

from models.harness import (
    EvalConfig,
    EvalReport,
    evaluate,
    grid_positions,
    split_positions,
    write_table,
)
from models.neural.estimator import NeuralEstimator
from sim.config import load_scene

SCENE_SWEEPS = {
    "area": ["scaled-0.5", "reference", "scaled-2.0"],
    "aspect": ["aspect-0.5", "reference", "aspect-2.0"],
    "shear": ["reference", "sheared-22.5", "sheared-45.0"],
    "gamma": ["gamma-0.05", "reference", "gamma-0.95"],
}
SNR_SWEEP_DB = [5.0, 15.0, 25.0, 35.0, math.inf]


def _eval(est: NeuralEstimator, scene_name: str, cfg: EvalConfig) -> EvalReport:
    """`cfg.max_positions` test positions spread evenly over the test split (not its first N,
    which all lie along one wall: the split is sorted)."""
    scene = load_scene(scene_name)
    grid = grid_positions(scene, cfg.n_side, cfg.margin_m)
    test = grid[split_positions(len(grid), cfg.split_fractions, cfg.split_seed)["test"]]
    n = len(test) if cfg.max_positions is None else min(cfg.max_positions, len(test))
    positions = test[np.linspace(0, len(test) - 1, n).round().astype(int)]
    cfg = dataclasses.replace(cfg, max_positions=None)
    phases = est.commanded_phases(scene.period_samples)
    report = evaluate(est, scene, phases, est.plan.name, cfg, positions=positions)
    report.extra["scene"] = scene_name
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

    settings: dict[str, list[tuple[str, str, EvalConfig]]] = {
        sweep: [(s, s, cfg) for s in scenes] for sweep, scenes in SCENE_SWEEPS.items()
    }
    for key in ("sensor_snr_db", "phase_snr_db"):
        settings[key] = [(f"{v:g}", "reference", dataclasses.replace(cfg, **{key: v})) for v in SNR_SWEEP_DB]
    rows: list[EvalReport] = []
    skipped: dict[str, list[str]] = {}
    fig, axes = plt.subplots(2, 3, figsize=(12, 7))
    for ax, (sweep, items) in zip(axes.flat, settings.items(), strict=True):
        labels, single, agg = [], [], []
        for label, scene, c in items:
            try:
                rep = _eval(est, scene, c)
            except ValueError as exc:
                skipped.setdefault(sweep, []).append(f"{label}: {exc}")
                single.append(math.nan)
                agg.append(math.nan)
            else:
                rep.extra["sweep"], rep.extra["setting"] = sweep, label
                rows.append(rep)
                single.append(rep.metrics()["rms_single_m"])
                agg.append(rep.metrics()["rms_aggregated_m"])
            labels.append(label)
        ax.plot(labels, 100 * np.array(single), "o-", label="single window")
        ax.plot(labels, 100 * np.array(agg), "s-", label="aggregated")
        ax.set_title(sweep, fontsize=9)
        ax.set_ylabel("RMS error (cm)")
        ax.tick_params(labelsize=7)
        ax.legend(fontsize=7)
    write_table(rows, out, "robustness")
    lines = [
        "| sweep | setting | RMS single (cm) | RMS aggregated (cm) | RMS single (rel) |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        m = r.metrics()
        lines.append(
            f"| {r.extra['sweep']} | {r.extra['setting']} | {100 * m['rms_single_m']:.1f} "
            f"| {100 * m['rms_aggregated_m']:.1f} | {m['rms_single_rel']:.3f} |"
        )
    lines += [f"| {k} | skipped: {v} | | | |" for k, vs in skipped.items() for v in vs]
    (out / "robustness.md").write_text("\n".join(lines) + "\n")
    fig.tight_layout()
    fig.savefig(out / "robustness.png", dpi=110)
    plt.close(fig)
    return skipped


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
    main = {"trained through aggregation": _eval(est, "reference", cfg)}
    if posthoc is not None:
        ph = NeuralEstimator.load(posthoc, name="neural-small (post-hoc aggregation)")
        ph.plan = est.plan
        main = {"post-hoc aggregation": _eval(ph, "reference", cfg), **main}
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
