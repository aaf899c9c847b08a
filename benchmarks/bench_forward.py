"""Forward-model speed, side by side: fast path, exact reference, pyroomacoustics.

    .venv/bin/python benchmarks/bench_forward.py [--quick] [--json out.json]
    .venv/bin/python benchmarks/bench_forward.py --stages   # where a modulated call spends its time
    .venv/bin/python benchmarks/bench_forward.py --room3d   # 3-D box, order 2, beside 2-D and pyroomacoustics
    .venv/bin/python benchmarks/bench_forward.py --room3d-cpu   # 3-D unmodulated: CPU ms of a call, one thread

Reference setup (4 rotors × 256 sources × 4 harmonics, 8 microphones, 1025 samples, first
order), float32, seeded random poses on the paper's grid. The fast path reads the image paths
from the tabulated radiation (`sim.radiation_table`); "source_sum" is the same path summing
over the sources instead (`tabulated=False`), for comparison. Prints a Markdown table; the
numbers quoted in benchmarks/RESULTS.md come from this script.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from rotorloc.sim.cache import cache_root
from rotorloc.sim.constants import PERIOD_SAMPLES, WINDOW_SAMPLES
from rotorloc.sim.dataset import GridSpec, _write, pose_grid
from rotorloc.sim.grid_synthesis import GridSynthesizer
from rotorloc.sim.modulation import period_grid, phase
from rotorloc.sim.presets import preset
from rotorloc.sim.room import Room
from rotorloc.sim.scene import Scene
from rotorloc.sim.sources import SourceModel
from rotorloc.sim.synthesis import render_at, spectrum, synthesize, synthesize_reference

BATCH = 256  # poses per call for the headline rates; "scaling" reports 16, 64 and 256


def _poses(n: int, seed: int = 0) -> torch.Tensor:
    grid = pose_grid(Scene(), GridSpec())
    idx = np.random.default_rng(seed).choice(len(grid), n, replace=False)
    return torch.as_tensor(grid[idx], dtype=torch.float32)


def _rate(fn, n_poses: int, repeat: int = 5) -> float:
    """Poses per second of the fastest of `repeat` calls (this VM's calls vary by ±25 %)."""
    fn(), fn()  # warm-up (and, compiled, the compilations for this input's shapes)
    best = math.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return n_poses / best


def _pyroomacoustics_simulate(scene: Scene, pose: torch.Tensor, make_room) -> tuple[float, np.ndarray, int]:
    """Seconds for one pose in the room `make_room(fs)` builds (room responses + convolution of
    every source, each a sum of its harmonics over 3 periods), its signals, fs."""
    import pyroomacoustics as pra
    from rotorloc.sim.propagation import world_points

    fs = int(round(scene.model_rate_hz))
    n = 3 * scene.period_samples
    pra.constants.set("rir_hpf_enable", False)
    st = scene.tensors(torch.float64)
    src, _, mics = world_points(st, pose[None].double())
    t = np.arange(n) / fs
    omega = scene.drone.shaft_rate_rad_s
    alpha, psi = scene.sources.amplitude, scene.sources.phase_rad
    harm = np.asarray(scene.sources.harmonics)
    t0 = time.perf_counter()
    room = make_room(fs)
    room.set_sound_speed(scene.speed_of_sound_m_s)
    for r in range(src.shape[1]):
        for s in range(src.shape[2]):
            sig = (alpha[s][:, None] * np.cos(2 * harm[:, None] * omega * t[None] + psi[s][:, None])).sum(0)
            room.add_source(src[0, r, s].numpy(), signal=sig / (4 * math.pi))
    room.add_microphone_array(mics[0].numpy().T)
    room.simulate()
    seconds = time.perf_counter() - t0
    pra.constants.set("rir_hpf_enable", True)
    return seconds, room.mic_array.signals, fs


def _pyroomacoustics_one_pose(scene: Scene, pose: torch.Tensor) -> tuple[float, np.ndarray, int]:
    """Seconds for one pose (room responses + convolution of every source), its signals, fs."""
    import pyroomacoustics as pra

    def room(fs: int):
        return pra.ShoeBox([5, 5], fs=fs, materials=pra.Material(1 - 0.5**2), max_order=1)

    return _pyroomacoustics_simulate(scene, pose, room)


def _ms(fn, repeat: int = 5) -> float:
    """Median wall time of fn in ms, after two warm-up calls."""
    fn(), fn()
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


def stages(st, poses: torch.Tensor, beta0: torch.Tensor) -> dict:
    """Stage times (ms) of one modulated call on `poses`, and the alternatives the fast path chose against."""
    import rotorloc.sim.synthesis as syn
    from rotorloc.sim.radiation_table import listeners, stencil

    ph = phase(beta0, period_grid(dtype=torch.float32))
    coef, n = syn.modulation_coefficients(ph, st)
    n_terms = syn.taylor_order(st, n, 10 * torch.finfo(torch.float32).eps)
    table = st.radiation_table(n_terms)
    mom, rho = syn.table_moments(st, poses, n_terms)
    out = {"poses": len(poses), "band n_b": int(n.max()), "taylor terms": n_terms}
    out["image moments from the table"] = _ms(lambda: syn.table_moments(st, poses, n_terms))
    geo = listeners(poses, st.mics_body, st.centre_body, st.img_matrix[1:], st.img_offset[1:])
    layout = table.layout_of_rotor[None, :, None, None].expand_as(geo[0]).reshape(-1)
    rows, w = stencil(*table.values.shape[1:3], table.rho0_m, layout, geo[0].reshape(-1), geo[1].reshape(-1))
    flat = table.values.reshape(-1, table.values[0, 0, 0].numel())
    out["table gather: embedding_bag (used)"] = _ms(
        lambda: torch.nn.functional.embedding_bag(rows, flat, per_sample_weights=w, mode="sum")
    )
    out["table gather: index_select + bmm"] = _ms(
        lambda: torch.bmm(w[:, None], flat.index_select(0, rows.reshape(-1)).reshape(-1, 16, flat.shape[-1]))
    )
    out["bin expansion, blocks of poses (used)"] = _ms(lambda: syn.bin_amplitudes(st, mom, rho, n, n_terms))
    block = syn.EXPAND_BLOCK
    try:
        syn.EXPAND_BLOCK = 1 << 40
        out["bin expansion, one call"] = _ms(lambda: syn.bin_amplitudes(st, mom, rho, n, n_terms))
    finally:
        syn.EXPAND_BLOCK = block
    out["spectrum (moments + bins + modulation)"] = _ms(lambda: spectrum(st, poses, ph))
    amp, bins = spectrum(st, poses, ph)
    out["render"] = _ms(lambda: syn.render(amp, bins, st, WINDOW_SAMPLES))

    def fwd_bwd():
        beta = beta0.clone().requires_grad_()
        synthesize(st, poses, phase(beta, period_grid(dtype=torch.float32)), chunk=len(poses)).pow(2).sum().backward()

    out["forward + backward through β"] = _ms(fwd_bwd)
    return out


def _poses_3d(scene: Scene, n: int, seed: int = 0) -> torch.Tensor:
    """Seeded hover poses: x, y 0.93 m from the walls (the paper's margin), z 1.2–1.8 m, small tilt."""
    g = torch.Generator().manual_seed(seed)
    lo = torch.tensor([0.93, 0.93, 1.2, -math.pi, -0.03, -0.03])
    hi = torch.tensor([5 - 0.93, 5 - 0.93, 1.8, math.pi, 0.03, 0.03])
    return lo + (hi - lo) * torch.rand(n, 6, generator=g)


def _pyroomacoustics_3d_one_pose(scene: Scene, pose: torch.Tensor) -> float:
    """Seconds for one pose in pyroomacoustics' 3-D shoebox at order 2 (every source convolved)."""
    import pyroomacoustics as pra

    r3 = scene.room
    mats = r3.surface_materials()  # (outside the timed part, as the room's own build)
    names = ("south", "east", "north", "west", "floor", "ceiling")

    def room(fs: int):
        return pra.ShoeBox(
            [5, 5, r3.ceiling_m - r3.floor_m],
            fs=fs,
            materials={
                k: pra.Material({"coeffs": list(m.absorption), "center_freqs": list(m.centres_hz)})
                for k, m in zip(names, mats, strict=True)
            },
            max_order=r3.max_order,
        )

    return _pyroomacoustics_simulate(scene, pose, room)[0]


def bench_3d(args) -> None:
    """The 3-D box at order 2 (setup room3d-5x5x3) beside the 2-D reference room at first order."""
    from rotorloc.sim.config import load_scene

    scene3 = load_scene("room3d-5x5x3")
    st3 = scene3.tensors(torch.float32, compiled=not args.eager)  # as the 2-D room below
    n = 64 if args.quick else 512
    poses3 = _poses_3d(scene3, n)
    beta0 = torch.zeros(4, 10)
    beta0[:, 0] = torch.tensor([40.0, -30.0, 20.0, 35.0])
    beta0[:, 4] = torch.tensor([5.0, 8.0, -6.0, 4.0])
    ph = phase(beta0, period_grid(dtype=torch.float32))

    class Results(dict):  # printed as each number arrives (a slow run keeps what it measured)
        def __setitem__(self, key, v):
            super().__setitem__(key, v)
            print(f"| {key} | {v:.4g} |" if isinstance(v, float) else f"| {key} | {v} |", flush=True)

    print("| quantity | value |\n|---|---|")
    res: dict = Results()
    res["machine"] = f"{platform.processor() or platform.machine()}, {torch.get_num_threads()} threads"
    res["date"] = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    res["load_average_1min"] = os.getloadavg()[0]
    res["3d_table_cache"] = str(cache_root() / "radiation3d")
    t0 = time.perf_counter()
    synthesize(st3, poses3[:2], None)
    res["3d_table_build_unmodulated_s"] = time.perf_counter() - t0  # or its load from the cache
    t0 = time.perf_counter()
    synthesize(st3, poses3[:2], ph)
    res["3d_table_build_modulated_s"] = time.perf_counter() - t0
    res["3d_order2_unmodulated_poses_s"] = _rate(lambda: synthesize(st3, poses3, None, chunk=BATCH), n)

    def fwd_bwd(st, poses):
        beta = beta0.clone().requires_grad_()
        out = synthesize(st, poses, phase(beta, period_grid(dtype=torch.float32)), chunk=BATCH)
        out.pow(2).sum().backward()

    res["3d_order2_modulated_fwd_bwd_poses_s"] = _rate(lambda: fwd_bwd(st3, poses3), n)
    exact = synthesize(scene3.tensors(torch.float64, tabulated=False), poses3[:8].double(), ph.double())
    fast = synthesize(st3, poses3[:8], ph)
    res["3d_fast_vs_exact_sum_max_rel_err"] = float(((fast.double() - exact).norm(dim=-1) / exact.norm(dim=-1)).max())
    res["3d_modulated_from_table"] = "_radiation_tables_3d" in st3.__dict__ and any(
        j > 1 for j in st3.__dict__["_radiation_tables_3d"]
    )
    scene2 = Scene()
    st2 = scene2.tensors(torch.float32, compiled=not args.eager)
    poses2 = _poses(n)
    st2.radiation_table(1), st2.radiation_table(2)
    res["2d_order1_unmodulated_poses_s"] = _rate(lambda: synthesize(st2, poses2, None, chunk=BATCH), n)
    res["2d_order1_modulated_fwd_bwd_poses_s"] = _rate(lambda: fwd_bwd(st2, poses2), n)
    res["ratio_3d_over_2d_unmodulated"] = res["3d_order2_unmodulated_poses_s"] / res["2d_order1_unmodulated_poses_s"]
    res["ratio_3d_over_2d_modulated_fwd_bwd"] = (
        res["3d_order2_modulated_fwd_bwd_poses_s"] / res["2d_order1_modulated_fwd_bwd_poses_s"]
    )
    sec = _pyroomacoustics_3d_one_pose(scene3, poses3[0])
    res["pyroomacoustics_3d_order2_s_per_pose"] = sec
    res["speedup_3d_vs_pyroomacoustics"] = res["3d_order2_unmodulated_poses_s"] * sec
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2))


def cpu_3d_unmodulated(repeat: int = 5) -> None:
    """CPU ms (one thread, the fastest of `repeat`) of the 3-D unmodulated call on `--room3d`'s first 256
    poses: on a machine loaded by others the steadier figure for comparing two trees' code."""
    from rotorloc.sim.config import load_scene

    torch.set_num_threads(1)
    scene3 = load_scene("room3d-5x5x3")
    st3 = scene3.tensors(torch.float32, compiled=True)
    poses3 = _poses_3d(scene3, BATCH)
    synthesize(st3, poses3[:2], None)  # the table: built or read from the cache
    synthesize(st3, poses3, None, chunk=BATCH)
    best = math.inf
    for _ in range(repeat):
        c0 = time.process_time()
        synthesize(st3, poses3, None, chunk=BATCH)
        best = min(best, time.process_time() - c0)
    print(
        f"3-D order 2 unmodulated, {BATCH} poses, 1 thread: {1e3 * best:.0f} ms CPU (fastest of {repeat}), "
        f"load average {os.getloadavg()[0]:.1f}, {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="smaller batches (a smoke run)")
    ap.add_argument("--json", default=None)
    ap.add_argument("--grid-poses", type=int, default=4096, help="poses timed for the full-grid estimate")
    ap.add_argument("--eager", action="store_true", help="without torch.compile (default: compiled)")
    ap.add_argument("--stages", action="store_true", help="only the stage times of one modulated batch")
    ap.add_argument("--room3d", action="store_true", help="only the 3-D box (order 2) beside 2-D and pyroomacoustics")
    ap.add_argument("--room3d-cpu", action="store_true", help="only the 3-D unmodulated call's CPU time, one thread")
    args = ap.parse_args()
    if args.room3d_cpu:
        cpu_3d_unmodulated()
        return
    if args.room3d:
        bench_3d(args)
        return
    torch.manual_seed(0)
    scene = Scene()
    st = scene.tensors(torch.float32, compiled=not args.eager)
    n = 128 if args.quick else 512
    poses = _poses(n)
    beta0 = torch.zeros(4, 10)
    beta0[:, 0] = torch.tensor([40.0, -30.0, 20.0, 35.0])
    beta0[:, 4] = torch.tensor([5.0, 8.0, -6.0, 4.0])
    if args.stages:
        machine = platform.processor() or platform.machine()
        print(f"{machine}, {torch.get_num_threads()} threads, {time.strftime('%F %H:%M')}")
        print("| stage | ms |\n|---|---|")
        for key, v in stages(st, poses[:BATCH], beta0).items():
            print(f"| {key} | {v:.4g} |")
        return
    res: dict = {
        "machine": f"{platform.processor() or platform.machine()}, {torch.get_num_threads()} threads",
        "date": time.strftime("%Y-%m-%d"),
        "torch": torch.__version__,
        "compiled": not args.eager,
        "batch": BATCH,
    }

    t0 = time.perf_counter()
    st.radiation_table(1), st.radiation_table(2)
    res["radiation_tables_build_s"] = time.perf_counter() - t0
    res["fast_unmodulated_poses_s"] = _rate(lambda: synthesize(st, poses, None, chunk=BATCH), n)
    st_sum = scene.tensors(torch.float32, compiled=not args.eager, tabulated=False)
    res["source_sum_unmodulated_poses_s"] = _rate(lambda: synthesize(st_sum, poses, None, chunk=BATCH), n)
    for name in ("slow_sine", "gradual_frequency"):
        ph = preset(name).phase_samples(PERIOD_SAMPLES).float()
        res[f"fast_{name}_poses_s"] = _rate(lambda ph=ph: synthesize(st, poses, ph, chunk=BATCH), n)

    def fwd_bwd():
        beta = beta0.clone().requires_grad_()
        out = synthesize(st, poses, phase(beta, period_grid(dtype=torch.float32)), chunk=BATCH)
        out.pow(2).sum().backward()

    res["fast_modulated_fwd_bwd_poses_s"] = _rate(fwd_bwd, n)

    # exact reference and agreement, on the same poses (float64 reference)
    ph = phase(beta0.double(), period_grid(dtype=torch.float64))
    k = 2 if args.quick else 4
    t0 = time.perf_counter()
    ref = synthesize_reference(scene, poses[:k].double(), ph, n_samples=WINDOW_SAMPLES)
    res["reference_poses_s"] = k / (time.perf_counter() - t0)
    fast = synthesize(st, poses[:k], ph.float())
    res["fast_vs_reference_max_rel_err"] = float(((fast.double() - ref).norm(dim=-1) / ref.norm(dim=-1)).max())

    # pyroomacoustics on the same signals (unmodulated: it has no moving sources)
    # pyroomacoustics refuses sources outside the room: take the first pose whose equivalent
    # sources (the outer ring reaches 0.995 m from the body centre) are all inside
    from rotorloc.sim.propagation import world_points

    src_w, _, _ = world_points(scene.tensors(torch.float64), poses.double())
    inside = scene.room.contains(src_w.reshape(len(poses), -1, 2)).all(-1)
    pra_pose = poses[int(torch.nonzero(inside)[0])]
    sec, pra_sig, fs = _pyroomacoustics_one_pose(scene, pra_pose)
    res["pyroomacoustics_s_per_pose"] = sec
    res["speedup_vs_pyroomacoustics"] = res["fast_unmodulated_poses_s"] * sec
    st64 = scene.tensors(torch.float64)
    amp, bins = spectrum(st64, pra_pose[None].double())
    k_idx = np.arange(2 * scene.period_samples, 3 * scene.period_samples - 80)  # steady state, before the source stops
    ours = render_at(amp[0], bins, st64, torch.as_tensor((k_idx - 40) / fs)).numpy()  # pra's 40-sample delay
    res["pyroomacoustics_vs_fast_rel_err"] = float(np.linalg.norm(pra_sig[:, k_idx] - ours) / np.linalg.norm(ours))

    # scaling
    scaling = {}
    for b in (16, 64, 256):
        scaling[f"batch_{b}"] = _rate(lambda b=b: synthesize(st, poses[:b], None, chunk=b), b)
    for order in (0, 1, 2):
        sto = dataclasses.replace(scene, room=Room.rectangle(5, 5, 0.5, order)).tensors(
            torch.float32, compiled=not args.eager
        )
        scaling[f"order_{order}"] = _rate(lambda sto=sto: synthesize(sto, poses[:128], None, chunk=128), 128)
    for per_ring in (16, 64, 128):
        src = scene.sources
        keep = np.concatenate([np.arange(0, 128, 128 // per_ring), 128 + np.arange(0, 128, 128 // per_ring)])
        sub = SourceModel(src.harmonics, src.positions_m[keep], src.amplitude[keep], src.phase_rad[keep])
        sts = dataclasses.replace(scene, sources=sub).tensors(torch.float32, compiled=not args.eager)
        scaling[f"sources_{2 * per_ring}"] = _rate(lambda sts=sts: synthesize(sts, poses[:128], None, chunk=128), 128)
    res["scaling_poses_s"] = scaling

    # the full 254,016-pose grid: by wall separation (sim.grid_synthesis), timed build + a
    # subset of the rendering, extrapolated; HDF5 through the dataset writer, a subset of shards
    spec = GridSpec()
    grid = pose_grid(scene, spec)
    xs, ys, az = (np.unique(grid[:, i]) for i in range(3))
    t0 = time.perf_counter()
    sep = GridSynthesizer(scene, xs, ys, az, None)  # eager: compiling would cost more than it saves here
    build = time.perf_counter() - t0
    n_sub = 4096 if args.quick else 32768
    t0 = time.perf_counter()
    for i in range(0, n_sub, 4096):
        sep.signals(*sep.indices_of(np.arange(i, min(i + 4096, n_sub))))
    render_rate = n_sub / (time.perf_counter() - t0)
    res["grid_build_s"] = build
    res["grid_in_memory_s_estimate"] = build + len(grid) / render_rate
    # HDF5: the writer's own format and chunking, timed on one rendered shard
    shard = sep.signals(*sep.indices_of(np.arange(4096))).numpy()
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        _write(Path(d) / "s.h5", shard, grid[:4096], None, scene, {})
        write_rate = 4096 / (time.perf_counter() - t0)
    res["grid_to_hdf5_s_estimate"] = res["grid_in_memory_s_estimate"] + len(grid) / write_rate
    res["grid_direct_path_poses_s"] = _rate(
        lambda: synthesize(st, torch.as_tensor(grid[:1024], dtype=torch.float32), None, chunk=256), 1024, repeat=1
    )

    print("| quantity | value |\n|---|---|")
    for key, v in res.items():
        if isinstance(v, dict):
            for kk, vv in v.items():
                print(f"| {key}.{kk} | {vv:.4g} |")
        else:
            print(f"| {key} | {v:.4g} |" if isinstance(v, float) else f"| {key} | {v} |")
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
