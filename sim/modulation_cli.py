"""`rotorloc sim modulation`: look at a preset or a saved phase plan (paper Fig. 5)."""

from __future__ import annotations

import argparse

from rotorloc.sim.constants import PERIOD_SAMPLES


def register(sim_subparsers: argparse._SubParsersAction) -> None:
    mod = sim_subparsers.add_parser(
        "modulation",
        help="rotor phase modulations: per-rotor φ, φ̇, φ̈ (paper Fig. 5), limits, plan files",
    )
    which = mod.add_mutually_exclusive_group()
    which.add_argument(
        "--preset",
        action="append",
        default=None,
        help="preset name (repeatable; default: all presets)",
    )
    which.add_argument("--plan", default=None, help="saved phase plan (JSON) to show")
    mod.add_argument("--plot", default=None, metavar="OUT.png", help="write the waveforms as PNG")
    mod.add_argument(
        "--save",
        default=None,
        metavar="OUT.json",
        help="write the (single) selected preset as a phase plan file",
    )
    mod.add_argument("--samples", type=int, default=PERIOD_SAMPLES, help="samples per period for the plot")
    mod.set_defaults(handler=_modulation)


def _modulation(args: argparse.Namespace) -> int:
    from rotorloc.sim.limits import PhysicalLimits, check_plan, check_waveform
    from rotorloc.sim.modulation_plot import ModulationPlotConfig, plot_modulations
    from rotorloc.sim.phase_plan import PhasePlan
    from rotorloc.sim.presets import PRESETS, preset

    if args.plan is not None:
        mods = [PhasePlan.load(args.plan)]
    else:
        mods = [preset(name) for name in (args.preset or list(PRESETS))]
    if args.samples < 8:
        raise ValueError(f"--samples must be at least 8, got {args.samples}")

    for mod in mods:
        rate = mod.rate_samples(args.samples).abs().max().item()
        accel = mod.accel_samples(args.samples).abs().max().item()
        line = f"{mod.name}: peak |φ̇| {rate:.4g} rad/s, peak |φ̈| {accel:.4g} rad/s²"
        if isinstance(mod, PhasePlan):
            violations = check_plan(mod, mod.limits or PhysicalLimits())
        else:
            violations = check_waveform(mod, PhysicalLimits())
            line += " (explicit waveform)"
        line += ", feasible" if not violations else ""
        for v in violations:
            line += f"\n  {v.code}: {v.reason}"
        print(line)

    if args.save is not None:
        if len(mods) != 1 or not isinstance(mods[0], PhasePlan):
            raise ValueError(
                "--save needs exactly one --preset that is a phase plan (offset_quadrature is an explicit waveform)"
            )
        print(f"wrote {mods[0].save(args.save)}")
    if args.plot is not None:
        out = plot_modulations(mods, args.plot, ModulationPlotConfig(samples_per_period=args.samples))
        print(f"wrote {out}")
    return 0
