"""How strong each reflection is against the direct path in a 3-D room, at a few hover spots.

A calibration's first stage fits the body from the paths it models and leaves the others in
its residual (`models.physics.calibration`, `calibration3d`): this prints, per spot, the energy
of the floor's and ceiling's images (`calibration3d.vertical_images`) and of every image that
touches a wall, each relative to the direct path's, on the model's support (slow_sine, nominal
scene), and the strongest single images.

    python benchmarks/path_levels_3d.py [--room room3d-5x5x3] [--spots 1.6,1.6,1.3 2.5,2.5,1.5 3.4,3.0,1.7]
"""

from __future__ import annotations

import argparse
import math

import torch
from rotorloc.models.physics.calibration3d import vertical_images
from rotorloc.models.physics.crb import CRBConfig
from rotorloc.models.physics.spectral_model import SpectralModel
from rotorloc.sim.config import load_scene
from rotorloc.sim.presets import preset


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--room", default="room3d-5x5x3")
    ap.add_argument("--spots", nargs="+", default=["1.6,1.6,1.3", "2.5,2.5,1.5", "3.4,3.0,1.7"], help="x,y,z (m)")
    ap.add_argument("--yaw-deg", type=float, default=0.0)
    args = ap.parse_args()
    torch.set_num_threads(2)
    scene = load_scene(args.room)
    if not scene.room.is_3d:
        raise SystemExit(f"path_levels_3d: {args.room} is not a 3-D room")
    maps = scene.tensors(torch.float64).image_maps
    vertical = vertical_images(scene)
    walls = [i for i in range(1, len(maps)) if i not in vertical]
    model = SpectralModel(scene, CRBConfig().spectral)
    mod = model.modulation(preset("slow_sine").phase_samples(scene.period_samples).double()[None])
    support = model.support(mod.n)

    def energy(pose: torch.Tensor, images: list[int], direct: bool) -> float:
        return float((model.rfft_model(pose, mod, support, images=images, direct=direct).abs() ** 2).sum())

    print(f"{args.room}: energy on the support relative to the direct path (dB), slow_sine, yaw {args.yaw_deg:g}°")
    print("| spot (x, y, z) m | floor + ceiling images | wall images (all orders) | strongest single images |")
    print("|---|---|---|---|")
    for text in args.spots:
        x, y, z = (float(v) for v in text.split(","))
        pose = torch.tensor([[[x, y, z, math.radians(args.yaw_deg)]]], dtype=torch.float64)
        ref = energy(pose, [], True)

        def db(e: float, ref: float = ref) -> float:
            return 10 * math.log10(e / ref)

        single = sorted(((db(energy(pose, [i], False)), maps[i].walls) for i in range(1, len(maps))), reverse=True)
        top = ", ".join(f"{walls_of} {v:.1f}" for v, walls_of in single[:3])
        vert, wall = db(energy(pose, vertical, False)), db(energy(pose, walls, False))
        print(f"| {x:g}, {y:g}, {z:g} | {vert:.1f} | {wall:.1f} | {top} |", flush=True)
    w = scene.room.n_walls
    print(f"(surfaces: walls 0–{w - 1}, floor {w}, ceiling {w + 1})")


if __name__ == "__main__":
    main()
