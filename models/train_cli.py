"""`rotorloc train`: train the neural localizer jointly with the phase plan (paper §VI-C).

rotorloc train --config configs/train/small.toml --out runs/small [--resume]
torchrun --nproc_per_node 2 -m rotorloc.models.train_cli --config … --out …   (DDP)
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys


def train_command(args: argparse.Namespace) -> int:
    from rotorloc.models.neural.checkpoint import CheckpointError
    from rotorloc.models.neural.config import load_train_config
    from rotorloc.models.neural.train import train

    cfg = load_train_config(args.config)
    if args.seed is not None:  # another draw of the same run (initial weights, data, noise)
        cfg = dataclasses.replace(cfg, seed=args.seed)
    try:
        metrics = train(
            cfg,
            args.out,
            resume=args.resume,
            progress=not args.quiet,
            device=args.device,
            max_epochs=args.max_epochs,
        )
    except CheckpointError as exc:
        raise ValueError(str(exc)) from None
    print(f"trained {cfg.name}: {metrics}")
    return 0


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", required=True, help="training TOML (see configs/train/)")
    p.add_argument(
        "--out",
        required=True,
        help="run directory: checkpoint, metrics.jsonl, and plan.json + governor.txt (the learned "
        "plan after the hard limits, rewritten with every checkpoint, so a --max-epochs run has one)",
    )
    p.add_argument("--resume", action="store_true", help="continue from the checkpoint in --out")
    p.add_argument("--max-epochs", type=int, default=None, help="stop after this many epochs")
    p.add_argument("--device", default="cpu", help="cpu or cuda (default %(default)s)")
    p.add_argument("--seed", type=int, default=None, help="override the config's seed")
    p.add_argument("--quiet", action="store_true", help="no progress bar or per-epoch lines")
    p.set_defaults(handler=train_command)


def report_command(args: argparse.Namespace) -> int:
    from pathlib import Path

    from rotorloc.models.neural.report import write_report

    posthoc = Path(args.posthoc) if args.posthoc else None
    for path in write_report(
        Path(args.run),
        Path(args.out),
        args.positions,
        args.azimuths,
        posthoc,
        args.sweep_positions,
        args.sweep_azimuths,
    ):
        print(path)
    return 0


def _labelled_runs(items: list[str], example: str) -> dict:
    """--run LABEL=DIR arguments as {label: Path}."""
    from pathlib import Path

    runs = {}
    for item in items:
        label, sep, path = item.partition("=")
        if not sep:
            raise ValueError(f"--run {item!r}: expected LABEL=DIR (e.g. {example})")
        runs[label] = Path(path)
    return runs


def compare_command(args: argparse.Namespace) -> int:
    from pathlib import Path

    from rotorloc.models.harness import EvalConfig
    from rotorloc.models.neural.report import compare_modulations

    runs = _labelled_runs(args.run, "learned=runs/small-e20")
    cfg = EvalConfig(n_azimuths=args.azimuths, max_positions=args.positions)
    for path in compare_modulations(runs, Path(args.out), cfg, args.name):
        print(path)
    return 0


def snr_command(args: argparse.Namespace) -> int:
    from pathlib import Path

    from rotorloc.models.harness import EvalConfig
    from rotorloc.models.neural.report import snr_sweep

    runs = _labelled_runs(args.run, "noiseless=models/data/neural_small_posthoc")
    cfg = EvalConfig(n_azimuths=args.azimuths, max_positions=args.positions)
    for path in snr_sweep(runs, Path(args.out), cfg, args.snr_db, args.name):
        print(path)
    return 0


def bound_command(args: argparse.Namespace) -> int:
    from pathlib import Path

    from rotorloc.models.harness import EvalConfig
    from rotorloc.models.neural.report import bound_ratio

    cfg = EvalConfig(n_azimuths=args.azimuths, max_positions=args.positions, sensor_snr_db=args.snr_db)
    for path in bound_ratio(Path(args.run), Path(args.out), cfg, args.name):
        print(path)
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    add_arguments(subparsers.add_parser("train", help="train the neural localizer and the phases"))
    rp = subparsers.add_parser(
        "train-report", help="evaluation report of a trained neural localizer"
    )
    rp.add_argument("--run", required=True, help="run directory (checkpoint, plan.json)")
    rp.add_argument(
        "--posthoc",
        default=None,
        help="run directory of the model before the aggregation stage (post-hoc aggregation row)",
    )
    rp.add_argument("--out", required=True, help="report folder")
    rp.add_argument("--positions", type=int, default=24, help="test positions (first N)")
    rp.add_argument("--azimuths", type=int, default=64, help="azimuths per position")
    rp.add_argument("--sweep-positions", type=int, default=8)
    rp.add_argument("--sweep-azimuths", type=int, default=16)
    rp.set_defaults(handler=report_command)
    cp = subparsers.add_parser(
        "train-compare", help="neural localizers of different modulations on the same test windows (Fig. 6)"
    )
    cp.add_argument("--run", action="append", required=True, help="LABEL=DIR, repeated; 'learned' is the reference")
    cp.add_argument("--out", required=True, help="report folder")
    cp.add_argument("--name", default="fig6", help="file stem of the table and figure")
    cp.add_argument("--positions", type=int, default=24, help="test positions (spread over the test split)")
    cp.add_argument("--azimuths", type=int, default=32, help="azimuths per position")
    cp.set_defaults(handler=compare_command)
    sp = subparsers.add_parser("train-snr", help="neural localizers at several sensor SNRs on the same test windows")
    sp.add_argument("--run", action="append", required=True, help="LABEL=DIR, repeated")
    sp.add_argument("--out", required=True, help="report folder")
    sp.add_argument("--name", default="snr_sweep", help="file stem of the table")
    sp.add_argument(
        "--snr-db",
        type=float,
        nargs="+",
        default=[5.0, 15.0, 20.0, 25.0, 35.0, math.inf],
        help="sensor SNRs in dB (inf: noiseless)",
    )
    sp.add_argument("--positions", type=int, default=16, help="test positions (spread over the test split)")
    sp.add_argument("--azimuths", type=int, default=16, help="azimuths per position")
    sp.set_defaults(handler=snr_command)
    bp = subparsers.add_parser("train-bound", help="neural RMS over the Cramér–Rao bound on the same windows")
    bp.add_argument("--run", required=True, help="run directory")
    bp.add_argument("--out", required=True, help="report folder")
    bp.add_argument("--name", default="bound", help="file stem")
    bp.add_argument("--snr-db", type=float, default=25.0, help="sensor SNR of the windows and the bound")
    bp.add_argument("--positions", type=int, default=12)
    bp.add_argument("--azimuths", type=int, default=16)
    bp.set_defaults(handler=bound_command)


def main(argv: list[str] | None = None) -> int:
    """Entry point for `python -m rotorloc.models.train_cli` (torchrun)."""
    parser = argparse.ArgumentParser(prog="rotorloc train")
    add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return args.handler(args)
    except (ValueError, FileNotFoundError) as exc:
        print(f"rotorloc train: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
