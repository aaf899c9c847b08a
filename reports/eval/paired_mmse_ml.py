"""Paired intervals for "the posterior mean is below ML in every 10 dB row" (reports/ISSUE5.md).

    .venv/bin/python reports/eval/paired_mmse_ml.py [reports/eval/efficiency_576_s4]

The two estimators ran on the same 576 windows and noise draws per modulation (one draw per
window). Their RMS ratio MMSE / ML is resampled by windows — pairs kept together, so the
interval covers the sampling of poses and noise that one draw per window leaves — over the
windows both accepted (bootstrap 95 %, 4,000 resamples, seed 0). Prints a Markdown table.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

N_BOOT = 4000


def errors(path: Path, snr_db: float) -> tuple[np.ndarray, np.ndarray]:
    rows = json.loads(path.read_text())["rows"]
    row = next(r for r in rows if r["snr_db"] == snr_db)["grid"]
    err = np.asarray(row["errors_m"], dtype=float)
    return np.sum(err**2, -1), np.asarray(row["accepted_mask"], dtype=bool)


def main(root: Path) -> None:
    rng = np.random.default_rng(0)
    print("| modulation | SNR (dB) | windows | RMS MMSE / ML | 95 % interval | P(ratio ≥ 1), bootstrap |")
    print("|---|---|---|---|---|---|")
    for mod in sorted(p.name for p in (root / "ml").iterdir()):
        for snr in (10.0, 20.0):
            sq_ml, ok_ml = errors(root / "ml" / mod / "efficiency.json", snr)
            sq_mm, ok_mm = errors(root / "mmse" / mod / "efficiency.json", snr)
            both = ok_ml & ok_mm
            a, b = sq_mm[both], sq_ml[both]
            idx = rng.integers(0, len(a), (N_BOOT, len(a)))
            boot = np.sqrt(a[idx].mean(1) / b[idx].mean(1))
            lo, hi = np.quantile(boot, [0.025, 0.975])
            ratio = np.sqrt(a.mean() / b.mean())
            print(f"| {mod} | {snr:g} | {both.sum()} | {ratio:.3f} | [{lo:.3f}, {hi:.3f}] | {np.mean(boot >= 1):.3f} |")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path("reports/eval/efficiency_576_s4"))
