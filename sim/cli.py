"""`rotorloc sim …`: forward-model pictures and datasets."""

from __future__ import annotations

import argparse

from rotorloc.sim.cli_types import positive_float, positive_int


def register(sub: argparse._SubParsersAction) -> None:
    sim = sub.add_parser("sim", help="forward model: pressure-field pictures, datasets, modulations")
    ss = sim.add_subparsers(dest="sim_command", metavar="SIM_COMMAND")
    ss.required = True

    field = ss.add_parser("field", help="pressure field in free space and in the room (paper Fig. 3) as PNG")
    field.add_argument("--config", default=None, help="setup TOML (default: the reference setup)")
    field.add_argument("--out", default="out/field.png", help="PNG to write")
    field.add_argument("--x", type=float, default=None, help="body x in m (default: room centre)")
    field.add_argument("--y", type=float, default=None, help="body y in m (default: room centre)")
    field.add_argument("--azimuth-deg", type=float, default=0.0, help="body azimuth in degrees")
    field.add_argument("--times-ms", type=str, default="0,5,10", help="comma-separated times in ms for the room panels")
    field.add_argument("--resolution-m", type=positive_float, default=0.04, help="pixel size in m")
    field.set_defaults(handler=_field)

    ds = ss.add_parser("dataset", help="write the paper's pose grid to HDF5 (sharded, resumable)")
    ds.add_argument("--config", default=None, help="setup TOML (default: the reference setup)")
    ds.add_argument("--out", required=True, help="HDF5 file to write (shards go beside it)")
    ds.add_argument("--grid", type=positive_int, default=63, help="positions per side")
    ds.add_argument("--azimuths", type=positive_int, default=64, help="azimuths per position")
    ds.add_argument("--modulation", default="constant", help="modulation preset or plan file")
    ds.add_argument("--shard-size", type=positive_int, default=4096, help="poses per shard")
    ds.add_argument("--rank", type=int, default=None, help="this worker's index (default: $RANK or 0)")
    ds.add_argument("--world-size", type=int, default=None, help="number of workers (default: $WORLD_SIZE or 1)")
    ds.add_argument("--merge", action="store_true", help="merge finished shards into --out and exit")
    ds.add_argument("--dtype", choices=["float32", "float64"], default="float32", help="sample type")
    ds.add_argument("--compile", action="store_true", help="torch.compile the synthesis (~3-30x faster, slow start)")
    ds.set_defaults(handler=_dataset)
    from rotorloc.sim.modulation_cli import register as _register_modulation

    _register_modulation(ss)  # noqa: E702, I001


def _field(args: argparse.Namespace) -> int:
    from rotorloc.sim.field import field_command

    return field_command(args)


def _dataset(args: argparse.Namespace) -> int:
    from rotorloc.sim.dataset import dataset_command

    return dataset_command(args)
