"""`rotorloc eval threshold`: the threshold-region references on an efficiency run's windows.

For each (modulation, SNR) row of a finished `rotorloc eval efficiency` run it rebuilds the
run's windows from its seed (`efficiency.sweep_windows`) and sets beside the stored ML errors:
the CRB, the interval-error prediction and the Ziv–Zakai bound (`threshold`), and the
exhaustive-search ML (`exhaustive_ml`), each as RMS over the accepted windows and as the ratio
ML / reference with a bootstrap 95 % interval over windows.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import torch
from rotorloc.models.physics.crb import CRBConfig
from rotorloc.models.physics.efficiency import (
    CHI2_2_999,
    EfficiencySpec,
    _interval,
    fisher_at_0db,
    sweep_windows,
    write_table,
)
from rotorloc.models.physics.exhaustive_ml import grid_search_outliers
from rotorloc.models.physics.posterior_mean import PosteriorConfig
from rotorloc.models.physics.spectral_model import SpectralModel
from rotorloc.models.physics.threshold import (
    AmbiguitySurface,
    Competitors,
    ThresholdConfig,
    interval_error_mse,
    ziv_zakai,
)
from rotorloc.sim.scene import Scene


def threshold_report(
    efficiency_json: list[str | Path], out: str | Path, command: str, cfg: ThresholdConfig | None = None
) -> list[Path]:
    """MIE, grid-search ML and ZZB on the windows of finished `rotorloc eval efficiency` runs, beside their errors."""
    cfg = cfg or ThresholdConfig()
    scene = Scene()
    surf = AmbiguitySurface(scene, cfg)
    crb_model = SpectralModel(scene, CRBConfig().spectral)
    rows = []
    for path in efficiency_json:
        path = Path(path)
        path = path / "efficiency.json" if path.is_dir() else path
        run = json.loads(path.read_text())
        spec = EfficiencySpec(**{k: tuple(v) if isinstance(v, list) else v for k, v in run["spec"].items()})
        cache: dict[str, tuple] = {}
        for r in run["rows"]:
            mod = r["modulation"]
            if mod not in cache:
                pos, az, ph = sweep_windows(spec, scene, mod)
                poses = torch.cat([pos, az[:, None]], -1).double()
                comp = surf.competitors(pos, az, ph, keep_differences=True)
                f0 = fisher_at_0db(spec, crb_model, poses, ph)
                snrs = [x["snr_db"] for x in run["rows"] if x["modulation"] == mod]
                searched = [x for x in snrs if x <= cfg.search_max_snr_db]
                gml = grid_search_outliers(surf, comp, f0, searched, cfg.search_draws, seed=spec.seed)
                gml.update({x: None for x in snrs if x not in searched})
                comp.differences = None
                cache[mod] = (comp, f0, gml)
            comp, f0, gml = cache[mod]
            mmse = r["snr_db"] <= cfg.mmse_max_snr_db
            rows.append(_row(r, comp, f0, gml[r["snr_db"]], spec, cfg.grid_spacing_m if mmse else 0.0))
            print(_line(rows[-1]), flush=True)
    payload = {"config": repr(cfg), "rows": rows}
    return write_table(out, "threshold", payload, command, "", HEADER, [_line(r) for r in rows])


def _row(r: dict, comp: Competitors, f0: np.ndarray, gml: tuple, spec: EfficiencySpec, mmse_grid_m: float) -> dict:
    """One (modulation, SNR) row: the ML errors of an efficiency run against CRB, MIE, grid-search ML, ZZB,
    and (`mmse_grid_m` > 0) the posterior mean on the windows a grid of that spacing resolves."""
    snr = r["snr_db"]
    scale = 10.0 ** (-snr / 10.0)
    var_axes = np.diagonal(np.linalg.inv(f0), axis1=-2, axis2=-1) * scale  # (W, 2) CRB per axis
    crb = var_axes.sum(-1)
    diag = (1 / f0[:, 0, 0] + 1 / f0[:, 1, 1]) * scale  # the axis-aligned ZZB's high-SNR limit
    mse, p_out = interval_error_mse(comp, crb, snr)
    zzb = ziv_zakai(comp, f0 * comp.power[:, None, None], snr)
    g = r["grid"]
    ok = np.asarray(g["accepted_mask"], dtype=bool)
    err = np.asarray(g["errors_m"])
    if gml is None:  # not searched (above `search_max_snr_db`): the local bound
        gml = (np.full(len(crb), np.nan), np.zeros(len(crb)), np.full(len(crb), np.nan))
    gml_mse = np.where(np.isnan(gml[0]), crb, (1 - gml[0]) * crb + gml[1])  # `exhaustive_ml`
    # the posterior mean (`exhaustive_ml`), where the grid resolves the true basin: its CRB standard
    # deviation ≥ h / grid_per_sigma along both axes, the posterior-mean localizer's rule (a window
    # pinned by a near wall's image, σ ≈ 1 mm, is not: the grid misses its basin and the sum its mass)
    per_sigma = PosteriorConfig.grid_per_sigma
    resolved = (np.sqrt(var_axes) >= mmse_grid_m / per_sigma).all(-1) & (mmse_grid_m > 0)
    mmse_mse = np.where(resolved, gml[2], np.nan)
    rows = np.stack([(err**2).sum(-1), crb, mse, zzb, diag, gml_mse, mmse_mse], -1)[ok]
    res = resolved[ok]
    rng = np.random.default_rng(spec.seed)

    def vs(col: int):
        return lambda x: math.sqrt(x[:, 0].sum() / x[:, col].sum())

    # where the observed outliers landed: nearer a predicted sidelobe θ_k than half its distance
    # from the truth (the noise moves a shallow sidelobe's minimum by tens of cm at 10 dB)
    landed = [
        bool(
            len(comp.offsets_m[i])
            and (
                np.linalg.norm(comp.offsets_m[i] - err[i], axis=-1) < 0.5 * np.linalg.norm(comp.offsets_m[i], axis=-1)
            ).any()
        )
        for i in g["outliers_all"]
    ]
    out = {
        "modulation": r["modulation"],
        "snr_db": snr,
        "windows": int(ok.sum()),
        "rms_m": math.sqrt(rows[:, 0].mean()),
        "crb_rms_m": math.sqrt(rows[:, 1].mean()),
        "mie_rms_m": math.sqrt(rows[:, 2].mean()),
        "zzb_rms_m": math.sqrt(rows[:, 3].mean()),
        "zzb_high_snr_limit_rms_m": math.sqrt(rows[:, 4].mean()),
        "mie_over_crb": math.sqrt(rows[:, 2].sum() / rows[:, 1].sum()),
        "zzb_over_its_limit": math.sqrt(rows[:, 3].sum() / rows[:, 4].sum()),
        "predicted_outliers": float(p_out[ok].sum()),
        "gml_rms_m": math.sqrt(rows[:, 5].mean()),
        "gml_outliers": float(gml[0][ok].sum()),  # nan: not searched
        "gml_mse_m2": gml_mse.tolist(),
        # over the resolved windows; nan: not computed (above `mmse_max_snr_db`)
        "mmse_resolved_windows": int(res.sum()),
        "mmse_over_crb": math.sqrt(rows[res, 6].sum() / rows[res, 1].sum()) if res.any() else math.nan,
        # no estimator's RMS / CRB over all the windows can be lower (the others' MSE ≥ 0)
        "mmse_lower_limit": math.sqrt(rows[res, 6].sum() / rows[:, 1].sum()) if res.any() else math.nan,
        "ml_over_crb_resolved": math.sqrt(rows[res, 0].sum() / rows[res, 1].sum()) if res.any() else math.nan,
        "mmse_mse_m2": mmse_mse.tolist(),
        "observed_outliers": len(g["outliers_all"]),
        "likelihood_outliers": r["likelihood_outliers"],
        "outliers_at_a_sidelobe": int(sum(landed)),
        "competitors_median": float(np.median([len(d) for d in comp.distance_sq])),
        "mie_mse_m2": mse.tolist(),
        "zzb_terms_m2": zzb.tolist(),
        "outlier_probability": p_out.tolist(),
        "chi2_outlier_threshold": CHI2_2_999,
    }
    for name, col in (("crb", 1), ("mie", 2), ("zzb", 3), ("gml", 5)):
        out[f"vs_{name}"] = vs(col)(rows)
        out[f"vs_{name}_ci"] = _interval(rows, vs(col), spec.bootstrap, rng)
    out["vs_mmse"], out["vs_mmse_ci"] = math.nan, (math.nan, math.nan)  # ML / MMSE on the resolved windows
    if res.sum() > 1:
        out["vs_mmse"] = vs(6)(rows[res])
        out["vs_mmse_ci"] = _interval(rows[res], vs(6), spec.bootstrap, rng)
    return out


def _ci(r: dict, key: str) -> str:
    if math.isnan(r[key]):
        return "—"
    lo, hi = r[f"{key}_ci"]
    return f"{r[key]:.2f} [{lo:.2f}, {hi:.2f}]"


def _line(r: dict) -> str:
    gml_out = "—" if math.isnan(r["gml_outliers"]) else f"{r['gml_outliers']:.1f}"
    mmse = (
        "—"
        if math.isnan(r["mmse_over_crb"])
        else f"{r['mmse_lower_limit']:.2f} ({r['mmse_over_crb']:.2f}, ML {r['ml_over_crb_resolved']:.2f}; "
        f"{r['mmse_resolved_windows']} of {r['windows']})"
    )
    return (
        f"| {r['modulation']} | {r['snr_db']:.0f} | {r['windows']} | {100 * r['crb_rms_m']:.3f} "
        f"| {100 * r['zzb_rms_m']:.3f} ({r['zzb_over_its_limit']:.2f}) | {100 * r['mie_rms_m']:.3f} "
        f"| {100 * r['gml_rms_m']:.3f} | {mmse} | {100 * r['rms_m']:.3f} | {_ci(r, 'vs_crb')} | {_ci(r, 'vs_zzb')} "
        f"| {_ci(r, 'vs_mie')} | {_ci(r, 'vs_gml')} | {_ci(r, 'vs_mmse')} "
        f"| {r['predicted_outliers']:.1f} | {gml_out} "
        f"| {r['observed_outliers']} ({r['likelihood_outliers']}) "
        f"| {r['outliers_at_a_sidelobe']} |"
    )


HEADER = (
    "| modulation | SNR dB | windows | CRB RMS cm | ZZB RMS cm (÷ its high-SNR limit) | MIE RMS cm "
    "| grid-search ML RMS cm | MMSE: any estimator's RMS ÷ CRB ≥ (on the windows the grid resolves: MMSE ÷ CRB, "
    "ML ÷ CRB; how many) | estimator RMS cm | ML / CRB [95 % CI] "
    "| ML / ZZB [95 % CI] | ML / MIE [95 % CI] | ML / grid-search ML [95 % CI] | ML / MMSE, resolved [95 % CI] "
    "| MIE outliers Σ P_k | grid-search ML outliers | observed outliers "
    "(likelihood's own) | of those at a MIE sidelobe (nearer it than ½ its offset) |\n|" + "---|" * 18
)
