"""The one table: estimators × modulations × SNR × scenes, with the bound alongside.

Each row is one `models.harness.evaluate` run (single windows and the geometric median
over the azimuths of a position) plus, at finite SNR, the Cramér–Rao bound on the same
windows (`crb.bound_map`: √mean tr F⁻¹ per window and √mean tr (Σ_j F_j)⁻¹ per position)
and the efficiency RMS / bound. Every RMS and efficiency carries its 95 % interval: the
percentile bootstrap over the test positions, each resampled with all its windows (one
position's windows share its error, so they are not independent draws), 2,000 draws from a
fixed seed (`models.neural.intervals`); efficiency intervals resample error and bound
together. Written as `<name>.json`, the harness's `<name>.md`, and `<name>_full.md` with the
scene, bound and speed columns.
"""

from __future__ import annotations

import ast
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from rotorloc.models.estimators import build_estimator
from rotorloc.models.harness import EvalConfig, EvalReport, evaluate, spread_test_positions, write_table
from rotorloc.models.neural.intervals import efficiency_interval, rms_interval
from rotorloc.models.physics.crb import bound_map
from rotorloc.sim.config import load_scene
from rotorloc.sim.dataset import modulation_phases


@dataclass
class TableSpec:
    estimators: list[str]
    modulations: list[str]
    snrs_db: list[float]
    scenes: list[str] = field(default_factory=lambda: ["reference"])
    model_scene: str | None = None  # None: every estimator knows the true scene
    phase_snr_db: float = math.inf
    positions: int = 8
    azimuths: int = 16
    grid: int = 63
    bound: bool = True
    options: list[str] = field(default_factory=list)  # "estimator.key=value"
    out: str = "reports/eval"
    name: str = "table"
    seed: int = 1234
    batch: int = 32


def parse_options(items: list[str]) -> dict[str, dict]:
    """["ml.n_starts=2", …] → {"ml": {"n_starts": 2}} (values as Python literals, else strings)."""
    out: dict[str, dict] = {}
    for item in items:
        key, sep, value = item.partition("=")
        est, dot, opt = key.partition(".")
        if not sep or not dot or not est or not opt:
            raise ValueError(f"estimator option {item!r} must read NAME.KEY=VALUE, e.g. ml.n_starts=2")
        try:
            parsed = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            parsed = value
        out.setdefault(est, {})[opt] = parsed
    return out


def _interval_columns(report: EvalReport) -> dict:
    """The 95 % bootstrap intervals of the report's RMS errors, metres."""
    return {
        "rms_single_ci_m": list(rms_interval(report)),
        "rms_aggregated_ci_m": list(rms_interval(report, aggregated=True)),
    }


def _bound_columns(report: EvalReport, scene, phases, snr_db: float) -> dict:
    """The bound on the report's windows: √mean tr F⁻¹ over the accepted windows (the ones
    the RMS is over) and √mean tr (Σ_j F_j)⁻¹ over the positions with an aggregate; the
    efficiencies RMS / bound with their paired intervals."""
    bm = bound_map(
        scene,
        None if phases is None else phases.to(torch.float64),
        snr_db,
        report.positions_m,
        report.azimuths_rad,
    )
    ok, has = report.ok, report.ok.any(1)
    crb_single = float(np.sqrt(np.mean(bm.rms_single_m[ok] ** 2))) if ok.any() else math.nan
    crb_agg = float(np.sqrt(np.mean(bm.rms_aggregated_m[has] ** 2))) if has.any() else math.nan
    m = report.metrics()
    return {
        "crb_single_m": crb_single,
        "crb_aggregated_m": crb_agg,
        "efficiency_single": m["rms_single_m"] / crb_single,
        "efficiency_aggregated": m["rms_aggregated_m"] / crb_agg,
        "efficiency_single_ci": list(efficiency_interval(report, np.asarray(bm.rms_single_m))),
        "efficiency_aggregated_ci": list(efficiency_interval(report, np.asarray(bm.rms_aggregated_m), aggregated=True)),
    }


class _OnWindowsOf:
    """Another estimator run on a neural localizer's own windows (its plan and, if it was
    trained so, per-window rotor constants: `models.neural.report.evaluate_neural`)."""

    def __init__(self, est, neural) -> None:
        self.est, self.name, self._neural = est, est.name, neural

    def __getattr__(self, attr: str):  # plan, random_offsets, commanded_phases, … of the neural
        return getattr(self.__dict__["_neural"], attr)

    def estimate(self, signals, phases, azimuth_rad):
        return self.est.estimate(signals, phases, azimuth_rad)


def _runs_on(est, modulation: str, plan_owner) -> bool:
    """A trained estimator runs only on the modulation it was trained with."""
    if hasattr(est, "plan") and hasattr(est, "random_offsets"):  # neural: its own plan only
        return plan_owner is est
    own = getattr(est, "modulation", None)
    return own is None or (plan_owner is None and Path(modulation).stem == own)


def run_table(spec: TableSpec) -> list[Path]:
    """Rows: scene × modulation × SNR × estimator. The modulation `own` stands for each neural
    estimator's learned plan (every other estimator is then run on the same windows)."""
    options = parse_options(spec.options)
    reports: list[EvalReport] = []
    for scene_name in spec.scenes:
        scene = load_scene(scene_name)
        model_scene = scene if spec.model_scene is None else load_scene(spec.model_scene)
        estimators = [build_estimator(e, model_scene, options.get(e)) for e in spec.estimators]
        mods: list[tuple[str, object]] = []
        for mod in spec.modulations:
            if mod == "own":
                mods += [(e.plan.name, e) for e in estimators if hasattr(e, "plan") and hasattr(e, "random_offsets")]
            else:
                mods.append((mod, None))
        positions = spread_test_positions(scene, spec.positions, spec.grid)
        for mod, owner in mods:
            for snr in spec.snrs_db:
                cfg = EvalConfig(
                    n_side=spec.grid,
                    n_azimuths=spec.azimuths,
                    sensor_snr_db=snr,
                    phase_snr_db=spec.phase_snr_db,
                    noise_seed=spec.seed,
                    batch=spec.batch,
                )
                for est in estimators:
                    if not _runs_on(est, mod, owner):
                        continue
                    if owner is None:
                        phases = modulation_phases(mod, scene)
                        rep = evaluate(est, scene, phases, Path(mod).stem, cfg, positions=positions, progress=True)
                        window_phases = phases
                    else:
                        from rotorloc.models.neural.report import evaluate_neural

                        runner = est if est is owner else _OnWindowsOf(est, owner)
                        rep, offsets = evaluate_neural(runner, scene, cfg, positions)
                        rep.estimator, rep.modulation = est.name, mod
                        phases = owner.commanded_phases(scene.period_samples).double()
                        window_phases = phases if offsets is None else phases[None] + offsets
                    rep.extra.update({"scene": scene_name, "model_scene": spec.model_scene or scene_name})
                    rep.extra.update(_interval_columns(rep))
                    if spec.bound and math.isfinite(snr):
                        rep.extra.update(_bound_columns(rep, scene, window_phases, snr))
                    reports.append(rep)
                    write_table(reports, spec.out, spec.name)
                    _write_full(reports, Path(spec.out) / f"{spec.name}_full.md", spec)
    return [
        Path(spec.out) / f"{spec.name}.json",
        Path(spec.out) / f"{spec.name}.md",
        Path(spec.out) / f"{spec.name}_full.md",
    ]


def _cm(v: float | None, ci: list[float] | None = None) -> str:
    if v is None or not math.isfinite(v):
        return "—"
    return f"{100 * v:.3f}" + ("" if ci is None else f" [{100 * ci[0]:.2f}, {100 * ci[1]:.2f}]")


def _x(v: float | None, ci: list[float] | None = None) -> str:
    if v is None or not math.isfinite(v):
        return "—"
    return f"{v:.2f}" + ("" if ci is None else f" [{ci[0]:.2f}, {ci[1]:.2f}]")


def _write_full(reports: list[EvalReport], path: Path, spec: TableSpec) -> None:
    cols = [
        "scene",
        "model",
        "estimator",
        "modulation",
        "SNR dB",
        "RMS single cm",
        "RMS all cm",
        "bound single cm",
        "eff. single",
        "RMS agg. cm",
        "bound agg. cm",
        "eff. agg.",
        "failures",
        "ms/window",
    ]
    head = "| " + " | ".join(cols) + " |"
    lines = [
        f"Windows: {spec.positions} test positions (spread over the test split) × {spec.azimuths} "
        f"azimuths, phase SNR "
        f"{spec.phase_snr_db} dB, noise seed {spec.seed}. RMS single: the accepted windows; RMS all: "
        "every window, refused ones included; bound and efficiency over the accepted windows; "
        "aggregated: geometric median over the azimuths of a position. [brackets]: 95 % interval, "
        "percentile bootstrap over the positions (each with all its windows; error and bound "
        "resampled together for the efficiency), 2,000 draws, seed 0.",
        "",
        head,
        "|" + "---|" * 14,
    ]
    for r in reports:
        m, e = r.metrics(), r.extra
        cells = [
            e["scene"],
            e["model_scene"],
            r.estimator,
            r.modulation,
            r.config["sensor_snr_db"],
            _cm(m["rms_single_m"], e.get("rms_single_ci_m")),
            _cm(m["rms_single_all_m"]),
            _cm(e.get("crb_single_m")),
            _x(e.get("efficiency_single"), e.get("efficiency_single_ci")),
            _cm(m["rms_aggregated_m"], e.get("rms_aggregated_ci_m")),
            _cm(e.get("crb_aggregated_m")),
            _x(e.get("efficiency_aggregated"), e.get("efficiency_aggregated_ci")),
            f"{100 * m['failure_rate']:.1f} %",
            f"{1000 * m['seconds_per_window']:.0f}",
        ]
        lines.append("| " + " | ".join(str(c) for c in cells) + " |")
    path.write_text("\n".join(lines) + "\n")
