"""`rotorloc train`: train the neural localizer jointly with the phase plan (paper §VI-C).

rotorloc train --config configs/train/small.toml --out runs/small [--resume]
rotorloc train --config configs/train/small-3d.toml --out runs/small-3d   (the 3-D room: x, y, z)
torchrun --nproc_per_node 2 -m rotorloc.models.train_cli --config … --out …   (DDP)
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from pathlib import Path

from rotorloc.models.eval_cli import print_outputs


def train_command(args: argparse.Namespace) -> int:
    from rotorloc.models.neural.config import load_train_config

    cfg = load_train_config(args.config)  # checked before torch is imported
    if args.seed is not None:  # another draw of the same run (initial weights, data, noise)
        cfg = dataclasses.replace(cfg, seed=args.seed)
    if cfg.init_from is not None and not Path(cfg.init_from).is_dir():
        raise ValueError(f"{args.config}: init_from {cfg.init_from!r} is not a run directory")
    print(
        f"rotorloc train: {cfg.name}: {cfg.total_epochs} epochs × {cfg.steps_per_epoch} steps of "
        f"{cfg.batch_size} windows on {args.device} in scene {cfg.scene}; run directory {args.out}",
        file=sys.stderr,
        flush=True,
    )
    check_device(args.device)
    from rotorloc.models.neural.checkpoint import CheckpointError
    from rotorloc.models.neural.train import train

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
    print(format_metrics(cfg.name, args.out, metrics))
    return 0


def check_device(device: str) -> None:
    """A device this torch build can use (`--device cuda` on a CPU build: one line, exit 2)."""
    import torch

    try:
        dev = torch.device(device)
    except RuntimeError:
        raise ValueError(f"--device {device!r}: not a torch device (cpu, cuda, cuda:1, mps)") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        why = "this torch build has no CUDA" if torch.version.cuda is None else "no CUDA GPU is visible"
        raise ValueError(f"--device {device}: {why} (torch {torch.__version__}); use --device cpu")
    if dev.type == "cuda" and dev.index is not None and dev.index >= torch.cuda.device_count():
        raise ValueError(f"--device {device}: only {torch.cuda.device_count()} CUDA device(s) visible")
    if dev.type == "mps" and not torch.backends.mps.is_available():
        raise ValueError(f"--device {device}: MPS is not available on this machine; use --device cpu")


def format_metrics(name: str, out: str, metrics: dict) -> str:
    """The end of a training run as a person reads it: the validation error first, then the
    last epoch's numbers one per line (metrics.jsonl in the run directory has every epoch)."""
    m = dict(metrics)
    head = f"trained {name} → {out} (epoch {m.pop('epoch', '?')}, stage {m.pop('stage', '?')})"
    lines = [head]
    if "val_rms_m" in m:
        rel = m.pop("val_rms_rel", None)
        share = f" ({100 * rel:.1f} % of the position grid span)" if isinstance(rel, float) else ""
        label = "validation RMS error" + (" (x, y)" if "val_rms_z_m" in m else "")
        lines.append(f"  {label:28s} {100 * m.pop('val_rms_m'):.2f} cm{share}")
    if "val_rms_z_m" in m:  # a 3-D run
        lines.append(f"  {'validation RMS error (z)':28s} {100 * m.pop('val_rms_z_m'):.2f} cm")
    plan = Path(out) / "plan.json"
    if plan.is_file():
        lines.append(f"  {'phase plan':28s} {plan}")
    units = {"seconds": " s (last epoch)"}
    for key, value in m.items():
        shown = f"{value:.4g}" if isinstance(value, float) else str(value)
        lines.append(f"  {key.replace('_', ' '):28s} {shown}{units.get(key, '')}")
    return "\n".join(lines)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--config",
        required=True,
        help="training TOML (see configs/train/; scene = \"room3d-5x5x3\" trains x, y, z: small-3d.toml)",
    )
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
    if args.robustness_only:
        from rotorloc.models.neural.report import write_robustness

        sweep = (args.sweep_positions, args.sweep_azimuths)
        print_outputs(write_robustness(Path(args.run), Path(args.out), posthoc, *sweep))
        return 0
    print_outputs(
        write_report(
            Path(args.run),
            Path(args.out),
            args.positions,
            args.azimuths,
            posthoc,
            args.sweep_positions,
            args.sweep_azimuths,
        )
    )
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
    from rotorloc.models.neural.comparisons import compare_modulations

    runs = _labelled_runs(args.run, "learned=runs/small-e20")
    cfg = EvalConfig(n_azimuths=args.azimuths, max_positions=args.positions)
    print_outputs(compare_modulations(runs, Path(args.out), cfg, args.name))
    return 0


def snr_command(args: argparse.Namespace) -> int:
    from pathlib import Path

    from rotorloc.models.harness import EvalConfig
    from rotorloc.models.neural.comparisons import snr_sweep

    runs = _labelled_runs(args.run, "noiseless=models/data/neural_small_posthoc")
    cfg = EvalConfig(n_azimuths=args.azimuths, max_positions=args.positions)
    print_outputs(snr_sweep(runs, Path(args.out), cfg, args.snr_db, args.name))
    return 0


def bound_command(args: argparse.Namespace) -> int:
    from pathlib import Path

    from rotorloc.models.harness import EvalConfig
    from rotorloc.models.neural.comparisons import bound_ratio

    cfg = EvalConfig(n_azimuths=args.azimuths, max_positions=args.positions, sensor_snr_db=args.snr_db)
    print_outputs(bound_ratio(Path(args.run), Path(args.out), cfg, args.name))
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    add_arguments(subparsers.add_parser("train", help="train the neural localizer and the phases"))
    rp = subparsers.add_parser("train-report", help="evaluation report of a trained neural localizer")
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
    rp.add_argument(
        "--robustness-only",
        action="store_true",
        help="only the robustness sweep (of --posthoc if given, with its own plan, else of --run); "
        "main.* are left as they are",
    )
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
