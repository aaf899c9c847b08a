"""`rotorloc train`: train the neural localizer jointly with the phase plan (paper §VI-C).

rotorloc train --config configs/train/small.toml --out runs/small [--resume]
torchrun --nproc_per_node 2 -m models.train_cli --config … --out …   (DDP)
"""

from __future__ import annotations

import argparse
import sys


def train_command(args: argparse.Namespace) -> int:
    from models.neural.checkpoint import CheckpointError
    from models.neural.config import load_train_config
    from models.neural.train import train

    cfg = load_train_config(args.config)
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
        "--out", required=True, help="run directory: checkpoint, metrics.jsonl, plan.json"
    )
    p.add_argument("--resume", action="store_true", help="continue from the checkpoint in --out")
    p.add_argument("--max-epochs", type=int, default=None, help="stop after this many epochs")
    p.add_argument("--device", default="cpu", help="cpu or cuda")
    p.add_argument("--quiet", action="store_true", help="no progress bar or per-epoch lines")
    p.set_defaults(handler=train_command)


def report_command(args: argparse.Namespace) -> int:
    from pathlib import Path

    from models.neural.report import write_report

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


def main(argv: list[str] | None = None) -> int:
    """Entry point for `python -m models.train_cli` (torchrun)."""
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
