"""`rotorloc eval table` gives each RMS and efficiency its 95 % interval over test positions."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from rotorloc.models.estimators import ESTIMATORS, register_estimator
from rotorloc.models.harness import Estimate, spread_test_positions
from rotorloc.models.physics.eval_table import TableSpec, run_table
from rotorloc.sim.scene import Scene

CENTRE_M = (2.5, 2.5)


class _Centre:
    """Answers the room's centre for every window: its error is the position's distance to it,
    the same for every window of a position."""

    name = "centre"

    def estimate(self, signals, phases, azimuth_rad) -> Estimate:
        b = signals.shape[0]
        return Estimate(torch.tensor(CENTRE_M).expand(b, 2), None, torch.ones(b, dtype=torch.bool))


@pytest.fixture
def centre_estimator():
    register_estimator("centre", lambda scene, options: _Centre(), "test: the room's centre")
    yield
    del ESTIMATORS["centre"]


def test_the_table_intervals_resample_positions_and_hold_the_rms(tmp_path, centre_estimator):
    spec = TableSpec(["centre"], ["slow_sine"], [25.0], positions=4, azimuths=2, out=str(tmp_path), name="t")
    json_path, md_path, full_path = run_table(spec)
    (row,) = json.loads(json_path.read_text())
    err = np.linalg.norm(spread_test_positions(Scene(), 4) - CENTRE_M, axis=-1)  # (P,)
    assert row["rms_single_m"] == pytest.approx(np.sqrt(np.mean(err**2)))
    lo, hi = row["rms_single_ci_m"]
    assert err.min() <= lo < row["rms_single_m"] < hi <= err.max()
    # a position's windows are one draw: resampled windows would give single ≠ aggregated
    assert row["rms_aggregated_ci_m"] == pytest.approx([lo, hi])
    e_lo, e_hi = row["efficiency_single_ci"]
    assert e_lo < row["efficiency_single"] < e_hi
    assert row["efficiency_aggregated_ci"][0] < row["efficiency_aggregated"] < row["efficiency_aggregated_ci"][1]
    assert f"[{100 * lo:.2f}, {100 * hi:.2f}]" in md_path.read_text()
    assert f"{row['efficiency_single']:.2f} [{e_lo:.2f}, {e_hi:.2f}]" in full_path.read_text()
