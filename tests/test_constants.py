"""One home for each fact: the window, the period grid and the microphone ring are defined in sim.constants."""

from __future__ import annotations

import io
import tokenize
from pathlib import Path

from rotorloc.sim.config import load_scene
from rotorloc.sim.constants import MIC_COUNT, MIC_RING_RADIUS_M, PERIOD_SAMPLES, WINDOW_SAMPLES
from rotorloc.sim.scene import Scene

ROOT = Path(__file__).resolve().parents[1]
FACTS = {"1025": "WINDOW_SAMPLES", "1024": "PERIOD_SAMPLES", "0.9144": "MIC_RING_RADIUS_M"}
# 1024 is also a plain size (queue lengths, channel widths, KiB): only these are the period grid
NOT_THE_PERIOD = {
    "maxlen",
    "maxsize",
    "d_model",
    "hidden",
    "block_frames",
    "period_frames",
    "_MAX_CELLS",
    "val_windows",
    "ff_dim",  # the paper network's feed-forward width
    "chunks=",  # HDF5 storage chunks
}
NOT_THE_PERIOD |= {"grid[:1024]"}  # a count of poses in a benchmark


def test_the_constants_are_those_of_the_reference_scene():
    scene = Scene()
    assert scene.period_samples == PERIOD_SAMPLES == 1024 and WINDOW_SAMPLES == PERIOD_SAMPLES + 1
    ref = load_scene("reference")
    assert len(ref.mics.positions_m) == MIC_COUNT
    assert all(abs((x * x + y * y) ** 0.5 - MIC_RING_RADIUS_M) < 1e-12 for x, y in ref.mics.positions_m)


def test_no_module_repeats_a_constant_as_a_number():
    offenders = []
    for top in ("sim", "models", "companion", "benchmarks", "tools"):
        for path in sorted((ROOT / top).rglob("*.py")):
            rel = str(path.relative_to(ROOT))
            if rel == "sim/constants.py":
                continue
            tokens = tokenize.generate_tokens(io.StringIO(path.read_text()).readline)
            for tok in tokens:
                if tok.type != tokenize.NUMBER or tok.string not in FACTS:
                    continue
                line = tok.line
                if tok.string == "1024" and (any(n in line for n in NOT_THE_PERIOD) or "/ 1024" in line):
                    continue
                offenders.append(f"{rel}:{tok.start[0]} {tok.string} (use {FACTS[tok.string]}): {line.strip()}")
    assert offenders == []
