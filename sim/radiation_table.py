"""Each rotor's radiation, tabulated: the source-ring sum as a smooth function of the listener.

The fast path's inner loop (`sim.synthesis`) needs, for every rotor r, image p and microphone
m, the source moments

    m_{rpmhj} = γ_p Σ_s α_sh e^{iψ_sh} e^{−i ω_h d_s/c} / (4π d_s) · ((d_s − ρ)/(c δ_max))^j,

with d_s the length of source s's path and ρ that of the rotor centre's. A first-order image
path is an isometry, so d_s is also the distance from the *real* source to the mirrored
microphone I_p⁻¹(mic): the sum depends only on where that mirrored microphone lies relative
to the rotor, v = ρ (cos φ, sin φ) in the rotor's body-frame coordinates. Taking out the
rotor-centre spreading and carrier phase leaves

    F_rhj(ρ, φ) = ρ e^{i ω_h ρ/c} Σ_s α_sh e^{iψ_sh} e^{−i ω_h d_s/c} / (4π d_s) · ((d_s − ρ)/(c δ_max))^j,

smooth and bounded outside the source ring: band-limited in φ (|n| ≲ 16 azimuthal modes at
1.5 ring radii: the wavelengths are 2.4–15 m against a 0.51 m ring) and analytic in u = ρ₀/ρ
down to u = 0 (the far field). It is tabulated once per source layout (rotors of one spin
share theirs) on a uniform (u, φ) grid, u ∈ [0, 1], and read back by 4 × 4-point Lagrange
interpolation (periodic in φ); m = γ_p e^{−iω_h ρ/c}/ρ · F. Listeners closer than ρ₀ (a
microphone and a rotor both near one wall) are summed exactly instead (`sim.synthesis`).

The grid is refined until the interpolation error at off-grid test points is below `tol`
relative to the largest |F| of that harmonic over the orders j (checked at build, see `build`):
order j reaches the signal multiplied by (2π n δ_max/T_p)^j / j! ≤ e^{x}, x ≲ 1.6.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

DEFAULT_TABLE_TOL = {torch.float32: 4e-6, torch.float64: 1e-6}  # float32 arithmetic alone errs by ~1e-6
RHO0_OVER_RING = 1.5  # tabulate from 1.5 source-ring radii outward; closer listeners are summed exactly
_MAX_CELLS = 1024  # per axis: a finer grid than this means the pattern is not smooth enough to tabulate


def ring_sum(
    rel_src: torch.Tensor,  # (S, D) or (L, S, D) source positions relative to the rotor centre, body frame
    amp: torch.Tensor,  # (S, H) complex α e^{iψ}
    omega_h: torch.Tensor,  # (H,) rad/s
    v: torch.Tensor,  # (L, 2) listener relative to the rotor centre
    speed_of_sound: float,
    delta_max_s: float,
    n_terms: int,
) -> torch.Tensor:
    """F_rhj at listeners v, (L, H, J) complex: the exact sum over the sources (float64 inside);
    rel_src (L, S, D): each listener's own rotor's sources."""
    rel_src, v = rel_src.double(), v.double()
    amp, omega_h = amp.to(torch.complex128), omega_h.double()
    out = []
    for i in range(0, len(v), 4096):
        v_chunk = v[i : i + 4096]
        src = rel_src[i : i + 4096] if rel_src.dim() == 3 else rel_src[None]
        d = torch.sqrt(((v_chunk[:, None, :] - src) ** 2).sum(-1))  # (L, S)
        rho = torch.sqrt((v_chunk**2).sum(-1))[:, None]  # (L, 1)
        phase = torch.exp(-1j * omega_h[None, :, None] * ((d - rho) / speed_of_sound)[:, None, :])  # (L, H, S)
        w = (rho / (4 * math.pi * d))[:, None, :] * phase * amp.T[None]  # (L, H, S)
        rel = (d - rho) / (speed_of_sound * delta_max_s)  # (L, S), |rel| ≤ 1
        powers = rel[..., None] ** torch.arange(n_terms, dtype=rel.dtype, device=rel.device)  # (L, S, J)
        out.append(torch.einsum("lhs,lsj->lhj", w, powers.to(w.dtype)))
    return torch.cat(out)


def ring_sum_planes(
    rel_src: torch.Tensor,  # (L, S, D) each listener's rotor's sources relative to its centre, body frame
    amp: torch.Tensor,  # (S, H) complex α e^{iψ}
    omega_h: torch.Tensor,  # (H,) rad/s
    v: torch.Tensor,  # (L, D) listener relative to the rotor centre
    speed_of_sound: float,
    delta_max_s: float,
    n_terms: int,
) -> torch.Tensor:
    """`ring_sum` as real planes (L, H, 2, J), in real arithmetic (float64): cos and sin instead of a
    complex exponential, the powers of δ by products, one real matrix product over the sources —
    ≈ 3× faster for the few near listeners of a forward call (the same sum to float64 rounding,
    `tests/test_radiation_table3d.py`)."""
    rel_src, v = rel_src.double(), v.double()
    d = torch.sqrt(((v[:, None, :] - rel_src) ** 2).sum(-1))  # (L, S)
    rho = torch.sqrt((v**2).sum(-1))[:, None]  # (L, 1)
    ang = ((d - rho) / speed_of_sound)[:, None, :] * omega_h.double()[None, :, None]  # (L, H, S)
    cos, sin, w = torch.cos(ang), torch.sin(ang), (rho / (4 * math.pi * d))[:, None, :]
    ar, ai = amp.real.double().T[None], amp.imag.double().T[None]  # (1, H, S)
    # w e^{−iωx} (a_r + i a_i): real (cos a_r + sin a_i), imaginary (cos a_i − sin a_r)
    y = torch.cat([w * (cos * ar + sin * ai), w * (cos * ai - sin * ar)], 1)  # (L, 2H, S)
    rel = (d - rho) / (speed_of_sound * delta_max_s)  # (L, S), |rel| ≤ 1
    powers = [torch.ones_like(rel)]
    for _ in range(1, n_terms):
        powers.append(powers[-1] * rel)
    out = torch.bmm(y, torch.stack(powers, -1))  # (L, 2H, J)
    n_h = amp.shape[1]
    return torch.stack([out[:, :n_h], out[:, n_h:]], -2)


def source_layouts(rel: torch.Tensor) -> tuple[list[torch.Tensor], list[int]]:
    """The distinct source layouts among the rotors' (R, S, D) positions relative to their centres
    (rotors of one spin share theirs), and each rotor's layout index."""
    layouts: list[torch.Tensor] = []
    layout_of_rotor = []
    for r in range(rel.shape[0]):
        match = [k for k, lay in enumerate(layouts) if torch.allclose(lay, rel[r], atol=1e-12)]
        if not match:
            layouts.append(rel[r])
        layout_of_rotor.append(match[0] if match else len(layouts) - 1)
    return layouts, layout_of_rotor


def exact_near(
    st, f: torch.Tensor, v: torch.Tensor, near: torch.Tensor, n_terms: int, real_arithmetic: bool = False
) -> torch.Tensor:
    """f (B, R, P, M, H, 2, J) with the listeners `near` (K, 4) indices (b, r, p, m) — inside the
    table's radius — replaced by the exact source sum (`ring_sum`, or with `real_arithmetic`
    `ring_sum_planes`: the 3-D path's); v (B, R, P, M, D) the listeners."""
    if not len(near):
        return f
    rel_src = (st.src_body - st.centre_body[:, None]).to(torch.float64)  # (R, S, D)
    b, r, p, m = near.unbind(-1)
    args = (rel_src[r], st.amp, st.omega_h, v[b, r, p, m], st.scene.speed_of_sound_m_s, st.delta_scale_s, n_terms)
    if real_arithmetic:  # all rotors at once
        planes = ring_sum_planes(*args)
    else:
        ring = ring_sum(*args)
        planes = torch.stack([ring.real, ring.imag], -2)
    return f.index_put((b, r, p, m), planes.to(f.dtype))


def _lagrange4(t: torch.Tensor) -> torch.Tensor:
    """Weights (…, 4) of the cubic through nodes 0, 1, 2, 3 evaluated at t."""
    t1, t2, t3 = t - 1, t - 2, t - 3
    return torch.stack([-t1 * t2 * t3 / 6, t * t2 * t3 / 2, -t * t1 * t3 / 2, t * t1 * t2 / 6], -1)


@dataclass
class RadiationTable:
    """F_rhj of every source layout on a (u, φ) grid; `lookup` interpolates it."""

    values: torch.Tensor  # (n_layouts, n_u, n_phi, H, 2, J) real, imaginary planes; u_i = i/(n_u−1), φ_k = 2πk/n_phi
    layout_of_rotor: torch.Tensor  # (R,) long
    rho0_m: float
    n_harmonics: int
    n_terms: int
    max_error: float  # measured at build: max relative interpolation error at off-grid points

    @classmethod
    def build(
        cls,
        src_body: torch.Tensor,  # (R, S, 2)
        centre_body: torch.Tensor,  # (R, 2)
        amp: torch.Tensor,  # (S, H)
        omega_h: torch.Tensor,  # (H,)
        speed_of_sound: float,
        delta_max_s: float,
        n_terms: int,
        tol: float | None = None,
        dtype: torch.dtype = torch.float32,
    ) -> RadiationTable:
        device = src_body.device  # built on the CPU in float64, then moved
        with torch.device("cpu"):  # whatever the caller's default device: the build makes its own tensors
            return cls._build_on_cpu(
                src_body, centre_body, amp, omega_h, speed_of_sound, delta_max_s, n_terms, tol, dtype, device
            )

    @classmethod
    def _build_on_cpu(
        cls,
        src_body: torch.Tensor,
        centre_body: torch.Tensor,
        amp: torch.Tensor,
        omega_h: torch.Tensor,
        speed_of_sound: float,
        delta_max_s: float,
        n_terms: int,
        tol: float | None,
        dtype: torch.dtype,
        device: torch.device,
    ) -> RadiationTable:
        tol = DEFAULT_TABLE_TOL[dtype] if tol is None else tol
        rel = (src_body - centre_body[:, None]).double().cpu()  # (R, S, 2)
        amp, omega_h = amp.cpu(), omega_h.cpu()
        layouts, layout_of_rotor = source_layouts(rel)
        ring = float(rel.norm(dim=-1).max())
        rho0 = RHO0_OVER_RING * max(ring, 1e-3)

        def exact(lay: torch.Tensor, u: torch.Tensor, phi: torch.Tensor) -> torch.Tensor:
            # u = 0 is the far field: a listener far enough that (ring/ρ)² is below float64 eps
            v = (rho0 / u.clamp(min=1e-7))[:, None] * torch.stack([phi.cos(), phi.sin()], -1)
            return ring_sum(lay, amp, omega_h, v, speed_of_sound, delta_max_s, n_terms)

        # off-grid test listeners: a 2-D Kronecker (golden-ratio) sequence — well spread, and no
        # random draw, which torch.func transforms refuse when a table is built inside one
        k_test = torch.arange(1, 513, dtype=torch.float64)
        u_test = torch.remainder(k_test * 0.7548776662466927, 1.0)
        phi_test = torch.remainder(k_test * 0.5698402909980532, 1.0) * 2 * math.pi
        truth = [exact(lay, u_test, phi_test) for lay in layouts]  # (T, H, J) each
        # errors are judged against each harmonic's largest moment: moment j enters the signal
        # multiplied by (2π n δ_max/T_p)^j / j!, so its error matters on the scale of moment 0
        scale = [t.abs().amax(dim=(0, 2), keepdim=True)[0].clamp(min=1e-300) for t in truth]  # (H, 1)

        # F is analytic in u and band-limited in φ: sample it exactly on a Chebyshev(u) ×
        # uniform(φ) grid, then fill the fine lookup grid by Chebyshev × trigonometric
        # interpolation (a few matrix products instead of a source sum per fine point)
        n_cheb, n_phi_c, n_u, n_phi = 24, 64, 65, 128
        while True:
            k = torch.arange(n_cheb, dtype=torch.float64)
            x_nodes = torch.cos(math.pi * (k + 0.5) / n_cheb)
            phi_c = torch.arange(n_phi_c, dtype=torch.float64) * (2 * math.pi / n_phi_c)
            uu, pp = torch.meshgrid((x_nodes + 1) / 2, phi_c, indexing="ij")
            samples = torch.stack([exact(lay, uu.reshape(-1), pp.reshape(-1)) for lay in layouts])
            samples = samples.reshape(len(layouts), n_cheb, n_phi_c, -1)  # (n_lay, K, Φc, H·J)
            cheb = torch.cos(k[:, None] * torch.arccos(x_nodes)[None, :]) * (2 / n_cheb)  # (K', K)
            cheb[0] /= 2
            coef_u = torch.einsum("ak,lkpc->lapc", cheb.to(samples.dtype), samples)
            coef_phi = torch.fft.fft(coef_u, dim=2) / n_phi_c  # (n_lay, K', Φc, H·J)
            while True:
                u_fine = torch.arange(n_u, dtype=torch.float64) / (n_u - 1)
                basis_u = torch.cos(k[None, :] * torch.arccos((2 * u_fine - 1).clamp(-1, 1))[:, None])
                on_u = torch.einsum("ia,lapc->lipc", basis_u.to(samples.dtype), coef_phi)  # (n_lay, n_u, Φc, ·)
                freq = torch.fft.fftfreq(n_phi_c, 1 / n_phi_c).long()
                spec = torch.zeros(*on_u.shape[:2], n_phi, on_u.shape[-1], dtype=on_u.dtype)
                spec[:, :, freq % n_phi] = on_u
                half = spec[:, :, n_phi - n_phi_c // 2] / 2  # split the coarse grid's Nyquist bin evenly
                spec[:, :, n_phi - n_phi_c // 2], spec[:, :, n_phi_c // 2] = half, half
                values = torch.fft.ifft(spec, dim=2) * n_phi  # (n_lay, n_u, n_phi, H·J)
                values = values.reshape(*values.shape[:3], amp.shape[1], n_terms)
                values = torch.stack([values.real, values.imag], -2)  # (…, H, 2, J)
                table = cls(
                    values=values,
                    layout_of_rotor=torch.tensor(layout_of_rotor),
                    rho0_m=rho0,
                    n_harmonics=amp.shape[1],
                    n_terms=n_terms,
                    max_error=math.inf,
                )
                err = 0.0
                for i, (t, sc) in enumerate(zip(truth, scale, strict=True)):
                    got = table.lookup(torch.full((512,), i), rho0 / u_test, phi_test)
                    got = torch.complex(got[..., 0, :], got[..., 1, :])
                    err = max(err, float(((got - t).abs().amax(0) / sc).max()))
                if err <= tol or max(n_u, n_phi) >= _MAX_CELLS:
                    break
                n_u, n_phi = 2 * n_u - 1, 2 * n_phi
            if err <= tol or n_cheb >= 96:
                break
            n_cheb, n_phi_c = 2 * n_cheb, 2 * n_phi_c  # the spectral samples were not enough
        if err > tol:
            raise ValueError(
                f"the rotor radiation pattern is too rough to tabulate to {tol:g} on a "
                f"{n_u} × {n_phi} grid (error {err:.2g}); use the exact sum (tabulated=False)"
            )
        table.max_error = err
        table.values = table.values.to(device=device, dtype=dtype)
        table.layout_of_rotor = table.layout_of_rotor.to(device)
        return table

    def lookup(self, layout: torch.Tensor, rho: torch.Tensor, phi: torch.Tensor) -> torch.Tensor:
        """F at listeners (ρ ≥ ρ₀, any φ) as real planes (L, H, 2, J): [..., 0, :] real, [..., 1, :]
        imaginary part; layout (L,) long index of each listener's rotor layout."""
        return lookup(self.values, self.rho0_m, layout, rho, phi)


def stencil(
    n_u: int, n_phi: int, rho0_m: float, layout: torch.Tensor, rho: torch.Tensor, phi: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Table rows (L, 16) and Lagrange weights (L, 16) of each listener's 4 × 4-point stencil."""
    fu = (rho0_m / rho).clamp(0, 1) * (n_u - 1)
    iu = (fu.floor().long() - 1).clamp(0, n_u - 4)  # stencil start: one-sided at the ends
    wu = _lagrange4(fu - iu)  # (L, 4)
    fp = torch.remainder(phi, 2 * math.pi) * (n_phi / (2 * math.pi))
    ip = fp.floor().long().clamp(max=n_phi - 1) - 1
    wp = _lagrange4(fp - ip)
    off = torch.arange(4, device=rho.device)
    rows = (layout[:, None, None] * n_u + iu[:, None, None] + off[None, :, None]) * n_phi
    rows = rows + torch.remainder(ip[:, None, None] + off[None, None, :], n_phi)  # (L, 4, 4)
    return rows.reshape(-1, 16), (wu[:, :, None] * wp[:, None, :]).reshape(-1, 16)


def lookup(
    values: torch.Tensor, rho0_m: float, layout: torch.Tensor, rho: torch.Tensor, phi: torch.Tensor
) -> torch.Tensor:
    """`RadiationTable.lookup` on the table tensor.

    The stencil (a floor of each listener's grid coordinates) is computed once per listener,
    then the 16 weighted table rows are summed by `embedding_bag`, ATen's weighted gather-sum,
    which never materialises the (L, 16, C) taps (stage times: `benchmarks/bench_forward.py
    --stages`)."""
    n_u, n_phi = values.shape[1:3]
    rows, weights = stencil(n_u, n_phi, rho0_m, layout, rho.to(values.dtype), phi.to(values.dtype))
    flat = values.reshape(-1, values[0, 0, 0].numel())
    out = torch.nn.functional.embedding_bag(rows, flat, per_sample_weights=weights, mode="sum")
    return out.reshape(-1, *values.shape[3:])


def listeners(
    poses: torch.Tensor,  # (B, 3)
    mics_body: torch.Tensor,  # (M, 2)
    centre_body: torch.Tensor,  # (R, 2)
    img_matrix: torch.Tensor,  # (P, 2, 2) first-order images only (no direct path)
    img_offset: torch.Tensor,  # (P, 2)
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Where each mirrored microphone lies relative to each rotor: ρ, φ, v_x, v_y (B, R, P, M), body frame.

    A first-order image path is an isometry: the image source's distance to a microphone is
    the real source's distance to the mirrored microphone I_p⁻¹(mic) = M_pᵀ (mic − o_p)."""
    c, s = torch.cos(poses[:, 2]), torch.sin(poses[:, 2])
    mx = c[:, None] * mics_body[:, 0] - s[:, None] * mics_body[:, 1] + poses[:, None, 0]  # (B, M)
    my = s[:, None] * mics_body[:, 0] + c[:, None] * mics_body[:, 1] + poses[:, None, 1]
    ex, ey = mx[:, None] - img_offset[None, :, 0, None], my[:, None] - img_offset[None, :, 1, None]  # (B, P, M)
    wx = img_matrix[None, :, 0, 0, None] * ex + img_matrix[None, :, 1, 0, None] * ey - poses[:, None, None, 0]
    wy = img_matrix[None, :, 0, 1, None] * ex + img_matrix[None, :, 1, 1, None] * ey - poses[:, None, None, 1]
    cb, sb = c[:, None, None], s[:, None, None]
    bx, by = cb * wx + sb * wy, -sb * wx + cb * wy
    vx = bx[:, None] - centre_body[None, :, 0, None, None]  # (B, R, P, M)
    vy = by[:, None] - centre_body[None, :, 1, None, None]
    return torch.sqrt(vx * vx + vy * vy), torch.atan2(vy, vx), vx, vy


def pattern_at(
    values: torch.Tensor,  # the table (n_layouts, n_u, n_phi, H, 2, J)
    rho0_m: float,
    layout_of_rotor: torch.Tensor,  # (R,) long
    rho: torch.Tensor,  # (B, R, P, M) from `listeners`
    phi: torch.Tensor,  # (B, R, P, M)
) -> torch.Tensor:
    """F at every listener of `listeners`, real planes (B, R, P, M, H, 2, J) (`carry` makes moments of it)."""
    layout = layout_of_rotor[None, :, None, None].expand_as(rho).reshape(-1)
    f = lookup(values, rho0_m, layout, rho.reshape(-1), phi.reshape(-1))
    return f.reshape(*rho.shape, *f.shape[1:])


def carry(f: torch.Tensor, rho: torch.Tensor, gain: torch.Tensor, omega_h: torch.Tensor, speed_of_sound: float):
    """m = γ e^{−iω_h ρ/c}/ρ · F on real planes: f (…, H, 2, J), ρ (…), γ broadcastable to (…, H)
    (a 3-D room's reflection depends on the harmonic)."""
    angle = (-1 / speed_of_sound) * rho[..., None] * omega_h  # (…, H)
    scale = gain / rho[..., None]
    k_re, k_im = (torch.cos(angle) * scale)[..., None], (torch.sin(angle) * scale)[..., None]
    f_re, f_im = f[..., 0, :], f[..., 1, :]
    return torch.stack([k_re * f_re - k_im * f_im, k_re * f_im + k_im * f_re], -2)
