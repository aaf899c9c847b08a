"""Each rotor's radiation tabulated in three dimensions: the fast path of a 3-D box.

As in 2-D (`sim.radiation_table`), every image path is an isometry, so a source's path
length to a microphone is the real source's distance to the mirrored microphone
I_p⁻¹(mic); in the rotor's body frame that listener is v = R (sin θ cos φ, sin θ sin φ, cos θ).
The rotor's sources lie in its plane (body z = 0), so the ring sum

    F_rhj(v) = R e^{i ω_h R/c} Σ_s α_sh e^{iψ_sh} e^{−i ω_h d_s/c} / (4π d_s) · ((d_s − R)/(c δ_max))^j

depends on z only through z² (above and below the plane alike): it is tabulated over
u = ρ₀/R ∈ [0, 1], s = sin θ ∈ [0, 1] and φ. In s it is a polynomial-like function (the
azimuthal mode n enters as sⁿ times a function of s²), smooth up to s = 1 (the plane). The
exact sum is sampled on a Chebyshev(u) × Chebyshev(s) × uniform(φ) grid, spread onto a fine
uniform grid by the spectral interpolant, and read back by 4 × 4 × 4-point Lagrange
interpolation (64 weighted rows, one `embedding_bag`). Listeners inside ρ₀ = 1.5 ring radii
are summed exactly. The error at off-grid points is measured at build (`max_error`).
The moments are m = Π√(1 − α(f_h)) e^{−iω_h R/c}/R · F.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from rotorloc.sim.radiation_table import RHO0_OVER_RING, _lagrange4, ring_sum

# The modulated orders (J > 1) of the default source model miss TABLE_TOL_3D on GRID_3D (3e-4;
# 5e-5 with 97 cells in s, at 400 s of build on the loaded 2-core VM): only J = 1 (unmodulated)
# is tabulated, modulated windows take the exact source sum (`sim.synthesis.spectrum`).
MAX_TABULATED_TERMS_3D = 1
TABLE_TOL_3D = 2e-5  # relative to each harmonic's largest moment; the fast path's budget is 1e-4
GRID_3D = (24, 16, 64, 65, 65, 128)  # Chebyshev u, s; φ samples; fine u, s, φ (33 in s: 1.2e-4)


@dataclass
class RadiationTable3D:
    values: torch.Tensor  # (n_layouts, n_u, n_s, n_phi, H, 2, J)
    layout_of_rotor: torch.Tensor  # (R,) long
    rho0_m: float
    n_terms: int
    max_error: float

    @classmethod
    def build(cls, st, n_terms: int, dtype: torch.dtype) -> RadiationTable3D:
        rel = (st.src_body - st.centre_body[:, None]).double().cpu()  # (R, S, 3), z = 0
        amp, omega_h, c = st.amp.cpu(), st.omega_h.cpu(), st.scene.speed_of_sound_m_s
        layouts, layout_of_rotor = [], []
        for r in range(rel.shape[0]):
            match = [k for k, lay in enumerate(layouts) if torch.allclose(lay, rel[r], atol=1e-12)]
            if not match:
                layouts.append(rel[r])
            layout_of_rotor.append(match[0] if match else len(layouts) - 1)
        rho0 = RHO0_OVER_RING * max(float(rel.norm(dim=-1).max()), 1e-3)

        def exact(lay, u, s, phi):
            big_r = rho0 / u.clamp(min=1e-7)
            h = torch.sqrt((1 - s * s).clamp(min=0))
            v = big_r[:, None] * torch.stack([s * phi.cos(), s * phi.sin(), h], -1)
            return ring_sum(lay, amp, omega_h, v, c, st.delta_scale_s, n_terms)  # (L, H, J)

        n_cu, n_cs, n_cp, n_u, n_s, n_phi = GRID_3D

        def cheb(n):
            k = torch.arange(n, dtype=torch.float64)
            x = torch.cos(math.pi * (k + 0.5) / n)
            m = torch.cos(k[:, None] * torch.arccos(x)[None, :]) * (2 / n)  # (K', K): coefficients from samples
            m[0] /= 2
            return k, (x + 1) / 2, m

        ku, xu, mu = cheb(n_cu)
        ks, xs, ms = cheb(n_cs)
        phi_c = torch.arange(n_cp, dtype=torch.float64) * (2 * math.pi / n_cp)
        uu, ss, pp = torch.meshgrid(xu, xs, phi_c, indexing="ij")
        fine_u = torch.arange(n_u, dtype=torch.float64) / (n_u - 1)
        fine_s = torch.arange(n_s, dtype=torch.float64) / (n_s - 1)
        bu = torch.cos(ku[None] * torch.arccos((2 * fine_u - 1).clamp(-1, 1))[:, None])  # (n_u, K)
        bs = torch.cos(ks[None] * torch.arccos((2 * fine_s - 1).clamp(-1, 1))[:, None])
        tables = []
        for lay in layouts:
            smp = exact(lay, uu.reshape(-1), ss.reshape(-1), pp.reshape(-1)).reshape(n_cu, n_cs, n_cp, -1)
            coef = torch.einsum("au,bs,uspc->abpc", mu.to(smp.dtype), ms.to(smp.dtype), smp)
            on = torch.einsum("ia,jb,abpc->ijpc", bu.to(smp.dtype), bs.to(smp.dtype), coef)  # (n_u, n_s, Φc, C)
            spec = torch.fft.fft(on, dim=2) / n_cp
            freq = torch.fft.fftfreq(n_cp, 1 / n_cp).long()
            big = torch.zeros(n_u, n_s, n_phi, spec.shape[-1], dtype=spec.dtype)
            big[:, :, freq % n_phi] = spec
            half = big[:, :, n_phi - n_cp // 2] / 2  # split the coarse grid's Nyquist bin evenly
            big[:, :, n_phi - n_cp // 2], big[:, :, n_cp // 2] = half, half
            vals = (torch.fft.ifft(big, dim=2) * n_phi).reshape(n_u, n_s, n_phi, amp.shape[1], n_terms)
            tables.append(torch.stack([vals.real, vals.imag], -2))
        table = cls(torch.stack(tables), torch.tensor(layout_of_rotor), rho0, n_terms, math.inf)
        # off-grid check: a 3-D Kronecker sequence (no random draw: torch.func refuses those)
        k = torch.arange(1, 513, dtype=torch.float64)
        u_t, s_t, p_t = (torch.remainder(k * a, 1.0) for a in (0.8191725134, 0.6710436067, 0.5497004779))
        p_t = p_t * 2 * math.pi
        err = 0.0
        for i, lay in enumerate(layouts):
            truth = exact(lay, u_t, s_t, p_t)
            h = torch.sqrt((1 - s_t * s_t).clamp(min=0))
            v = (rho0 / u_t)[:, None] * torch.stack([s_t * p_t.cos(), s_t * p_t.sin(), h], -1)
            got = lookup3d(table.values, rho0, torch.full((512,), i), v)
            got = torch.complex(got[..., 0, :], got[..., 1, :])
            scale = truth.abs().amax(dim=(0, 2)).clamp(min=1e-300)[:, None]
            err = max(err, float(((got - truth).abs().amax(0) / scale).max()))
        if err > TABLE_TOL_3D:
            raise ValueError(f"the 3-D rotor radiation table errs by {err:.2g} > {TABLE_TOL_3D:g}; use tabulated=False")
        table.max_error = err
        table.values = table.values.to(device=st.src_body.device, dtype=dtype)
        table.layout_of_rotor = table.layout_of_rotor.to(st.src_body.device)
        return table


def lookup3d(values: torch.Tensor, rho0_m: float, layout: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """F at listeners v (L, 3) (|v| ≥ ρ₀) as real planes (L, H, 2, J), 4 × 4 × 4-point Lagrange."""
    n_u, n_s, n_phi = values.shape[1:4]
    v = v.to(values.dtype)
    big_r = torch.sqrt((v * v).sum(-1))
    rho_h = torch.sqrt(v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1])
    off = torch.arange(4, device=v.device)

    def axis(f, n):
        i0 = (f.floor().long() - 1).clamp(0, n - 4)
        return i0, _lagrange4(f - i0)

    iu, wu = axis((rho0_m / big_r).clamp(0, 1) * (n_u - 1), n_u)
    i_s, ws = axis((rho_h / big_r).clamp(0, 1) * (n_s - 1), n_s)
    fp = torch.remainder(torch.atan2(v[:, 1], v[:, 0]), 2 * math.pi) * (n_phi / (2 * math.pi))
    ip = fp.floor().long().clamp(max=n_phi - 1) - 1
    wp = _lagrange4(fp - ip)
    rows = ((layout[:, None] * n_u + iu[:, None] + off) * n_s)[:, :, None] + (i_s[:, None] + off)[:, None, :]
    rows = rows[..., None] * n_phi + torch.remainder(ip[:, None] + off, n_phi)[:, None, None, :]  # (L, 4, 4, 4)
    w = wu[:, :, None, None] * ws[:, None, :, None] * wp[:, None, None, :]
    flat = values.reshape(-1, values[0, 0, 0, 0].numel())
    out = torch.nn.functional.embedding_bag(
        rows.reshape(-1, 64), flat, per_sample_weights=w.reshape(-1, 64), mode="sum"
    )
    return out.reshape(-1, *values.shape[4:])


def table_for(st, n_terms: int) -> RadiationTable3D | None:
    """The scene's 3-D table up to Taylor order `n_terms`, built on first use and cached (a larger
    one is sliced); None where the pattern is too rough to tabulate to TABLE_TOL_3D (remembered)."""
    cache = st.__dict__.setdefault("_radiation_tables_3d", {})
    if n_terms > MAX_TABULATED_TERMS_3D:
        return None
    if n_terms not in cache:
        bigger = [j for j in cache if j >= n_terms and cache[j] is not None]
        if bigger:
            src = cache[min(bigger)]
            cache[n_terms] = RadiationTable3D(
                src.values[..., :n_terms].contiguous(), src.layout_of_rotor, src.rho0_m, n_terms, src.max_error
            )
        else:  # only the orders asked for: a 16-order 3-D table would take ≈ 0.3 GB
            try:
                cache[n_terms] = RadiationTable3D.build(st, n_terms, st.dtype)
            except ValueError:
                cache[n_terms] = None
    return cache[n_terms]


def table_moments_3d(st, poses: torch.Tensor, n_terms: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Image moments as real planes (B, R, P', M, H, 2, J) and rotor-centre distances (B, R, P', M)."""
    from rotorloc.sim.geometry import rotation3
    from rotorloc.sim.synthesis import _check_body_inside, as_planes

    table = table_for(st, n_terms)
    _check_body_inside(st, poses)
    rot, org = rotation3(poses), poses[:, :3]  # (B, 3, 3), (B, 3)
    mic = torch.einsum("bij,mj->bmi", rot, st.mics_body) + org[:, None]  # (B, M, 3)
    mat, off = st.img_matrix[1:], st.img_offset[1:]  # (P, 3, 3), (P, 3)
    mirrored = torch.einsum("pji,bpmj->bpmi", mat, mic[:, None] - off[None, :, None])  # M_pᵀ (mic − o_p)
    body = torch.einsum("bji,bpmj->bpmi", rot, mirrored - org[:, None, None])  # (B, P, M, 3)
    v = body[:, None] - st.centre_body[None, :, None, None]  # (B, R, P, M, 3)
    big_r = torch.sqrt((v * v).sum(-1))
    layout = table.layout_of_rotor[None, :, None, None].expand_as(big_r).reshape(-1)
    f = lookup3d(table.values, table.rho0_m, layout, v.reshape(-1, 3)).reshape(*big_r.shape, *table.values.shape[4:])
    near = torch.nonzero(big_r < table.rho0_m)
    if len(near):
        rel_src = (st.src_body - st.centre_body[:, None]).to(torch.float64)
        b, r, p, m = near.unbind(-1)
        vn = v[b, r, p, m]
        exact = torch.zeros(len(near), *f.shape[-3:], dtype=f.dtype, device=f.device)
        for k in range(rel_src.shape[0]):
            sel = r == k
            if sel.any():
                ring = ring_sum(
                    rel_src[k], st.amp, st.omega_h, vn[sel], st.scene.speed_of_sound_m_s, st.delta_scale_s, n_terms
                )
                exact[sel] = as_planes(ring).to(f.dtype)
        f = f.index_put((b, r, p, m), exact)
    angle = (-1 / st.scene.speed_of_sound_m_s) * big_r[..., None] * st.omega_h  # (B, R, P, M, H)
    scale = st.img_refl[1:][None, None, :, None, :] / big_r[..., None]
    k_re, k_im = (torch.cos(angle) * scale)[..., None], (torch.sin(angle) * scale)[..., None]
    f_re, f_im = f[..., 0, :], f[..., 1, :]
    return torch.stack([k_re * f_re - k_im * f_im, k_re * f_im + k_im * f_re], -2), big_r
