"""`rotorloc localize RECORDING --out DIR`: the companion's localizer, offline (companion.offline)."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "localize",
        help="run the companion's localizer on a recording (rotorloc companion/demo --record)",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("recording", help="HDF5 recording (format: companion/recording.py)")
    p.add_argument("--out", required=True, help="folder for windows.jsonl and summary.json")
    p.add_argument(
        "--estimator", default=None, help="localizer.estimator to use instead of the recording's configured one"
    )
    p.add_argument("--checkpoint", default=None, help="checkpoint for --estimator (neural, demod-net)")
    p.add_argument("--view-file", default=None, help="also write the companion's live view of the replay (.rrd)")
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    import asyncio
    import sys
    from pathlib import Path

    from rotorloc.companion.recording import RecordingError, load

    try:
        rec = load(args.recording)
        from rotorloc.companion import offline

        cfg = offline.config_of(rec)
    except RecordingError as exc:
        print(f"rotorloc localize: {exc}", file=sys.stderr)
        return 2
    import torch
    from rotorloc.companion.estimator import EstimatorLoadError, load_estimator
    from rotorloc.companion.estimator_worker import ThreadEstimator
    from rotorloc.sim.config import load_scene

    name = args.estimator or cfg.localizer.estimator
    ckpt = args.checkpoint if args.estimator else (args.checkpoint or cfg.localizer.checkpoint)
    scene = load_scene(cfg.localizer.scene)
    try:
        est = ThreadEstimator(load_estimator(name, scene, ckpt), scene.tensors(torch.float64))
    except EstimatorLoadError as exc:
        print(f"rotorloc localize: {exc}", file=sys.stderr)
        return 3
    view = None
    if args.view_file:
        from rotorloc.companion.config import ViewConfig
        from rotorloc.companion.liveview import LiveView

        view = LiveView.from_config(ViewConfig(mode="save", path=args.view_file), scene)
    print(f"rotorloc localize: {rec.path} ({rec.duration_s:.1f} s, {len(rec.plans)} plans), estimator {name}")
    try:
        rows, summary = asyncio.run(offline.replay(rec, est, view))
    except RecordingError as exc:
        print(f"rotorloc localize: {exc}", file=sys.stderr)
        return 2
    finally:
        if view is not None:
            view.close()
    out = Path(args.out)
    offline.write_outputs(out, rows, summary)
    rms = summary["aggregated_rms_xy_m"]
    print(
        f"  windows {summary['windows']}: published {summary['published']}, refused {summary['refused']}"
        + (f" ({', '.join(f'{k} {v}' for k, v in summary['refused_by_reason'].items())})" if summary["refused"] else "")
    )
    if rms is not None:
        print(
            f"  RMS xy against the recorded truth: single window {summary['single_window_rms_xy_m'] * 100:.1f} cm, "
            f"aggregated {rms * 100:.1f} cm"
        )
    print(f"  per window: {out / 'windows.jsonl'}; summary: {out / 'summary.json'}")
    return 0 if summary["published"] > 0 else 1
