"""The pose grid of an axis-aligned rectangular room at first order, by separation.

The spectrum of a window is a sum over image paths. The microphones ride on the body, so
the direct path is the same for every pose; and the image across a wall x = const
(y = const) moves with the body along y (x), so its contribution depends only on the body's
x (y) and azimuth. On the paper's grid — 63 x × 63 y × 64 azimuths — each wall therefore
needs 63 × 64 evaluations instead of 254,016, and every pose's spectrum is the direct one
plus four looked-up wall terms (exactly the same sum as `sim.synthesis.spectrum`, only
grouped differently).
"""

from __future__ import annotations

import numpy as np
import torch
from rotorloc.sim.constants import WINDOW_SAMPLES
from rotorloc.sim.scene import Scene
from rotorloc.sim.synthesis import render, spectrum


class GridSynthesizer:
    def __init__(
        self,
        scene: Scene,
        xs: np.ndarray,
        ys: np.ndarray,
        azimuths: np.ndarray,
        phases: torch.Tensor | None = None,
        dtype: torch.dtype = torch.float32,
        compiled: bool = False,
        chunk: int = 256,
    ):
        room = scene.room
        if room.is_3d or not (room.is_rectangle and room.max_order == 1):
            raise ValueError(f"grid separation needs a 2-D rectangular room at first order; {room.name!r} is not")
        self.st = scene.tensors(dtype, compiled=compiled)
        self.xs, self.ys, self.az = (np.asarray(v, dtype=np.float64) for v in (xs, ys, azimuths))
        v = np.array(room.vertices_m)
        centre = v.mean(0)
        ph = None if phases is None else phases.to(dtype)
        with torch.no_grad():
            self.direct, self.bins = spectrum(self.st.with_images([], True), torch.tensor([[*centre, 0.0]]), ph)
            self.walls = []  # (axis the term depends on, amplitudes (N_axis, N_az, M, Q))
            for p, im in enumerate(self.st.image_maps[1:], start=1):
                normal = room.walls()[im.walls[0]][2]
                axis = 0 if abs(normal[0]) > 1 - 1e-12 else 1 if abs(normal[1]) > 1 - 1e-12 else None
                if axis is None:
                    raise ValueError(f"wall {im.walls[0]} of {room.name!r} is not axis-aligned")
                coord = self.xs if axis == 0 else self.ys
                cc, aa = np.meshgrid(coord, self.az, indexing="ij")
                poses = np.zeros((cc.size, 3))
                poses[:, axis], poses[:, 1 - axis], poses[:, 2] = cc.ravel(), centre[1 - axis], aa.ravel()
                st_w = self.st.with_images([p], False)
                parts = [
                    spectrum(st_w, torch.as_tensor(poses[i : i + chunk], dtype=dtype), ph)[0]
                    for i in range(0, len(poses), chunk)
                ]
                amp = torch.cat(parts).reshape(len(coord), len(self.az), *parts[0].shape[1:])
                self.walls.append((axis, amp))

    def spectra(self, ix: np.ndarray, iy: np.ndarray, ia: np.ndarray) -> torch.Tensor:
        """Bin amplitudes (B, M, Q) for grid indices (B,) each."""
        amp = self.direct.expand(len(ix), -1, -1).clone()
        for axis, w in self.walls:
            amp += w[ix if axis == 0 else iy, ia]
        return amp

    def signals(self, ix, iy, ia, n_samples: int = WINDOW_SAMPLES) -> torch.Tensor:
        return render(self.spectra(ix, iy, ia), self.bins, self.st, n_samples)

    def indices_of(self, pose_index: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(ix, iy, ia) of `sim.dataset.pose_grid`'s position-major order."""
        n_y, n_a = len(self.ys), len(self.az)
        return pose_index // (n_y * n_a), (pose_index // n_a) % n_y, pose_index % n_a
