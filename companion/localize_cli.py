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
    p.add_argument("--calibration", default=None, help="calibration JSON from rotorloc calibrate")
    p.set_defaults(handler=run)

    c = sub.add_parser(
        "calibrate",
        help="fit the airframe's and room's nuisances from a calibration flight's recording",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
        description="The flight: hover at two or three spots and turn slowly through a full yaw at "
        "each, with the phase plan running (rotorloc eval nuisance shows why that determines every "
        "microphone gain and phase, shaft phase, source scale and wall reflection). In a 3-D room "
        "(floor and ceiling) not at the room's mid-height, where the floor's and the ceiling's "
        "absorption trade against each other; two heights (1.2 and 1.8 m in a 3 m room) determine "
        "them best (rotorloc eval nuisance --scene room3d-5x5x3 --heights 1.2,1.8). A 3-D fit takes "
        "the flight controller's height of each window (ALTITUDE's barometer, LOCAL_POSITION_NED's "
        "height, as recorded) as its height prior: a recording without them is refused.",
    )
    c.add_argument("recording", help="HDF5 recording of the calibration flight")
    c.add_argument("--out", required=True, help="calibration JSON to write")
    c.add_argument("--max-windows", type=int, default=24, help="windows used, spread over the flight")
    c.set_defaults(handler=run_calibrate)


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
    from rotorloc.companion.alignment import ALIGNMENT_DTYPE
    from rotorloc.companion.estimator import EstimatorLoadError, load_estimator
    from rotorloc.companion.estimator_worker import ThreadEstimator
    from rotorloc.sim.config import load_scene

    name = args.estimator or cfg.localizer.estimator
    ckpt = args.checkpoint if args.estimator else (args.checkpoint or cfg.localizer.checkpoint)
    scene = load_scene(cfg.localizer.scene)
    try:
        if args.calibration:
            from rotorloc.models.physics.calibration import CalibratedEstimator, Calibration

            cal = Calibration.load(args.calibration, scene)
            inner = CalibratedEstimator(lambda sc: load_estimator(name, sc, ckpt), scene, cal)
            est = ThreadEstimator(inner, inner.scene.tensors(ALIGNMENT_DTYPE))
        else:
            est = ThreadEstimator(load_estimator(name, scene, ckpt), scene.tensors(ALIGNMENT_DTYPE))
    except EstimatorLoadError as exc:
        print(f"rotorloc localize: {exc}", file=sys.stderr)
        return 3
    except ValueError as exc:  # CalibrationError
        print(f"rotorloc localize: {exc}", file=sys.stderr)
        return 2
    view = None
    if args.view_file:
        from rotorloc.companion.config import ViewConfig
        from rotorloc.companion.liveview import LiveView

        view = LiveView.from_config(ViewConfig(mode="save", path=args.view_file), scene)
    print(f"rotorloc localize: {rec.path} ({rec.duration_s:.1f} s, {len(rec.plans)} plans), estimator {name}")
    try:
        rows, summary = asyncio.run(offline.replay(rec, est, view, calibration=args.calibration))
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


def run_calibrate(args: argparse.Namespace) -> int:
    import sys

    from rotorloc.companion.calibration_flight import fit_recording
    from rotorloc.companion.recording import RecordingError

    try:
        cal, fit = fit_recording(args.recording, args.max_windows, args.out)
    except RecordingError as exc:
        print(f"rotorloc calibrate: {exc}", file=sys.stderr)
        return 2
    except ValueError as exc:  # too few usable windows
        print(f"rotorloc calibrate: {exc}", file=sys.stderr)
        return 1
    import numpy as np

    path, joint = fit["file"], cal.fit["joint"]
    print(f"rotorloc calibrate: {fit['windows_fitted']} of {fit['windows_held']} held windows of {args.recording}")
    print(
        f"  {'converged' if joint['converged'] else 'NOT converged'} after {joint['iterations']} joint iterations, "
        f"χ²/dof {joint['chi2_per_dof']:.2f}"
    )
    if fit["heights_m"] is not None:
        print(f"  the windows' flight controller heights (m): {fit['heights_m']}")
    print(f"  microphone gains (dB): {np.round(cal.mic_gain_db, 2).tolist()}")
    print(f"  shaft phases (deg): {np.round(np.degrees(cal.rotor_phase_rad), 2).tolist()}")
    if cal.surface_absorption.size:  # 3-D: walls, floor, ceiling at 125 and 250 Hz
        print(f"  surface absorption (125, 250 Hz): {np.round(cal.surface_absorption, 3).tolist()}")
    else:
        print(f"  wall reflection: {np.round(cal.wall_gamma, 3).tolist()}")
    print(f"  speed of sound: {cal.fit['speed_of_sound_m_s']:.1f} m/s")
    print(f"  written: {path} (rotorloc localize --calibration {path})")
    return 0 if joint["converged"] else 1
