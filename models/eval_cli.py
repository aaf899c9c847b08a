"""`rotorloc eval …`: every estimator × modulation × SNR on the shared harness, with the bound.

    rotorloc eval table --estimators ml --modulations constant,slow_sine --snr inf,25 \
        --positions 8 --azimuths 16 --out reports/eval --name reference
    rotorloc eval bound-maps --modulations constant,slow_sine --snr 25 --out reports/crb
    rotorloc eval efficiency --modulations slow_sine --snr 10,25,60 --windows 192
    rotorloc eval threshold reports/eval/efficiency --out reports/eval/threshold

Only argparse at module level; the handlers import the models lazily.
"""

from __future__ import annotations

import argparse

DEFAULT_MODULATIONS = "constant,slow_sine,fast_sine,gradual_frequency,offset,offset_quadrature"


def print_outputs(paths: list, show: tuple[str, ...] = (".md",)) -> None:
    """The result a person came for, then where it was written: the text of each written
    file ending in one of `show` (a Markdown table), skipping the `_full` variants."""
    from pathlib import Path

    for path in map(Path, paths):
        if path.suffix in show and not path.stem.endswith("_full") and path.is_file():
            print(path.read_text().rstrip(), end="\n\n")
    for path in paths:
        print(f"wrote {path}")


def recorded_command(argv: list[str]) -> str:
    """The command line written at the top of a report, with paths relative to the working directory.

    A report records how to regenerate it; an absolute path (`/home/me/rotorloc/reports/…`) would
    tie it to one machine.
    """
    import os
    import shlex

    def rel(arg: str) -> str:
        flag, eq, value = arg.partition("=") if arg.startswith("--") else ("", "", arg)
        if os.path.isabs(value):
            try:
                value = os.path.relpath(value)
            except ValueError:  # another drive (Windows)
                pass
        return f"{flag}{eq}{value}"

    return shlex.join(["rotorloc", *(rel(a) for a in argv)])


def _csv(text: str) -> list[str]:
    return [t.strip() for t in text.split(",") if t.strip()]


def register(sub: argparse._SubParsersAction) -> None:
    ev = sub.add_parser("eval", help="evaluate localizers against each other and the Cramér–Rao bound")
    es = ev.add_subparsers(dest="eval_command", metavar="EVAL_COMMAND")
    es.required = True

    tb = es.add_parser("table", help="estimators × modulations × SNR (single and aggregated) into reports")
    tb.add_argument(
        "--estimators",
        default="ml",
        help="comma-separated registered estimators (models.estimators)",
    )
    tb.add_argument("--modulations", default=DEFAULT_MODULATIONS, help="comma-separated presets or plan files")
    tb.add_argument("--snr", default="inf,25", help="comma-separated sensor SNRs in dB (inf = noiseless)")
    tb.add_argument("--phase-snr", type=float, default=float("inf"), help="phase SNR in dB (shaft-angle loop)")
    tb.add_argument("--scenes", default="reference", help="comma-separated setups the windows are simulated in")
    tb.add_argument(
        "--model-scene",
        default=None,
        help="setup the estimators assume (default: each true scene; 'reference' = mismatch sweep)",
    )
    tb.add_argument("--positions", type=int, default=8, help="test positions (first N of the test split)")
    tb.add_argument("--azimuths", type=int, default=16, help="azimuths per position")
    tb.add_argument("--grid", type=int, default=63, help="positions per side of the paper's grid")
    tb.add_argument("--no-bound", action="store_true", help="skip the Cramér–Rao bound columns")
    tb.add_argument(
        "--option",
        action="append",
        default=[],
        help="estimator option NAME.KEY=VALUE (e.g. ml.n_starts=2), repeatable",
    )
    tb.add_argument("--out", default="reports/eval", help="output folder")
    tb.add_argument("--name", default="table", help="table file stem")
    tb.add_argument("--seed", type=int, default=1234, help="noise seed")
    tb.set_defaults(handler=_table)

    bm = es.add_parser("bound-maps", help="Cramér–Rao bound maps over the room per modulation (PNG + JSON)")
    bm.add_argument("--modulations", default=DEFAULT_MODULATIONS)
    bm.add_argument("--snr", type=float, default=25.0, help="sensor SNR in dB")
    bm.add_argument("--scene", default="reference")
    bm.add_argument("--grid", type=int, default=15, help="positions per side of the map")
    bm.add_argument("--azimuths", type=int, default=8, help="azimuths per position (single: their RMS)")
    bm.add_argument("--out", default="reports/crb")
    bm.set_defaults(handler=_bound_maps)

    ds = es.add_parser("design", help="modulation minimising the Cramér–Rao bound under the hard limits")
    ds.add_argument("--snr", type=float, default=25.0)
    ds.add_argument("--objective", choices=["mean", "worst"], default="mean")
    ds.add_argument("--steps", type=int, default=20)
    ds.add_argument("--grid", type=int, default=3, help="design positions per side")
    ds.add_argument("--azimuths", type=int, default=2, help="design azimuths per position")
    ds.add_argument("--compare", default=DEFAULT_MODULATIONS, help="modulations to compare with")
    ds.add_argument("--out", default="reports/design")
    ds.set_defaults(handler=_design)

    ef = es.add_parser("efficiency", help="ML localizer vs the bound: CI, outliers, search failures vs SNR")
    ef.add_argument(
        "--estimator",
        choices=["ml", "mmse"],
        default="ml",
        help="ml: maximum likelihood; mmse: its posterior mean under a uniform prior (options mmse.KEY=VALUE)",
    )
    ef.add_argument("--modulations", default="slow_sine,gradual_frequency")
    ef.add_argument("--snr", default="10,20,30,40,60", help="comma-separated sensor SNRs in dB")
    ef.add_argument("--windows", type=int, default=192, help="seeded random poses per modulation")
    ef.add_argument("--seed", type=int, default=0)
    ef.add_argument(
        "--option",
        action="append",
        default=[],
        help="ML option ml.KEY=VALUE (e.g. ml.n_starts=6, ml.separable_spacing_m=0.2), repeatable",
    )
    ef.add_argument("--out", default="reports/eval/efficiency")
    ef.set_defaults(handler=_efficiency)

    th = es.add_parser(
        "threshold",
        help="ML error in the threshold region: interval-error (MIE) prediction on efficiency runs' windows",
    )
    th.add_argument("efficiency", nargs="+", help="efficiency.json files (or their folders) of `eval efficiency`")
    th.add_argument("--grid-spacing", type=float, default=0.05, help="ambiguity-surface grid spacing in m")
    th.add_argument(
        "--mmse-max-snr",
        type=float,
        default=10.0,  # ThresholdConfig.mmse_max_snr_db
        help="posterior mean up to this SNR (dB): where the grid resolves the basin (≈ 1.5 × its σ per axis)",
    )
    th.add_argument("--out", default="reports/eval/threshold")
    th.set_defaults(handler=_threshold)

    dn = es.add_parser("demod-train", help="train the small network on the rotor-separable features")
    dn.add_argument("--modulation", default="offset_quadrature", help="a modulation that separates the rotors")
    dn.add_argument("--windows", type=int, default=65536, help="training windows")
    dn.add_argument("--epochs", type=int, default=60)
    dn.add_argument(
        "--scene", default="reference", help="a sim/data/setups name; a 3-D room trains (x, y, z) with a height input"
    )
    dn.add_argument("--out", default="models/physics/demod_net")
    dn.set_defaults(handler=_demod_train)

    sl = es.add_parser("slam", help="joint room-parameter + position fit over several windows")
    sl.add_argument(
        "--truth",
        default="area_factor=1.15,aspect=1.1,shear_rad=0.0873,gamma=0.7",
        help="true room as KEY=VALUE (area_factor, aspect, shear_rad, gamma)",
    )
    sl.add_argument("--windows", type=int, default=8)
    sl.add_argument("--snr", type=float, default=30.0)
    sl.add_argument("--modulation", default="slow_sine")
    sl.add_argument("--seed", type=int, default=0)
    sl.add_argument("--out", default="reports/eval/slam.md")
    sl.set_defaults(handler=_slam)

    nu = es.add_parser(
        "nuisance",
        help="what airframe/room uncertainties cost and what a calibration flight determines (Cramér–Rao)",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    nu.add_argument("--scene", default="reference")
    nu.add_argument("--modulation", default="slow_sine")
    nu.add_argument("--snr", type=float, default=30.0, help="sensor SNR (dB)")
    nu.add_argument("--azimuths", type=int, default=8, help="azimuths of the yaw turn at each hover spot")
    nu.add_argument(
        "--heights",
        default="1.5",
        help="3-D scenes: comma-separated hover heights (m), one per spot in turn (at the room's "
        "mid-height the floor's and the ceiling's absorption trade against each other)",
    )
    nu.add_argument("--out", default="reports/eval/nuisance.md")
    nu.set_defaults(handler=_nuisance)


def _table(args: argparse.Namespace) -> int:
    from rotorloc.models.physics.eval_table import TableSpec, run_table

    spec = TableSpec(
        estimators=_csv(args.estimators),
        modulations=_csv(args.modulations),
        snrs_db=[float(s) for s in _csv(args.snr)],
        phase_snr_db=args.phase_snr,
        scenes=_csv(args.scenes),
        model_scene=args.model_scene,
        positions=args.positions,
        azimuths=args.azimuths,
        grid=args.grid,
        bound=not args.no_bound,
        options=args.option,
        out=args.out,
        name=args.name,
        seed=args.seed,
    )
    print_outputs(run_table(spec))
    return 0


def _bound_maps(args: argparse.Namespace) -> int:
    import json

    from rotorloc.models.physics.bound_maps import bound_maps_command

    paths = bound_maps_command(_csv(args.modulations), args.snr, args.scene, args.grid, args.azimuths, args.out)
    print(f"Cramér–Rao bound at {args.snr:g} dB over the room (cm): median / RMS / worst single window, RMS aggregated")
    for name, s in json.loads(paths[-1].read_text()).items():
        print(
            f"  {name:20s} {100 * s['median_single_m']:7.2f} {100 * s['rms_single_m']:7.2f} "
            f"{100 * s['worst_single_m']:7.2f}   {100 * s['rms_aggregated_m']:7.2f}"
        )
    print_outputs(paths)
    return 0


def _efficiency(args: argparse.Namespace) -> int:
    import sys
    from dataclasses import replace

    from rotorloc.models.physics.efficiency import HEADER, EfficiencySpec, efficiency_sweep, write_report
    from rotorloc.models.physics.eval_table import parse_options
    from rotorloc.models.physics.ml_estimator import MLConfig

    options = parse_options(args.option)
    allowed = {"ml"} | ({"mmse"} if args.estimator == "mmse" else set())
    if set(options) - allowed:
        raise ValueError(f"efficiency --estimator {args.estimator} takes options for {', '.join(sorted(allowed))} only")
    posterior = None
    if args.estimator == "mmse":
        from rotorloc.models.physics.posterior_mean import PosteriorConfig

        posterior = replace(PosteriorConfig(), **options.get("mmse", {}))

    spec = EfficiencySpec(
        modulations=tuple(_csv(args.modulations)),
        snrs_db=tuple(float(s) for s in _csv(args.snr)),
        windows=args.windows,
        seed=args.seed,
    )
    print(HEADER, flush=True)
    rows = efficiency_sweep(spec, replace(MLConfig(), **options.get("ml", {})), posterior=posterior)
    print_outputs(write_report(rows, spec, args.out, recorded_command(sys.argv[1:])), show=())
    return 0


def _threshold(args: argparse.Namespace) -> int:
    import sys

    import torch
    from rotorloc.models.physics.threshold import ThresholdConfig
    from rotorloc.models.physics.threshold_report import HEADER, threshold_report

    torch.set_num_threads(1)
    print(HEADER, flush=True)
    cfg = ThresholdConfig(grid_spacing_m=args.grid_spacing, mmse_max_snr_db=args.mmse_max_snr)
    print_outputs(threshold_report(args.efficiency, args.out, recorded_command(sys.argv[1:]), cfg), show=())
    return 0


def _demod_train(args: argparse.Namespace) -> int:
    import torch
    from rotorloc.models.physics.demod_net import DemodNetConfig, save, train_demod_net

    torch.set_num_threads(1)
    cfg = DemodNetConfig(modulation=args.modulation, train_windows=args.windows, epochs=args.epochs, scene=args.scene)
    net, summary = train_demod_net(cfg, log=lambda m: print(m, flush=True))
    print(save(net, cfg, summary, args.out))
    print(
        f"{summary['parameters']} parameters; simulate {summary['simulate_seconds']:.0f} s, "
        f"train {summary['train_seconds']:.0f} s"
    )
    return 0


def _slam(args: argparse.Namespace) -> int:
    from rotorloc.models.physics.slam_report import parse_truth, slam_report

    print(slam_report(parse_truth(args.truth), args.windows, args.snr, args.modulation, args.seed, args.out))
    return 0


def _nuisance(args: argparse.Namespace) -> int:
    import sys

    from rotorloc.models.physics.nuisance_report import nuisance_report

    try:
        heights = tuple(float(h) for h in args.heights.split(","))
    except ValueError:
        print(f"rotorloc eval nuisance: --heights {args.heights!r} is not comma-separated numbers", file=sys.stderr)
        return 2
    path = nuisance_report(
        args.scene,
        args.modulation,
        args.snr,
        azimuths=args.azimuths,
        out=args.out,
        command="rotorloc " + " ".join(sys.argv[1:]),
        heights_m=heights,
    )
    print(path.read_text())
    return 0


def _design(args: argparse.Namespace) -> int:
    from rotorloc.models.physics.design_report import design_report

    print_outputs(
        design_report(args.snr, args.objective, args.steps, args.grid, args.azimuths, _csv(args.compare), args.out)
    )
    return 0
