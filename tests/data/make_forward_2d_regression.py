"""Today's 2-D outputs (main @ 63af008), for tests/test_forward_regression_2d.py."""

import numpy as np
import torch
from rotorloc.sim.modulation import period_grid, phase
from rotorloc.sim.room import Room
from rotorloc.sim.scene import Scene
from rotorloc.sim.synthesis import spectrum, synthesize, synthesize_reference

beta = torch.zeros(4, 10, dtype=torch.float64)
beta[:, 0] = torch.tensor([30.0, -20.0, 12.0, 25.0])
beta[:, 2] = torch.tensor([5.0, 9.0, -7.0, 3.0])
ph = phase(beta, period_grid(dtype=torch.float64))
poses = torch.tensor([[2.5, 2.5, 0.0], [1.1, 3.7, 2.3], [3.9, 1.05, -0.8]], dtype=torch.float64)
out = {}
ref = Scene()
out["ref_fast64_unmod"] = synthesize(ref.tensors(torch.float64), poses, None, n_samples=64).numpy()
out["ref_fast64_mod"] = synthesize(ref.tensors(torch.float64), poses, ph, n_samples=64).numpy()
out["ref_fast32_mod"] = synthesize(ref.tensors(torch.float32), poses.float(), ph.float(), n_samples=64).numpy()
out["ref_sum64_mod"] = synthesize(ref.tensors(torch.float64, tabulated=False), poses, ph, n_samples=64).numpy()
out["ref_exact_mod"] = synthesize_reference(ref, poses[:2], ph, n_samples=32).numpy()
sh = Scene(room=Room.sheared(30.0, gamma=0.6, max_order=2))
p2 = torch.tensor([[2.6, 2.4, 0.7], [3.5, 3.6, 1.9]], dtype=torch.float64)
out["sheared2_fast64_unmod"] = synthesize(sh.tensors(torch.float64), p2, None, n_samples=64).numpy()
out["sheared2_exact_mod"] = synthesize_reference(sh, p2[:1], ph, n_samples=32).numpy()
rect3 = Scene(room=Room.rectangle(6, 5, 0.7, 3))
out["rect3_fast64_unmod"] = synthesize(rect3.tensors(torch.float64), p2, None, n_samples=64).numpy()
a, b = spectrum(ref.tensors(torch.float64), poses, ph)
out["ref_spectrum_mod"] = a.numpy()
out["ref_spectrum_bins"] = b.numpy()
np.savez_compressed("tests/data/forward_2d_regression.npz", **out)
print({k: v.shape for k, v in out.items()})
