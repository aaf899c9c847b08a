"""Comparisons across trained runs on the same test windows: one model per modulation (paper
Fig. 6), each run over a sensor-SNR sweep, and a run's RMS over the Cramér–Rao bound.

    rotorloc train-compare --run learned=runs/a --run slow_sine=runs/b --out reports/neural/fig6
    rotorloc train-snr --run small=runs/a --out reports/neural/snr
    rotorloc train-bound --run runs/a --out reports/neural/bound
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import torch
from rotorloc.models.harness import EvalConfig, write_table
from rotorloc.models.neural.estimator import NeuralEstimator
from rotorloc.models.neural.intervals import rms_interval, rms_ratio_interval
from rotorloc.models.neural.report import evaluate_named_scene, evaluate_neural, test_positions
from rotorloc.sim.config import load_scene


def compare_modulations(runs: dict[str, Path], out: Path, cfg: EvalConfig, name: str = "fig6") -> list[Path]:
    """Paper Fig. 6: one model per modulation (same budget), same test windows each.

    `runs` maps a label to a run directory; the label "learned" is the jointly trained plan.
    Writes `<name>.{json,md,png}` with the ratio of the best hand-crafted RMS to the learned.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    reports = {}
    for label, run in runs.items():
        est = NeuralEstimator.load(run, name=f"neural-small ({label})")
        rep = evaluate_named_scene(est, "reference", cfg)
        rep.extra.update(run=str(run), label=label, epoch=_epoch(run))
        reports[label] = rep
    write_table(list(reports.values()), out, name)
    metrics = {k: r.metrics() for k, r in reports.items()}
    hand = {k: m for k, m in metrics.items() if k != "learned"}
    summary: dict = {"positions": cfg.max_positions, "azimuths": cfg.n_azimuths, "rows": metrics}
    lines = [
        "| modulation | RMS single (cm) [95 % CI] | RMS aggregated (cm) [95 % CI] "
        "| single ÷ learned [paired 95 % CI] | aggregated ÷ learned [paired 95 % CI] |",
        "|---|---|---|---|---|",
    ]
    learned = metrics.get("learned")
    intervals = {k: (rms_interval(r), rms_interval(r, aggregated=True)) for k, r in reports.items()}
    for k, m in metrics.items():
        (s_lo, s_hi), (a_lo, a_hi) = intervals[k]
        ratios = []
        for agg, key in ((False, "rms_single_m"), (True, "rms_aggregated_m")):
            if learned:
                lo, hi = rms_ratio_interval(reports[k], reports["learned"], aggregated=agg)
                ratios.append(f"{m[key] / learned[key]:.2f} [{lo:.2f}, {hi:.2f}]")
            else:
                ratios.append("–")
        lines.append(
            f"| {k} | {100 * m['rms_single_m']:.1f} [{100 * s_lo:.1f}, {100 * s_hi:.1f}] "
            f"| {100 * m['rms_aggregated_m']:.1f} [{100 * a_lo:.1f}, {100 * a_hi:.1f}] | {ratios[0]} | {ratios[1]} |"
        )
    if learned and hand:
        for key in ("rms_single_m", "rms_aggregated_m"):
            best = min(hand, key=lambda k: hand[k][key])
            summary[f"best_hand_crafted_{key}"] = best
            summary[f"ratio_best_hand_crafted_to_learned_{key}"] = hand[best][key] / learned[key]
        lines.append("")
        lines.append(
            f"Best hand-crafted ÷ learned: single {summary['ratio_best_hand_crafted_to_learned_rms_single_m']:.2f}× "
            f"({summary['best_hand_crafted_rms_single_m']}), aggregated "
            f"{summary['ratio_best_hand_crafted_to_learned_rms_aggregated_m']:.2f}× "
            f"({summary['best_hand_crafted_rms_aggregated_m']}); paper: ≥ 2.7×."
        )
    (out / f"{name}_summary.json").write_text(json.dumps(summary, indent=1, default=float))
    (out / f"{name}.md").write_text("\n".join(lines) + "\n")
    fig, ax = plt.subplots(figsize=(7, 4))
    x = np.arange(len(metrics))
    bars = ((-0.2, "rms_single_m", 0, "single window"), (0.2, "rms_aggregated_m", 1, "aggregated"))
    for shift, key, i, label in bars:
        value = np.array([100 * m[key] for m in metrics.values()])
        ci = 100 * np.array([intervals[k][i] for k in metrics])  # (n, 2)
        yerr = np.stack([value - ci[:, 0], ci[:, 1] - value])
        ax.bar(x + shift, value, 0.4, yerr=yerr, capsize=3, label=f"{label} (95 % CI over positions)")
    ax.set_xticks(x, list(metrics), rotation=20, fontsize=8)
    ax.set_ylabel("RMS error (cm)")
    ax.set_title(f"small, same budget per modulation: {cfg.max_positions} test positions × {cfg.n_azimuths}")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / f"{name}.png", dpi=110)
    plt.close(fig)
    return [out / f"{name}.json", out / f"{name}.md", out / f"{name}_summary.json", out / f"{name}.png"]


def snr_sweep(
    runs: dict[str, Path], out: Path, cfg: EvalConfig, snrs_db: list[float], name: str = "snr_sweep"
) -> list[Path]:
    """RMS single / aggregated of each run at each sensor SNR, same test windows (positions,
    azimuths, rotor constants, noise seed) for every run: `<name>.{json,md}`."""
    out.mkdir(parents=True, exist_ok=True)
    rows: dict[str, dict[str, dict]] = {}
    for label, run in runs.items():
        est = NeuralEstimator.load(run, name=f"neural-small ({label})")
        rows[label] = {}
        for snr in snrs_db:
            rep = evaluate_named_scene(est, "reference", dataclasses.replace(cfg, sensor_snr_db=snr))
            rows[label][f"{snr:g}"] = rep.metrics()
    heads = [f"{s:g} dB" if math.isfinite(s) else "noiseless" for s in snrs_db]
    lines = [
        "RMS single / aggregated (cm), sensor SNR per column",
        "",
        "| model | " + " | ".join(heads) + " |",
        "|---|" + "---|" * len(heads),
    ]
    for label, by_snr in rows.items():
        cells = [f"{100 * m['rms_single_m']:.1f} / {100 * m['rms_aggregated_m']:.1f}" for m in by_snr.values()]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    meta = {"positions": cfg.max_positions, "azimuths": cfg.n_azimuths, "runs": {k: str(v) for k, v in runs.items()}}
    (out / f"{name}.json").write_text(json.dumps({**meta, "rows": rows}, indent=1, default=float))
    (out / f"{name}.md").write_text("\n".join(lines) + "\n")
    return [out / f"{name}.json", out / f"{name}.md"]


def _epoch(run: Path) -> int | None:
    meta = json.loads((run / "checkpoint.json").read_text())
    return meta.get("epoch")


def bound_ratio(run: Path, out: Path, cfg: EvalConfig, name: str = "bound") -> list[Path]:
    """RMS of the model over the Cramér–Rao bound (models.physics.crb) on the same windows:
    same positions, azimuths, rotor constants and sensor SNR (`cfg.sensor_snr_db`, finite),
    single windows and aggregated over the azimuths."""
    from rotorloc.models.physics.crb import CRBConfig, bound_map
    from rotorloc.models.physics.spectral_model import SpectralConfig
    from rotorloc.sim.phase_loop import realize_phase

    # band_tol 1e-6 (the bound agrees with 1e-7 to 1e-9 relative): at the default 1e-9 a
    # learned plan's band reaches the ±128 cap and spectral_model's Taylor terms overflow
    # (x**j / math.factorial(j) with j ≥ 21: the int does not fit int64).
    crb_cfg = CRBConfig(spectral=SpectralConfig(band_tol=1e-6, taylor_tol=1e-9, dtype=torch.float64))

    if not math.isfinite(cfg.sensor_snr_db):
        raise ValueError("the bound needs a finite sensor SNR (--bound-snr-db)")
    out.mkdir(parents=True, exist_ok=True)
    est = NeuralEstimator.load(run)
    scene = load_scene("reference")
    positions = test_positions(scene, cfg)
    rep, offsets = evaluate_neural(est, scene, cfg, positions)
    cmd = realize_phase(est.commanded_phases(scene.period_samples).double(), math.inf, scene.period_s)
    phases = cmd if offsets is None else cmd[None] + offsets  # (R, N) or (P·J, R, N)
    bm = bound_map(scene, phases, cfg.sensor_snr_db, rep.positions_m, rep.azimuths_rad, crb_cfg)
    m, b = rep.metrics(), bm.summary()
    row = {
        "run": str(run),
        "estimator": est.name,
        "sensor_snr_db": cfg.sensor_snr_db,
        "positions": len(positions),
        "azimuths": cfg.n_azimuths,
        "rms_single_m": m["rms_single_m"],
        "crb_single_m": b["rms_single_m"],
        "ratio_single": m["rms_single_m"] / b["rms_single_m"],
        "rms_aggregated_m": m["rms_aggregated_m"],
        "crb_aggregated_m": b["rms_aggregated_m"],
        "ratio_aggregated": m["rms_aggregated_m"] / b["rms_aggregated_m"],
    }
    (out / f"{name}.json").write_text(json.dumps(row, indent=1, default=float))
    (out / f"{name}.md").write_text(
        "| sensor SNR | RMS single (cm) | bound single (cm) | ratio | RMS aggregated (cm) | bound aggregated (cm) "
        "| ratio |\n|---|---|---|---|---|---|---|\n"
        f"| {cfg.sensor_snr_db:g} dB | {100 * row['rms_single_m']:.2f} | {100 * row['crb_single_m']:.2f} "
        f"| {row['ratio_single']:.1f} | {100 * row['rms_aggregated_m']:.2f} | {100 * row['crb_aggregated_m']:.2f} "
        f"| {row['ratio_aggregated']:.1f} |\n"
    )
    return [out / f"{name}.json", out / f"{name}.md"]
