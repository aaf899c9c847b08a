"""How close the maximum-likelihood localizer comes to the Cramér–Rao bound, and why not closer.

For each (modulation, SNR) the windows are seeded random poses over the allowed region
(uniform position, uniform azimuth), each SNR with its own noise draw. Per window the error
e = θ̂ − θ and the Fisher information F at the truth (`crb.fisher_information`) give

    efficiency     = √(Σ|e|² / Σ tr F⁻¹)                    (RMS over the bound's RMS)
    normalised     = √(mean eᵀ F e / 2)                      (1 for an efficient estimator:
                                                              eᵀFe ~ χ²₂ has mean 2)
    outlier        : eᵀ F e > 13.82 (χ²₂ 99.9 % point; an efficient Gaussian error
                     exceeds it once in 1000 windows) — the window left its basin
    inlier eff.    = normalised over the windows that are not outliers

each over the accepted windows (status `ok`), with a bootstrap 95 % interval over windows.
The same windows are fitted again with LM started at the truth ("oracle start"): it finds
the optimum of the true basin. A window whose grid-start optimum is worse than that by more
than one unit of χ² is a search failure (a better basin existed and the search missed it);
an outlier whose grid-start optimum is not worse than that (the oracle start found no better
point, or walked to the same far one) is the likelihood's own: its maximum lies in another
basin — the threshold effect, which a better search cannot remove (the data favour the
wrong place).
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from rotorloc.models.harness import simulate_windows
from rotorloc.models.physics.crb import CRBConfig, fisher_information
from rotorloc.models.physics.ml_estimator import FitStatus, MaximumLikelihoodLocalizer, MLConfig
from rotorloc.models.physics.spectral_model import SpectralModel
from rotorloc.sim.dataset import modulation_phases
from rotorloc.sim.scene import Scene

CHI2_2_999 = 13.8155  # χ²₂ 99.9 % point: −2 ln 0.001


@dataclass(frozen=True)
class EfficiencySpec:
    modulations: tuple[str, ...] = ("slow_sine", "gradual_frequency")
    snrs_db: tuple[float, ...] = (10.0, 20.0, 30.0, 40.0, 60.0)
    windows: int = 192
    margin_m: float = 0.93  # positions uniform over the paper's allowed square
    seed: int = 0
    bootstrap: int = 2000
    batch: int = 32


def _interval(values: np.ndarray, stat, n_boot: int, rng: np.random.Generator) -> tuple[float, float]:
    """Bootstrap 95 % interval of stat(resampled rows of values)."""
    if len(values) < 2:
        return math.nan, math.nan
    idx = rng.integers(0, len(values), size=(n_boot, len(values)))
    boot = np.array([stat(values[i]) for i in idx])
    return float(np.percentile(boot, 2.5)), float(np.percentile(boot, 97.5))


def outlier_threshold(dof: int) -> float:
    """χ²_dof 99.9 % point: an efficient Gaussian error's eᵀ F e exceeds it once in 1000 windows."""
    if dof == 2:
        return CHI2_2_999
    from scipy.stats import chi2

    return float(chi2.ppf(0.999, dof))


def window_statistics(err: np.ndarray, fisher: np.ndarray, ok: np.ndarray, n_boot: int, seed: int) -> dict:
    """Efficiency figures of errors (B, P) m against Fisher matrices (B, P, P) 1/m², over `ok`.

    P = 2 (x, y) or 3 (x, y, z in a 3-D room): eᵀ F e ~ χ²_P for an efficient estimator, so the
    normalised figure is √(mean eᵀFe / P) and an outlier is past χ²_P's 99.9 % point."""
    rng = np.random.default_rng(seed)
    e, f = err[ok], fisher[ok]
    dof = err.shape[-1]
    cut = outlier_threshold(dof)
    crb2 = np.trace(np.linalg.inv(f), axis1=-2, axis2=-1)  # tr F⁻¹ per window
    mahal = np.einsum("bi,bij,bj->b", e, f, e)
    rows = np.stack([(e**2).sum(-1), crb2, mahal], -1)

    def eff(r):
        return math.sqrt(r[:, 0].sum() / r[:, 1].sum())

    def norm(r):
        return math.sqrt(r[:, 2].mean() / dof)

    inl = rows[mahal <= cut]
    return {
        "accepted": int(ok.sum()),
        "refused_fraction": float(1 - ok.mean()),
        "rms_m": float(np.sqrt(rows[:, 0].mean())),
        "bound_rms_m": float(np.sqrt(rows[:, 1].mean())),
        "bound_median_m": float(np.median(np.sqrt(crb2))),
        "efficiency": eff(rows),
        "efficiency_ci": _interval(rows, eff, n_boot, rng),
        "normalised": norm(rows),
        "normalised_ci": _interval(rows, norm, n_boot, rng),
        "outlier_fraction": float((mahal > cut).mean()),
        "inlier_normalised": norm(inl) if len(inl) else math.nan,
        "inlier_normalised_ci": _interval(inl, norm, n_boot, rng),
        "outliers_all": np.nonzero(ok)[0][mahal > cut].tolist(),  # window indices
    }


def sweep_windows(
    spec: EfficiencySpec, scene: Scene, modulation: str
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(positions (W, 2), azimuths (W,), commanded phases (R, N)) of the sweep's windows.

    The same seed gives the same poses for every modulation (and for `threshold`)."""
    st = scene.tensors(torch.float32)
    v = np.asarray(scene.room.vertices_m)
    lo, hi = v.min(0) + spec.margin_m, v.max(0) - spec.margin_m
    ph = modulation_phases(modulation, scene)
    ph = torch.zeros(st.src_body.shape[0], scene.period_samples) if ph is None else ph
    gen = torch.Generator().manual_seed(spec.seed)
    pos = torch.as_tensor(lo, dtype=torch.float32) + torch.as_tensor(hi - lo, dtype=torch.float32) * torch.rand(
        spec.windows, 2, generator=gen
    )
    az = 2 * math.pi * torch.rand(spec.windows, generator=gen)
    return pos, az, ph


def fisher_at_0db(spec: EfficiencySpec, model: SpectralModel, poses: torch.Tensor, ph: torch.Tensor) -> np.ndarray:
    """F (W, 2, 2) at 0 dB sensor SNR: F(SNR) = F(0 dB) · 10^(SNR/10)."""
    with torch.no_grad():
        return torch.cat(
            [
                fisher_information(model, poses[i : i + spec.batch], ph.double(), 0.0)[0]
                for i in range(0, len(poses), spec.batch)
            ]
        ).numpy()


def efficiency_sweep(
    spec: EfficiencySpec, cfg: MLConfig | None = None, scene: Scene | None = None, posterior=None
) -> list[dict]:
    """Every (modulation, SNR) row; `posterior` (a `posterior_mean.PosteriorConfig`): the posterior-mean
    estimator on the ML fit of `cfg` instead of the ML estimate (the oracle-start fits stay ML)."""
    scene = scene or Scene()
    if posterior is None:
        est = MaximumLikelihoodLocalizer(scene, cfg or MLConfig())
    else:
        from dataclasses import replace

        from rotorloc.models.physics.posterior_mean import PosteriorMeanLocalizer

        est = PosteriorMeanLocalizer(scene, replace(posterior, ml=cfg or MLConfig()))
    crb_model = SpectralModel(scene, CRBConfig().spectral)
    st = scene.tensors(torch.float32)
    rows = []
    for mod in spec.modulations:
        pos, az, ph = sweep_windows(spec, scene, mod)
        poses = torch.cat([pos, az[:, None]], -1).double()
        f0 = fisher_at_0db(spec, crb_model, poses, ph)
        for k, snr in enumerate(spec.snrs_db):
            noise = torch.Generator().manual_seed(spec.seed + 1000 * (k + 1))
            fisher = f0 * 10.0 ** (snr / 10.0)
            row: dict = {"modulation": mod, "snr_db": snr, "windows": spec.windows}
            chi2: dict[str, np.ndarray] = {}
            with torch.no_grad():
                batches = [
                    simulate_windows(
                        st, pos[i : i + spec.batch], az[i : i + spec.batch], ph.float(), snr, math.inf, noise
                    )
                    for i in range(0, spec.windows, spec.batch)
                ]
            for label, start in (("grid", None), ("oracle", pos[:, None])):
                est_xy, ok, cost, cpu = [], [], [], 0.0
                for j, (sig, real) in enumerate(batches):
                    sl = slice(j * spec.batch, (j + 1) * spec.batch)
                    c0 = time.process_time()
                    with torch.no_grad():
                        fit = est.fit(sig, real, az[sl], None if start is None else start[sl])
                    cpu += time.process_time() - c0
                    est_xy.append(fit.position_m.double().numpy())
                    ok.append((fit.status == int(FitStatus.CONVERGED)).numpy())
                    cost.append((fit.cost / fit.noise_var.double()).numpy())  # χ² units
                err = np.concatenate(est_xy) - pos.double().numpy()
                stats = window_statistics(err, fisher, np.concatenate(ok), spec.bootstrap, spec.seed + k)
                stats["cpu_ms_per_window"] = 1000 * cpu / spec.windows
                stats["errors_m"] = err.tolist()  # per window, for `threshold` (interval errors)
                stats["accepted_mask"] = np.concatenate(ok).tolist()
                row[label] = stats
                chi2[label] = np.concatenate(cost)
            # the grid's optimum is worse than the true basin's by more than one unit of χ²:
            # a better basin existed and the search missed it
            row["search_failures"] = int((chi2["grid"] - chi2["oracle"] > 1.0).sum())
            row["likelihood_outliers"] = int(
                sum(chi2["grid"][i] - chi2["oracle"][i] <= 1.0 for i in row["grid"]["outliers_all"])
            )
            row["chi2_grid_minus_oracle"] = (chi2["grid"] - chi2["oracle"]).tolist()
            rows.append(row)
            print(_line(row), flush=True)
    return rows


def _ci(s: dict, key: str) -> str:
    lo, hi = s[f"{key}_ci"]
    return f"{s[key]:.2f} [{lo:.2f}, {hi:.2f}]"


def _line(r: dict) -> str:
    g, o = r["grid"], r["oracle"]
    return (
        f"| {r['modulation']} | {r['snr_db']:.0f} | {r['windows']} | {100 * g['bound_median_m']:.3f} "
        f"| {_ci(g, 'efficiency')} | {_ci(g, 'normalised')} | {_ci(g, 'inlier_normalised')} "
        f"| {100 * g['outlier_fraction']:.1f} % | {100 * g['refused_fraction']:.1f} % "
        f"| {r['search_failures']} | {r['likelihood_outliers']} "
        f"| {o['efficiency']:.2f} | {100 * o['outlier_fraction']:.1f} % | {g['cpu_ms_per_window']:.0f} |"
    )


HEADER = (
    "| modulation | SNR dB | windows | bound median cm | efficiency [95 % CI] | √(mean eᵀFe/2) [CI] "
    "| inliers √(eᵀFe/2) [CI] | outliers | refused | search failures | likelihood's own outliers "
    "| oracle-start eff. | oracle outliers | CPU ms/window |\n|" + "---|" * 14
)


def write_table(out: str | Path, name: str, payload: dict, command: str, about: str, header: str, lines: list[str]):
    """`name`.json (payload) and `name`.md (the command, `about` with the load at the end, the table) in `out`."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{name}.json").write_text(json.dumps(payload, indent=2, default=float))
    about = f"{about}load average {os.getloadavg()[0]:.1f} at the end. Definitions: `models/physics/{name}.py`."
    (out / f"{name}.md").write_text("\n".join([f"`{command}`", "", about, "", header, *lines, ""]))
    return [out / f"{name}.json", out / f"{name}.md"]


def write_report(rows: list[dict], spec: EfficiencySpec, out: str | Path, command: str) -> list[Path]:
    about = (
        f"{spec.windows} seeded random poses per modulation (uniform over the allowed square, margin "
        f"{spec.margin_m} m, uniform azimuth), an independent noise draw per SNR; statistics over the accepted "
        "windows; "
    )
    payload = {"spec": spec.__dict__, "rows": rows}
    return write_table(out, "efficiency", payload, command, about, HEADER, [_line(r) for r in rows])
