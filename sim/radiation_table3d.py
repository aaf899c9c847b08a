"""Each rotor's radiation tabulated in three dimensions: the fast path of a 3-D box.

As in 2-D (`sim.radiation_table`), every image path is an isometry, so a source's path
length to a microphone is the real source's distance to the mirrored microphone
I_p⁻¹(mic); in the rotor's body frame that listener is v = R (sin θ cos φ, sin θ sin φ, cos θ).
The rotor's sources lie in its plane (body z = 0), so the ring sum

    F_rhj(v) = R e^{i ω_h R/c} Σ_s α_sh e^{iψ_sh} e^{−i ω_h d_s/c} / (4π d_s) · ((d_s − R)/(c δ_max))^j

depends on z only through z² (above and below the plane alike): it is tabulated over
u = ρ₀/R ∈ [0, 1], the polar angle θ ∈ [0, π/2] and φ. The azimuthal mode n enters as
sinⁿθ times a function of sin²θ: uniform in θ (not in sin θ) its fourth derivative near the
plane grows as n² instead of n⁴, which the Taylor orders j (modes up to n + j) need. The exact
sum is sampled on a Chebyshev(u) × Chebyshev(sin θ) × uniform(φ) grid, spread onto a fine
uniform (u, θ, φ) grid by the spectral interpolant, and read back by 4 × 4 × 4-point Lagrange
interpolation (64 weighted rows, one `embedding_bag`). Listeners inside ρ₀ = 2 ring radii
(the ring's near field, where the pattern is sharpest) are summed exactly.
The moments are m = Π√(1 − α(f_h)) e^{−iω_h R/c}/R · F.

Accuracy (measured at build, off-grid, `term_errors`): order j's error relative to each
harmonic's largest moment, ε_j; it reaches the signal multiplied by x^j/j!, x = 2π n_b δ_max/T_p
(`sim.synthesis.bin_amplitudes`), so a band is served when Σ_j ε_j x^j/j! ≤ TABLE_TOL_3D
(`serves`); else that call takes the exact source sum. A table takes ≈ 1 min to build on
the 2-core VM: it is stored in the user cache (`sim.cache`), keyed by a hash of everything
it depends on, and rebuilt when missing or when the key changes.
"""

from __future__ import annotations

import hashlib
import math
import os
import pickle
import tempfile
from dataclasses import dataclass

import torch
from rotorloc.sim.inference import builds_cache
from rotorloc.sim.radiation_table import _lagrange4, carry, exact_near, ring_sum, source_layouts

RHO0_OVER_RING_3D = 2.0  # tabulate from 2 source-ring radii outward; closer listeners are summed exactly
TABLE_TOL_3D = 5e-5  # Σ_j ε_j x^j/j!, relative to each harmonic's largest moment; the fast path's budget is 1e-4
GRID_3D = (24, 16, 64, 33, 33, 128)  # Chebyshev u, sin θ; φ samples; fine u, θ, φ
MODULATED_TERMS_3D = 12  # Taylor orders built at once for modulated windows (served by slices): n_b ≲ 60
TEST_POINTS_3D = 2048  # off-grid listeners of the build's error measurement
TABLE_FORMAT_3D = 1  # part of the cache key: bump when the table's construction changes


@dataclass
class RadiationTable3D:
    values: torch.Tensor  # (n_layouts, n_u, n_θ, n_phi, H, 2, J)
    layout_of_rotor: torch.Tensor  # (R,) long
    rho0_m: float
    n_terms: int
    term_errors: tuple[float, ...]  # ε_j (J,): max relative error of order j at off-grid listeners
    stencils: torch.Tensor | None = None  # `phi_stencils(values)` where a row is small (unmodulated), else None
    padded: torch.Tensor | None = None  # `phi_padded(values)` (modulated: `table_for`), else None

    @property
    def max_error(self) -> float:
        return max(self.term_errors)

    def error_at(self, x: float) -> float:
        """Σ_j ε_j x^j/j!: the table's error in a bin amplitude at x = 2π n δ_max/T_p."""
        return sum(e * x**j / math.factorial(j) for j, e in enumerate(self.term_errors))

    def sliced(self, n_terms: int) -> RadiationTable3D:
        """The first n_terms orders: a view of the values, read through its own `phi_padded` copy."""
        values = self.values[..., :n_terms]
        return RadiationTable3D(
            values, self.layout_of_rotor, self.rho0_m, n_terms, self.term_errors[:n_terms], padded=phi_padded(values)
        )

    @classmethod
    def build(cls, st, n_terms: int, dtype: torch.dtype) -> RadiationTable3D:
        rel = (st.src_body - st.centre_body[:, None]).double().cpu()  # (R, S, 3), z = 0
        amp, omega_h, c = st.amp.cpu(), st.omega_h.cpu(), st.scene.speed_of_sound_m_s
        layouts, layout_of_rotor = source_layouts(rel)
        rho0 = RHO0_OVER_RING_3D * max(float(rel.norm(dim=-1).max()), 1e-3)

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
        fine_s = torch.sin(torch.arange(n_s, dtype=torch.float64) * (math.pi / 2 / (n_s - 1)))  # uniform in θ
        bu = torch.cos(ku[None] * torch.arccos((2 * fine_u - 1).clamp(-1, 1))[:, None])  # (n_u, K)
        bs = torch.cos(ks[None] * torch.arccos((2 * fine_s - 1).clamp(-1, 1))[:, None])
        tables = []
        for lay in layouts:
            smp = exact(lay, uu.reshape(-1), ss.reshape(-1), pp.reshape(-1)).reshape(n_cu, n_cs, n_cp, -1)
            coef = torch.einsum("au,bs,uspc->abpc", mu.to(smp.dtype), ms.to(smp.dtype), smp)
            on = torch.einsum("ia,jb,abpc->ijpc", bu.to(smp.dtype), bs.to(smp.dtype), coef)  # (n_u, n_θ, Φc, C)
            spec = torch.fft.fft(on, dim=2) / n_cp
            freq = torch.fft.fftfreq(n_cp, 1 / n_cp).long()
            big = torch.zeros(n_u, n_s, n_phi, spec.shape[-1], dtype=spec.dtype)
            big[:, :, freq % n_phi] = spec
            half = big[:, :, n_phi - n_cp // 2] / 2  # split the coarse grid's Nyquist bin evenly
            big[:, :, n_phi - n_cp // 2], big[:, :, n_cp // 2] = half, half
            vals = (torch.fft.ifft(big, dim=2) * n_phi).reshape(n_u, n_s, n_phi, amp.shape[1], n_terms)
            tables.append(torch.stack([vals.real, vals.imag], -2))
        table = cls(torch.stack(tables), torch.tensor(layout_of_rotor), rho0, n_terms, ())
        # off-grid check: a 3-D Kronecker sequence (no random draw: torch.func refuses those)
        k = torch.arange(1, TEST_POINTS_3D + 1, dtype=torch.float64)
        u_t, s_t, p_t = (torch.remainder(k * a, 1.0) for a in (0.8191725134, 0.6710436067, 0.5497004779))
        p_t = p_t * 2 * math.pi
        err = torch.zeros(n_terms, dtype=torch.float64)
        for i, lay in enumerate(layouts):
            truth = exact(lay, u_t, s_t, p_t)
            h = torch.sqrt((1 - s_t * s_t).clamp(min=0))
            v = (rho0 / u_t)[:, None] * torch.stack([s_t * p_t.cos(), s_t * p_t.sin(), h], -1)
            got = lookup3d(table.values, rho0, torch.full((len(k),), i), v)
            got = torch.complex(got[..., 0, :], got[..., 1, :])
            scale = truth.abs().amax(dim=(0, 2)).clamp(min=1e-300)[:, None]  # (H, 1)
            err = torch.maximum(err, ((got - truth).abs().amax(0) / scale).amax(0))
        table.term_errors = tuple(err.tolist())
        table.values = table.values.to(device=st.src_body.device, dtype=dtype)
        table.layout_of_rotor = table.layout_of_rotor.to(st.src_body.device)
        return table


def _stencil3d(n_u: int, n_s: int, n_phi: int, rho0_m: float, v: torch.Tensor):
    """Each listener's 4 × 4 × 4-point stencil: start nodes iu, iθ, iφ (L,) and Lagrange weights (L, 4) each."""
    big_r = torch.sqrt((v * v).sum(-1))
    rho_h = torch.sqrt(v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1])

    def axis(f, n):
        i0 = (f.floor().long() - 1).clamp(0, n - 4)
        return i0, _lagrange4(f - i0)

    iu, wu = axis((rho0_m / big_r).clamp(0, 1) * (n_u - 1), n_u)
    i_s, ws = axis(torch.atan2(rho_h, v[:, 2].abs()) * ((n_s - 1) / (math.pi / 2)), n_s)
    fp = torch.remainder(torch.atan2(v[:, 1], v[:, 0]), 2 * math.pi) * (n_phi / (2 * math.pi))
    ip = fp.floor().long().clamp(max=n_phi - 1) - 1
    return iu, wu, i_s, ws, ip, _lagrange4(fp - ip)


_STENCIL_BOUNDS: dict[tuple, tuple[torch.Tensor, torch.Tensor]] = {}
_TAPS: dict[tuple, tuple[torch.Tensor, torch.Tensor]] = {}


def _padded_taps(n_s: int, n_pp: int, dtype: torch.dtype, device) -> tuple[torch.Tensor, torch.Tensor]:
    """(the 64 rows' offsets from a stencil's first node (64,), the (u, θ, φ) row strides (3, 1)) of a
    `phi_padded` table with n_θ = n_s and n_pp φ nodes (cached)."""
    key = (n_s, n_pp, dtype, device)
    if key not in _TAPS:
        _TAPS[key] = _build_taps(n_s, n_pp, dtype, device)
    return _TAPS[key]


@builds_cache
def _build_taps(n_s: int, n_pp: int, dtype: torch.dtype, device) -> tuple[torch.Tensor, torch.Tensor]:
    off = torch.arange(4, device=device, dtype=dtype)
    taps = (((off[:, None, None] * n_s + off[None, :, None]) * n_pp) + off[None, None, :]).reshape(64)
    return taps, torch.tensor([[n_s * n_pp], [n_pp], [1]], dtype=dtype, device=device)


@builds_cache
def _stencil_bounds(n_u: int, n_s: int, n_phi: int, device) -> tuple[torch.Tensor, torch.Tensor]:
    """(lo, hi) (3, 1) of a stencil's first node along u, θ, φ: inside the grid in u and θ; in φ from
    −1 to n_φ − 2, the padded table's first and last full stencils (`phi_padded`)."""
    lo = torch.tensor([[0.0], [0.0], [-1.0]], device=device)
    hi = torch.tensor([[n_u - 4.0], [n_s - 4.0], [n_phi - 2.0]], device=device)
    _STENCIL_BOUNDS[(n_u, n_s, n_phi, device)] = lo, hi
    return lo, hi


def _lagrange4_rows(t: torch.Tensor) -> torch.Tensor:
    """`_lagrange4` with the 4 weights on axis 1: (A, 4, L) for t (A, L)."""
    t1, t2, t3 = t - 1, t - 2, t - 3
    return torch.stack([-t1 * t2 * t3 / 6, t * t2 * t3 / 2, -t * t1 * t3 / 2, t * t1 * t2 / 6], 1)


def lookup3d(values: torch.Tensor, rho0_m: float, layout: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """F at listeners v (L, 3) (|v| ≥ ρ₀) as real planes (L, H, 2, J), 4 × 4 × 4-point Lagrange."""
    n_u, n_s, n_phi = values.shape[1:4]
    iu, wu, i_s, ws, ip, wp = _stencil3d(n_u, n_s, n_phi, rho0_m, v.to(values.dtype))
    off = torch.arange(4, device=v.device)
    rows = ((layout[:, None] * n_u + iu[:, None] + off) * n_s)[:, :, None] + (i_s[:, None] + off)[:, None, :]
    rows = rows[..., None] * n_phi + torch.remainder(ip[:, None] + off, n_phi)[:, None, None, :]  # (L, 4, 4, 4)
    w = wu[:, :, None, None] * ws[:, None, :, None] * wp[:, None, None, :]
    flat = values.reshape(-1, values[0, 0, 0, 0].numel())
    out = torch.nn.functional.embedding_bag(
        rows.reshape(-1, 64), flat, per_sample_weights=w.reshape(-1, 64), mode="sum"
    )
    return out.reshape(-1, *values.shape[4:])


def phi_padded(values: torch.Tensor) -> torch.Tensor:
    """The table with φ wrapped by one node before and two after, (n_layouts, n_u, n_θ, n_φ + 3, H, 2, J),
    contiguous: node iφ of `values` is row iφ + 1, so every stencil's 4 φ taps are consecutive rows."""
    return torch.cat([values[:, :, :, -1:], values, values[:, :, :, :2]], 3).contiguous()


def lookup3d_padded(
    padded: torch.Tensor, rho0_m: float, layout: torch.Tensor, v: torch.Tensor, big_r: torch.Tensor | None = None
) -> torch.Tensor:
    """`lookup3d` from `phi_padded`: the same 64 nodes and weights, the rows one fixed offset each from
    the stencil's first (no wrap in φ). Where a row is many channels (modulated: H × 2 × J) the gather
    is the cost, and `lookup3d`'s (L, 64) index arithmetic (int64, a remainder per tap) was most of
    the rest: here one int32 sum, the weights built with the listeners on the fast axis."""
    n_u, n_s, n_pp = padded.shape[1:4]
    v = v.to(padded.dtype)
    big_r = torch.sqrt((v * v).sum(-1)) if big_r is None else big_r.reshape(-1)  # (L,) |v|
    rho_h = torch.sqrt(v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1])
    n_phi = n_pp - 3
    f = torch.stack(  # (3, L): the fractional node of u, θ and φ (`_stencil3d`'s)
        [
            (rho0_m / big_r).clamp(0, 1) * (n_u - 1),
            torch.atan2(rho_h, v[:, 2].abs()) * ((n_s - 1) / (math.pi / 2)),
            torch.remainder(torch.atan2(v[:, 1], v[:, 0]), 2 * math.pi) * (n_phi / (2 * math.pi)),
        ]
    )
    lo, hi = _STENCIL_BOUNDS.get((n_u, n_s, n_phi, f.device)) or _stencil_bounds(n_u, n_s, n_phi, f.device)
    i0 = torch.minimum(torch.maximum(f.floor() - 1, lo), hi)  # (3, L): each stencil's first node
    wu, ws, wp = _lagrange4_rows(f - i0).unbind(0)  # (4, L) each: the products below run along the listeners
    idx = i0.int() if padded.shape[0] * n_u * n_s * n_pp < 2**31 else i0.long()  # (int32 sums are faster)
    taps, strides = _padded_taps(n_s, n_pp, idx.dtype, v.device)
    base = (idx * strides).sum(0) + (layout.to(idx.dtype) * (n_u * n_s * n_pp) + 1)  # (L,): the first node
    rows = base[:, None] + taps  # (L, 64)
    w = (wu[:, None, None] * ws[None, :, None] * wp[None, None, :]).reshape(64, -1).t()
    flat = padded.reshape(-1, padded[0, 0, 0, 0].numel())
    out = torch.nn.functional.embedding_bag(rows, flat, per_sample_weights=w.contiguous(), mode="sum")
    return out.reshape(-1, *padded.shape[4:])


def phi_stencils(values: torch.Tensor) -> torch.Tensor:
    """The table with each node's 4 φ-neighbours side by side, (n_layouts, n_u, n_θ, n_φ, 4, H, 2, J):
    row (…, iφ) holds nodes iφ … iφ + 3 (periodic), the φ taps of a stencil starting there."""
    return torch.stack([torch.roll(values, -k, dims=3) for k in range(4)], 4).contiguous()


def lookup3d_phi_stencils(stencils: torch.Tensor, rho0_m: float, layout: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """`lookup3d` from `phi_stencils`: 16 rows of 4 φ taps a listener instead of 64 single nodes.

    The same interpolant (the same nodes and weights, summed in another order). Where a row is a
    few channels (the unmodulated table: H × 2 × 1 = 8 floats), the cost of `lookup3d` is its
    (L, 64) index and weight arrays, not the gather: here they are (L, 16), and the φ weights
    are applied once to the gathered (L, 4, C) taps. The table is 4× larger (36 MB unmodulated);
    measured: `benchmarks/bench_forward.py --room3d` (benchmarks/RESULTS.md)."""
    n_u, n_s, n_phi = stencils.shape[1:4]
    iu, wu, i_s, ws, ip, wp = _stencil3d(n_u, n_s, n_phi, rho0_m, v.to(stencils.dtype))
    off = torch.arange(4, device=v.device)
    taps = ((off[:, None] * n_s + off[None, :]) * n_phi).reshape(16)  # (u, θ) offsets of the 16 rows
    base = ((layout * n_u + iu) * n_s + i_s) * n_phi + torch.remainder(ip, n_phi)  # (L,)
    rows = base[:, None] + taps  # (L, 16)
    w = (wu[:, :, None] * ws[:, None, :]).reshape(-1, 16)
    flat = stencils.reshape(-1, stencils[0, 0, 0, 0].numel())  # (rows, 4 C)
    g = torch.nn.functional.embedding_bag(rows, flat, per_sample_weights=w, mode="sum").view(len(v), 4, -1)
    out = torch.bmm(wp[:, None, :], g)  # (L, 1, C): the φ taps' weights
    return out.reshape(-1, *stencils.shape[5:])


def cache_key(st, n_terms: int, dtype: torch.dtype) -> str:
    """sha256 of everything a table depends on: sources, harmonics, medium, grid, orders, format."""
    h = hashlib.sha256()
    for t in (st.src_body - st.centre_body[:, None], st.amp, st.omega_h):
        h.update(t.detach().cpu().to(torch.complex128 if t.is_complex() else torch.float64).contiguous().numpy())
    meta = (st.scene.speed_of_sound_m_s, st.delta_scale_s, GRID_3D, RHO0_OVER_RING_3D, TEST_POINTS_3D)
    h.update(repr((meta, n_terms, str(dtype), TABLE_FORMAT_3D, torch.__version__.split("+")[0])).encode())
    return h.hexdigest()


def cached_table(st, n_terms: int) -> RadiationTable3D:
    """The table from the user cache (`sim.cache.cache_root()/radiation3d/<key>.pt`), built and
    stored there when missing (written to a temporary file and renamed: concurrent processes
    never read half a table)."""
    from rotorloc.sim.cache import cache_root

    path = cache_root() / "radiation3d" / f"{cache_key(st, n_terms, st.dtype)}.pt"
    device = st.src_body.device
    if path.exists():
        try:
            d = torch.load(path, map_location=device, weights_only=True)
            return RadiationTable3D(
                d["values"], d["layout_of_rotor"], float(d["rho0_m"]), n_terms, tuple(d["term_errors"])
            )
        except (OSError, RuntimeError, KeyError, EOFError, pickle.UnpicklingError):
            pass  # unreadable (a disk fault, an older torch): rebuilt and rewritten below
    table = RadiationTable3D.build(st, n_terms, st.dtype)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
    os.close(fd)
    state = {
        "values": table.values.cpu(),
        "layout_of_rotor": table.layout_of_rotor.cpu(),
        "rho0_m": table.rho0_m,
        "term_errors": list(table.term_errors),
    }
    torch.save(state, tmp)
    os.replace(tmp, path)
    return table


def table_for(st, n_terms: int, x_max: float = 0.0) -> RadiationTable3D | None:
    """The scene's 3-D table up to Taylor order `n_terms` if it serves bands up to x_max = 2π n_b δ_max/T_p
    to TABLE_TOL_3D, else None (the exact source sum). Unmodulated: one order; modulated: built with
    MODULATED_TERMS_3D orders at once and sliced (the band, and with it J, changes from window to window);
    past those orders, None. Cached per scene and on disk (`cached_table`)."""
    if n_terms > max(1, MODULATED_TERMS_3D):
        return None
    cache = st.__dict__.setdefault("_radiation_tables_3d", {})
    table = cache.get(n_terms)
    if table is None or (table.stencils is None and table.padded is None):
        table = _fill_tables(st, n_terms, cache)
    return table if table.error_at(x_max) <= TABLE_TOL_3D else None


@builds_cache
def _fill_tables(st, n_terms: int, cache: dict) -> RadiationTable3D:
    """`table_for`'s cache entry for `n_terms`, built (or read from disk) and given its gather layout."""
    if n_terms not in cache:
        built = 1 if n_terms == 1 else MODULATED_TERMS_3D
        if built not in cache:
            cache[built] = cached_table(st, built)
            if built == 1:  # 8-float rows: the gather's index arrays dominate, 4 φ taps a row quarter them
                cache[built].stencils = phi_stencils(cache[built].values)
        cache[n_terms] = cache[built] if n_terms == built else cache[built].sliced(n_terms)
    table = cache[n_terms]
    if table.stencils is None and table.padded is None:
        table.padded = phi_padded(table.values)
    return table


def _body_rotation(poses: torch.Tensor) -> torch.Tensor:
    """`sim.geometry.rotation3` of poses (B, 6); a level batch (roll = pitch = 0: the ML fit's) as the
    yaw's rotation alone, the same matrix in fewer operations (never differentiated: the table's path)."""
    from rotorloc.sim.geometry import rotation3

    if bool(poses[:, 4:].any()):
        return rotation3(poses)
    c, s = torch.cos(poses[:, 3]), torch.sin(poses[:, 3])
    zero, one = torch.zeros_like(c), torch.ones_like(c)
    return torch.stack([c, -s, zero, s, c, zero, zero, zero, one], -1).view(-1, 3, 3)


def table_moments_3d(st, poses: torch.Tensor, n_terms: int, x_max: float = 0.0) -> tuple[torch.Tensor, torch.Tensor]:
    """Image moments as real planes (B, R, P', M, H, 2, J) and rotor-centre distances (B, R, P', M)."""
    from rotorloc.sim.propagation import body_surely_inside, check_inside

    table = table_for(st, n_terms, x_max)
    if table is None:
        raise ValueError(f"the 3-D radiation table does not serve {n_terms} Taylor orders at x = {x_max:.3g}")
    rot, org = _body_rotation(poses), poses[:, :3]  # (B, 3, 3), (B, 3)
    rot_t = rot.transpose(1, 2)  # (row vectors: p @ Rᵀ = R p; small matrix products, not einsums)
    mic = st.mics_body @ rot_t + org[:, None]  # (B, M, 3)
    if not body_surely_inside(st, poses):  # the body inside the room (`sim.propagation.check_inside`, as `paths`)
        with torch.no_grad():
            centres = st.centre_body @ rot_t + org[:, None]  # (B, R, 3)
            check_inside(st, poses, centres.detach(), mic.detach())
    mat, off = st.img_matrix[1:], st.img_offset[1:]  # (P, 3, 3), (P, 3)
    mirrored = (mic[:, None] - off[None, :, None]) @ mat  # M_pᵀ (mic − o_p), (B, P, M, 3)
    body = (mirrored - org[:, None, None]) @ rot[:, None]  # Rᵀ (… − org), (B, P, M, 3)
    v = body[:, None] - st.centre_body[None, :, None, None]  # (B, R, P, M, 3)
    big_r = torch.sqrt((v * v).sum(-1))
    layout = table.layout_of_rotor[None, :, None, None].expand_as(big_r).reshape(-1)
    if table.stencils is not None:
        f = lookup3d_phi_stencils(table.stencils, table.rho0_m, layout, v.reshape(-1, 3))
    elif table.padded is not None:
        f = lookup3d_padded(table.padded, table.rho0_m, layout, v.reshape(-1, 3), big_r)
    else:
        f = lookup3d(table.values, table.rho0_m, layout, v.reshape(-1, 3))
    f = f.reshape(*big_r.shape, *table.values.shape[4:])
    f = exact_near(st, f, v, torch.nonzero(big_r < table.rho0_m), n_terms, real_arithmetic=True)
    gain = st.img_refl[1:][None, None, :, None, :]  # (1, 1, P, 1, H): Π√(1 − α(f_h))
    return carry(f, big_r, gain, st.omega_h, st.scene.speed_of_sound_m_s), big_r
