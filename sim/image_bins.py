"""The modulated bins of many image paths, summed over the images: the likelihood's fast path.

`sim.synthesis.bin_amplitudes` forms each rotor's bin amplitudes Taylor order first,

    B_rmhn = Σ_p e^{−i2πnτ̄_rpm/T_p} Σ_j t_j(n) m_rpmhj,   t_j(n) = (−i 2π n δ_max/T_p)^j / j!,

an element-wise product over every image p, order parity and bin n: right for the synthesis'
few poses, slow for the ML fit's many (`models.physics.spectral_model`). Here the images'
phases come first, as one batched real matrix product over p for n ≥ 0:

    Y^c_rmhj(n) = Σ_p m_rpmhj c(2πnτ̄_rpm/T_p),   c = cos | −sin (the phase e^{−i2πnτ̄/T_p} = cos − i sin),

and the Taylor sum after it, on arrays P times smaller. With the signed weights of
`bin_amplitudes` (E_c = Σ_{j even} (−1)^{j/2} x^j/j! Y^c_j, O_c = Σ_{j odd} (−1)^{(j−1)/2} x^j/j! Y^c_j,
x = 2πnδ_max/T_p) and t_j(−n) = (−1)^j t_j(n):

    B(±n) = (E_cos + O_sin) ± i (E_sin − O_cos)   (E, O complex: the moments' real and imaginary planes).

The same sum as `bin_amplitudes`, in another order (float32 rounding apart: `tests/test_image_bins.py`).
"""

from __future__ import annotations

import math

import torch
from rotorloc.sim.inference import builds_cache
from rotorloc.sim.scene import SceneTensors


def taylor_weights(st: SceneTensors, n_b: int, n_terms: int, device=None) -> tuple[torch.Tensor, torch.Tensor]:
    """(even (⌈J/2⌉, n_b+1), odd (⌊J/2⌋, n_b+1)): the signed x^j/j! of `bin_amplitudes`, x = 2πnδ_max/T_p, n ≥ 0;
    cached on st per (n_b, J, device)."""
    cache = st.__dict__.setdefault("_taylor_weights", {})
    key = (n_b, n_terms, str(device))
    if key not in cache:
        cache[key] = _taylor_weights(st, n_b, n_terms, device)
    return cache[key]


@builds_cache
def _taylor_weights(st: SceneTensors, n_b: int, n_terms: int, device) -> tuple[torch.Tensor, torch.Tensor]:
    x = (2 * math.pi * st.delta_scale_s / st.scene.period_s) * torch.arange(n_b + 1, device=device).to(st.dtype)
    powers = [torch.ones_like(x)]
    for j in range(1, n_terms):
        powers.append(powers[-1] * x / j)  # x^j / j!
    sign = torch.tensor([1.0, 1.0, -1.0, -1.0], dtype=x.dtype, device=device)  # (−1)^⌊j/2⌋
    taylor = torch.stack(powers) * sign[torch.arange(n_terms, device=device) % 4, None]  # (J, n_b + 1)
    return taylor[0::2].contiguous(), taylor[1::2].contiguous()


def image_bin_amplitudes(
    st: SceneTensors, mom: torch.Tensor, centre_dist: torch.Tensor, n: torch.Tensor, n_terms: int
) -> torch.Tensor:
    """B (G, R, M, H, 2n_b+1) complex over n = −n_b … n_b, summed over the images: `bin_amplitudes`' B.

    mom: the moments as real planes (G, R, P, M, H, 2, J) (`sim.radiation_table3d.table_moments_3d`),
    centre_dist (G, R, P, M) m."""
    ng, n_rot, n_img, n_mic, n_h, _, _ = mom.shape
    n_b = (n.shape[0] - 1) // 2
    wavenumber = (-2 * math.pi / (st.scene.speed_of_sound_m_s * st.scene.period_s)) * torch.arange(
        n_b + 1, device=mom.device
    ).to(mom.dtype)
    angle = centre_dist.permute(0, 1, 3, 2)[..., None] * wavenumber  # (G, R, M, P, K)
    phase = torch.cat([torch.cos(angle), torch.sin(angle)], -1).reshape(-1, n_img, 2 * (n_b + 1))
    lhs = mom.permute(0, 1, 3, 4, 5, 6, 2).reshape(-1, n_h * 2 * n_terms, n_img)  # (G·R·M, H·2·J, P)
    y = torch.bmm(lhs, phase).view(ng, n_rot, n_mic, n_h, 2, n_terms, 2, n_b + 1)  # re|im, j, cos|sin, n
    even, odd = taylor_weights(st, n_b, n_terms, mom.device)
    e = (y[..., 0::2, :, :] * even[:, None]).sum(-3)  # (G, R, M, H, re|im, cos|sin, K)
    o = (y[..., 1::2, :, :] * odd[:, None]).sum(-3)
    a = e[..., 0, :] + o[..., 1, :]  # E_cos + O_sin (…, re|im, K)
    d = e[..., 1, :] - o[..., 0, :]  # E_sin − O_cos
    re = torch.cat([(a[..., 0, :] + d[..., 1, :])[..., 1:].flip(-1), a[..., 0, :] - d[..., 1, :]], -1)
    im = torch.cat([(a[..., 1, :] - d[..., 0, :])[..., 1:].flip(-1), a[..., 1, :] + d[..., 0, :]], -1)
    return torch.complex(re, im)
