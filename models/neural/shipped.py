"""Where the shipped neural checkpoint lives: a light module (pathlib only), so that command-line
help texts can name the default without importing torch (`companion.cli` registers every
subcommand on each call)."""

from __future__ import annotations

from pathlib import Path

DATA_DIR = Path(__file__).resolve().parent.parent / "data"

# The shipped default: `small` after its network-only stage (best single windows); the
# model trained on through the aggregation is `data/neural_small` (best aggregated).
SHIPPED_DIR = DATA_DIR / "neural_small_posthoc"
# The default in a 3-D room: `configs/train/small-3d.toml` trained in room3d-5x5x3 (x, y, z, the
# barometer as input; benchmarks/RESULTS.md, "the neural localizer trained in the 3-D room").
SHIPPED_DIR_3D = DATA_DIR / "neural_small_3d"


def shipped_dir(room_3d: bool) -> Path:
    """The shipped checkpoint for a room of this kind (a checkpoint only localizes in its own)."""
    return SHIPPED_DIR_3D if room_3d else SHIPPED_DIR


def shown(path: Path) -> str:
    """`path` as a help text shows it: relative to the repository (models/data/…)."""
    return str(path.relative_to(DATA_DIR.parent.parent)) if path.is_relative_to(DATA_DIR.parent.parent) else str(path)
