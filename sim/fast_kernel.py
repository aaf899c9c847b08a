"""torch.compile for the fast path (`compiled`), and the source-sum inner loop as one fusable
function: image distances and source moments (used with `tabulated=False`; by default the
image moments come from `sim.radiation_table`).

    m_{brpmhj} = Σ_s g α_sh e^{iψ_sh} e^{−i ω_h τ_s} (δ_s / δ_max)^j

for all poses b, rotors r, images p (direct path excluded: it is cached per scene),
microphones m, harmonics h and Taylor orders j, where τ_s = d_s / c and δ_s = τ_s − τ̄ is
the extra delay over the rotor centre's. Written in real arithmetic with reductions over
the sources so that `torch.compile` (Inductor) fuses it into a single loop: eager PyTorch
materialises a dozen (B, R, P, M, H, S) temporaries and is memory-bound. Only valid where
every image path is visible (rectangles up to first order; see `SceneTensors.all_visible`).
Only pure kernels are compiled: a floor-based stencil fused into a gather was recomputed per
channel read, and two roundings of one coordinate could pick two stencils (`sim.radiation_table`).
"""

from __future__ import annotations

import math

import torch


def image_moments(
    poses: torch.Tensor,  # (B, 3)
    src_body: torch.Tensor,  # (R, S, 2)
    centre_body: torch.Tensor,  # (R, 2)
    mics_body: torch.Tensor,  # (M, 2)
    img_matrix: torch.Tensor,  # (P, 2, 2)
    img_offset: torch.Tensor,  # (P, 2)
    img_gain: torch.Tensor,  # (P,)
    omega_h: torch.Tensor,  # (H,)
    amp_re: torch.Tensor,  # (H, S)
    amp_im: torch.Tensor,  # (H, S)
    speed_of_sound: float,
    delta_max: float,
    n_terms: int,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(moments real, moments imag) (B, R, P, M, H, J) and rotor-centre distances (B, R, P, M)."""
    c, s = torch.cos(poses[:, 2]), torch.sin(poses[:, 2])
    rot = torch.stack([torch.stack([c, -s], -1), torch.stack([s, c], -1)], -2)  # (B, 2, 2)
    xy = poses[:, None, :2]
    src = torch.einsum("bij,rsj->brsi", rot, src_body) + xy[:, None]  # (B, R, S, 2)
    cen = torch.einsum("bij,rj->bri", rot, centre_body) + xy  # (B, R, 2)
    mic = torch.einsum("bij,mj->bmi", rot, mics_body) + xy  # (B, M, 2)
    img = torch.einsum("pij,brsj->brpsi", img_matrix, src) + img_offset[:, None, :]  # (B, R, P, S, 2)
    img_c = torch.einsum("pij,brj->brpi", img_matrix, cen) + img_offset  # (B, R, P, 2)
    dx = img[:, :, :, None, :, 0] - mic[:, None, None, :, None, 0]  # (B, R, P, M, S)
    dy = img[:, :, :, None, :, 1] - mic[:, None, None, :, None, 1]
    dist = torch.sqrt(dx * dx + dy * dy)
    cdx = img_c[:, :, :, None, 0] - mic[:, None, None, :, 0]
    cdy = img_c[:, :, :, None, 1] - mic[:, None, None, :, 1]
    centre_dist = torch.sqrt(cdx * cdx + cdy * cdy)  # (B, R, P, M)
    tau = dist / speed_of_sound
    gain = img_gain[:, None, None] / (4 * math.pi * dist)
    ang = tau[..., None, :] * omega_h[:, None]  # (B, R, P, M, H, S)
    gc = gain[..., None, :] * torch.cos(ang)
    gs = gain[..., None, :] * torch.sin(ang)
    yr = gc * amp_re + gs * amp_im  # Re[(g cos − i g sin)(a_r + i a_i)]
    yi = gc * amp_im - gs * amp_re
    rel = ((tau - centre_dist[..., None] / speed_of_sound) / delta_max)[..., None, :]  # (B, R, P, M, 1, S)
    re, im = [yr.sum(-1)], [yi.sum(-1)]
    power = rel
    for j in range(1, n_terms):
        re.append((yr * power).sum(-1))
        im.append((yi * power).sum(-1))
        if j + 1 < n_terms:
            power = power * rel
    return torch.stack(re, -1), torch.stack(im, -1), centre_dist


_compiled: dict = {}


def compiled(fn):
    """`fn` through torch.compile (Inductor), compiled once per process (~10–20 s cold)."""
    if fn not in _compiled:
        import torch._dynamo

        # one graph per Taylor order, image count and source count in use; past the default
        # limit of 8 dynamo would silently fall back to eager
        for knob in ("recompile_limit", "cache_size_limit"):
            if hasattr(torch._dynamo.config, knob):
                setattr(torch._dynamo.config, knob, max(64, getattr(torch._dynamo.config, knob)))
        _compiled[fn] = torch.compile(fn, dynamic=None)  # automatic: static until a size changes
    return _compiled[fn]
