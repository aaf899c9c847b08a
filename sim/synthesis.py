"""Microphone signals of the drone in the room: the exact reference and the fast path.

The physics (paper §III, with the modulation at the emission time). Rotor r's sources
follow its shaft angle θ_r(t) = Ω t + φ_r(t); a path of length d carries the emission at
t − d/c, so

    p_m(t) = Σ_{r,p,s,h} g_{rpsm} α_sh cos(2h θ_r(t − d_{rpsm}/c) + ψ_sh),
    g = Π γ / (4π d).

Reference (`synthesize_reference`): that sum, sample by sample, chunked over sources.

Fast path (`synthesize`), exact up to stated tolerances. Write E_rh(t) = exp(i 2h θ_r(t)).
φ_r is T_p-periodic and so is exp(i 2h φ_r), with Fourier coefficients c_rhn (an FFT of its
samples on the period grid), and 2hΩ = 2π q_h / T_p with q_h = 2h·period_revs, so

    E_rh(t − τ) = Σ_n c_rhn exp(i 2π (q_h + n)(t − τ) / T_p).

Every pose's signal is thus a T_p-periodic sum of the bins q = q_h + n, with amplitudes
B_rhnm = Σ_{p,s} W_rpsmh exp(−i 2π n τ / T_p), W = g α e^{iψ} e^{−i 2hΩ τ}. With
τ = τ̄ + δ (τ̄ the delay from the rotor-centre image, |δ| ≤ ring radius / c),
exp(−i 2π n δ / T_p) = Σ_j (−i 2π n δ / T_p)^j / j!, so B needs only the moments
Σ_s W δ^j — J of them, J chosen so that the Taylor remainder is below `taylor_tol`.
The band |n| ≤ n_b is chosen so that the discarded energy of c is below `band_tol`.
The signal is then one inverse FFT of length N = samples per period.

The moments of the image paths come from each rotor's tabulated radiation pattern
(`sim.radiation_table`: 16 table reads per rotor, image and microphone instead of a sum over
its 256 sources; ≤ 4e-6 of the largest moment in float32, listeners inside 1.5 ring radii
summed exactly) wherever every image path is visible and the poses need no gradient; else
the sum over sources runs eagerly or compiled (`sim.fast_kernel`). The direct path rides on
the body and is computed once per scene.

On an accelerator every tensor is made on the inputs' device (`tests/test_device.py` runs the
fast path with the default device set elsewhere), and the host reads the device only where a
value decides a shape or refuses bad input, once per call: the finite checks of the poses and
phases, the band n_b (`band_limit`: the number of bins), which listeners are close enough to a
rotor for the exact sum (`table_moments`), and the Nyquist check of `render`.

3-D rooms (`sim.room`, `sim.room3d`): poses (B, 4) or (B, 6), (x, y, z) paths, a per-harmonic
reflection Π√(1 − α(f_h)) multiplied into the moments (`path_moments`); in a box the 25 images
of order 2 are all visible and the moments come from the 3-D tabulated radiation
(`sim.radiation_table3d`, unmodulated and modulated) where it serves the band — its measured
error per Taylor order, weighted by x^j/j! — else from the exact source sum.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
from rotorloc.sim.geometry import check_poses
from rotorloc.sim.propagation import paths
from rotorloc.sim.scene import Scene, SceneTensors

DEFAULT_BAND_TOL = 1e-9
DEFAULT_TAYLOR_TOL = 1e-9
TABULATED_3D = True  # 3-D boxes: the image moments from `sim.radiation_table3d`
MAX_BAND = 128  # cap on the modulation sidebands, in bins of 1/T_p (see modulation_coefficients)


def _as_tensors(scene: Scene | SceneTensors, dtype=torch.float32, device=None) -> SceneTensors:
    return scene if isinstance(scene, SceneTensors) else scene.tensors(dtype, device)


def check_phases(phases: torch.Tensor | None, st: SceneTensors, batch: int) -> torch.Tensor | None:
    """φ samples on the period grid: (R, N) or (B, R, N), radians, finite; in the scene's dtype and device.

    A plan's samples come in float64 (`PhasePlan.phase_samples`); a float32 scene takes them in
    float32, so that the modulation coefficients and the scene's moments share one complex dtype.
    """
    if phases is None:
        return None
    n_rot, n_grid = st.src_body.shape[0], st.scene.period_samples
    if phases.dim() not in (2, 3) or phases.shape[-2:] != (n_rot, n_grid):
        raise ValueError(
            f"rotor phases must have shape (R, N) or (B, R, N) = (…, {n_rot}, {n_grid}) "
            f"samples over one period; got {tuple(phases.shape)}"
        )
    if phases.dim() == 3 and phases.shape[0] not in (1, batch):
        raise ValueError(f"rotor phases batch {phases.shape[0]} does not match {batch} poses")
    if not torch.isfinite(phases).all():
        raise ValueError("rotor phases contain NaN or inf")
    return phases.to(device=st.src_body.device, dtype=st.dtype)


def band_limit(power: torch.Tensor, tol: float) -> int:
    """Smallest n_b such that the FFT bins |n| > n_b hold at most tol² of the energy.

    power (N,) per FFT bin (numpy order); N/2 − 1 when no band short of Nyquist does.
    """
    n_grid = power.shape[-1]
    freq = torch.fft.fftfreq(n_grid, 1.0 / n_grid, device=power.device).abs().long()
    by_freq = torch.zeros(n_grid // 2 + 1, dtype=power.dtype, device=power.device).index_add_(0, freq, power)
    tail = by_freq.flip(0).cumsum(0).flip(0)[1:]  # tail[k] = energy at |n| > k
    ok = torch.nonzero(tail <= tol**2 * power.sum())
    return min(int(ok[0]) if len(ok) else n_grid // 2 - 1, n_grid // 2 - 1)


def modulation_coefficients(
    phases: torch.Tensor, st: SceneTensors, band_tol: float = DEFAULT_BAND_TOL, max_band: int = MAX_BAND
):
    """c_rhn: Fourier coefficients of exp(i 2h φ_r) over one period, (…, R, H, 2n_b+1), and n.

    n_b is the smallest band holding all but `band_tol`² of the energy, capped at `max_band`
    bins (±375 Hz around each harmonic by default). Smooth plans never reach the cap (the
    strongest plan the hard limits allow needs ≈ 60); broadband phase noise on the period
    grid — the shaft-angle loop's noise at low phase SNR — does, and is thereby low-passed
    at the cap, which a real rotor's inertia does long before.
    """
    n_grid = phases.shape[-1]
    h2 = 2 * torch.as_tensor(st.scene.sources.harmonics, dtype=phases.dtype, device=phases.device)
    z = torch.exp(1j * h2[:, None] * phases[..., None, :].to(st.dtype))  # (…, R, H, N)
    c = torch.fft.fft(z, dim=-1) / n_grid
    power = (c.detach().abs() ** 2).reshape(-1, n_grid).sum(0)  # over everything but the bin
    nb = min(band_limit(power, max(band_tol, 10 * torch.finfo(st.dtype).eps)), max_band)
    n = torch.arange(-nb, nb + 1, device=phases.device)
    return c[..., n % n_grid], n


def spectrum(
    scene: Scene | SceneTensors,
    poses: torch.Tensor,
    phases: torch.Tensor | None = None,
    receivers: torch.Tensor | None = None,
    band_tol: float = DEFAULT_BAND_TOL,
    taylor_tol: float = DEFAULT_TAYLOR_TOL,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Complex amplitudes P (B, M, Q) of the signal's frequency bins q (Q,), in units of 1/T_p.

    p_m(t) = Re Σ_q P_mq exp(i 2π q t / T_p).
    """
    st = _as_tensors(scene)
    poses = check_poses(poses, st.dim).to(device=st.src_body.device, dtype=st.dtype)
    on_board = receivers is None
    coef, n, n_terms = None, None, 1
    if phases is not None:
        coef, n = modulation_coefficients(check_phases(phases, st, poses.shape[0]), st, band_tol)  # (…, R, H, Nb)
        coef = coef[None] if coef.dim() == 3 else coef
        # |δ| ≤ δ_max = (largest source radius) / c by the triangle inequality; moments of
        # δ/δ_max and Taylor terms of (−i 2π n δ_max / T_p) both stay O(1) in float32
        n_terms = taylor_order(st, n, max(taylor_tol, 10 * torch.finfo(st.dtype).eps))  # as the band
    has_images = st.img_matrix.shape[0] > 1
    fast = on_board and st.all_visible and has_images
    if fast and st.tabulated and not _differentiated(poses) and st.dim == 2:
        mom, centre_dist = table_moments(st, poses, n_terms)  # planes (B, R, P', M, H, 2, J)
    elif fast and st.tabulated and not _differentiated(poses) and TABULATED_3D and _table_3d(st, n_terms, n):
        from rotorloc.sim.radiation_table3d import table_moments_3d

        mom, centre_dist = table_moments_3d(st, poses, n_terms, band_x(st, n))
    else:
        if fast and st.compiled and st.dim == 2:
            mom, centre_dist = _kernel_moments(st, poses, n_terms)
        else:
            pa = paths(st, poses, receivers, include_direct=not on_board)  # (B, R, P', M, S)
            mom, centre_dist = path_moments(st, pa, n_terms), pa.centre_dist
        mom = as_planes(mom)
    batch = mom.shape[0]
    direct = on_board and st.include_direct  # the direct path rides on the body: cached per scene
    if phases is None:
        amp = mom[..., 0].sum(dim=(1, 2))  # (B, M, H, 2)
        if direct:
            amp = amp + as_planes(st.direct_moments(1))[..., 0].sum(dim=(1, 2))
        return torch.complex(amp[..., 0], amp[..., 1]), st.bin_h
    bamp = bin_amplitudes(st, mom, centre_dist, n, n_terms)  # (B, R, M, H, Nb)
    if direct:
        bamp = bamp + st.direct_bin_amplitudes(n, n_terms)
    amp = torch.einsum("brhn,brmhn->bmhn", coef.expand(batch, *coef.shape[1:]), bamp)
    bins = st.bin_h[:, None] + n[None, :]  # (H, Nb)
    return amp.reshape(batch, amp.shape[1], -1), bins.reshape(-1)


def _table_3d(st: SceneTensors, n_terms: int, n: torch.Tensor | None) -> bool:
    """Whether the 3-D tabulated radiation serves this order and band (`sim.radiation_table3d.table_for`:
    built on first use, or read from the user cache); else the exact source sum."""
    from rotorloc.sim.radiation_table3d import table_for

    return table_for(st, n_terms, band_x(st, n)) is not None


def band_x(st: SceneTensors, n: torch.Tensor | None) -> float:
    """x_max = 2π n_b δ_max/T_p: the largest argument of the Taylor terms of exp(−i 2π n δ/T_p); 0 unmodulated."""
    n_b = 0 if n is None else (n.shape[0] - 1) // 2  # n is the symmetric band −n_b … n_b: its size says n_b
    return 2 * math.pi * n_b * st.delta_scale_s / st.scene.period_s


def taylor_order(st: SceneTensors, n: torch.Tensor, tol: float) -> int:
    """Taylor terms J of exp(−i 2π n δ/T_p) over |δ| ≤ δ_max whose remainder x^J/J! ≤ tol, x = 2π n_b δ_max/T_p."""
    x_max = band_x(st, n)
    n_terms, term = 1, x_max
    while term > tol:  # term = x^J / J! by recurrence (J! overflows a float at J ≈ 170)
        n_terms += 1
        term *= x_max / n_terms
    return n_terms


def _differentiated(poses: torch.Tensor) -> bool:
    """Whether derivatives with respect to the poses are wanted — by autograd, forward-mode AD or a
    torch.func transform: they take the exact source sum (the table's interpolant is only C⁰)."""
    from torch._C._functorch import is_functorch_wrapped_tensor
    from torch.autograd.forward_ad import unpack_dual

    return poses.requires_grad or is_functorch_wrapped_tensor(poses) or unpack_dual(poses).tangent is not None


def as_planes(mom: torch.Tensor) -> torch.Tensor:
    """Complex moments (…, H, J) as real planes (…, H, 2, J): the layout `bin_amplitudes` takes."""
    return torch.stack([mom.real, mom.imag], -2)


def bin_amplitudes(
    st: SceneTensors, mom: torch.Tensor, centre_dist: torch.Tensor, n: torch.Tensor, n_terms: int
) -> torch.Tensor:
    """B_rmhn = Σ_p exp(−i 2π n τ̄/T_p) Σ_j (−i 2π n δ_max/T_p)^j / j! · m_rpmhj, (B, R, M, H, Nb).

    mom: the moments as real planes (B, R, P, M, H, 2, J); n: the symmetric band −n_b … n_b of
    `modulation_coefficients`. With x = 2π n δ_max/T_p the sum over j splits by parity into an
    even part E(x) = Σ_{j even} (−1)^{j/2} x^j/j! m_j, the same at ±n, and an odd part
    O(x) = −i Σ_{j odd} (−1)^{(j−1)/2} x^j/j! m_j, which flips sign; the centre phase's cosine is
    even in n and its sine odd. So every product is formed once for n ≥ 0 in real arithmetic,
    J multiply-adds per bin instead of the 4J of a complex product (complex temporaries of this
    size would dominate the cost), and the bins ±n are a sum and a difference.
    """
    n_b = (n.shape[0] - 1) // 2
    # the values are checked where that is free (a host tensor); on an accelerator the check
    # would copy n to the host on every call, and n comes from `modulation_coefficients` there
    symmetric = n.shape[0] == 2 * n_b + 1 and (
        n.device.type != "cpu" or torch.equal(n, torch.arange(-n_b, n_b + 1, device=n.device))
    )
    if not symmetric:
        raise ValueError(f"bin_amplitudes takes the symmetric band −n_b … n_b; got {n.tolist()}")
    k = torch.arange(n_b + 1, device=mom.device).to(st.dtype)  # n ≥ 0
    x = (2 * math.pi * st.delta_scale_s / st.scene.period_s) * k
    powers = [torch.ones_like(x)]
    for j in range(1, n_terms):
        powers.append(powers[-1] * x / j)  # x^j / j!
    sign = torch.tensor([1.0, 1.0, -1.0, -1.0], dtype=x.dtype, device=x.device)  # (−1)^⌊j/2⌋
    taylor = torch.stack(powers) * sign[torch.arange(n_terms, device=x.device) % 4, None]  # (J, n_b + 1)
    wavenumber = (-2 * math.pi / (st.scene.speed_of_sound_m_s * st.scene.period_s)) * k
    even, odd = taylor[0::2].contiguous(), taylor[1::2].contiguous()
    if st.compiled:
        from rotorloc.sim.fast_kernel import compiled

        cos, sin = compiled(centre_phases)(centre_dist, wavenumber)
        # blocks of poses whose (…, H, 2, n_b + 1) intermediates stay in cache: Inductor stores
        # them between its loops over orders and images (`benchmarks/bench_forward.py --stages`)
        step = max(1, EXPAND_BLOCK // (mom[0, ..., 0].numel() * len(k)))
        kernel = compiled(expand_bins)
        blocks = [slice(i, i + step) for i in range(0, len(mom), step)]
        parts = [kernel(mom[sl], cos[sl], sin[sl], even, odd, True) for sl in blocks]
        a, b, c, d = (torch.cat(x) for x in zip(*parts, strict=True)) if len(parts) > 1 else parts[0]
    else:
        a, b, c, d = expand_bins(mom, *centre_phases(centre_dist, wavenumber), even, odd)
    re = torch.cat([(a - b)[..., 1:].flip(-1), a + b], -1)
    im = torch.cat([(c - d)[..., 1:].flip(-1), c + d], -1)
    return torch.complex(re, im)


EXPAND_BLOCK = 2**19  # elements of one (…, H, 2, n_b + 1) intermediate of `expand_bins` per call


def centre_phases(centre_dist: torch.Tensor, wavenumber: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """cos and sin of the centre delay's phase −2πn τ̄/T_p, (B, R, P, M, n_b + 1)."""
    angle = centre_dist[..., None] * wavenumber
    return torch.cos(angle), torch.sin(angle)


def expand_bins(
    mom: torch.Tensor, cos: torch.Tensor, sin: torch.Tensor, even: torch.Tensor, odd: torch.Tensor, fused: bool = False
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """The sums of `bin_amplitudes` for n ≥ 0, each (B, R, M, H, n_b + 1): Re B(±n) = a ± b, Im B(±n) = c ± d.

    even/odd: the signed Taylor weights of the even and odd orders, (⌈J/2⌉ | ⌊J/2⌋, n_b + 1);
    cos/sin: `centre_phases`. `fused` (for torch.compile) writes the products over j as
    broadcast reductions, which Inductor turns into loops; eagerly that form would materialise
    J/2 times more, so there they are matrix products."""
    if fused:
        ev = (mom[..., 0::2, None] * even).sum(-2)  # (B, R, P, M, H, 2, n_b + 1): E_re, E_im
        od = (mom[..., 1::2, None] * odd).sum(-2)  # Σ_odd w Re m, Σ_odd w Im m
    else:
        ev, od = mom[..., 0::2] @ even, mom[..., 1::2] @ odd
    e_re, e_im = ev[..., 0, :], ev[..., 1, :]
    o_re, o_im = od[..., 1, :], -od[..., 0, :]  # O = −i Σ_odd w m
    cos, sin = cos[..., None, :], sin[..., None, :]  # (B, R, P, M, 1, n_b + 1)
    a = (e_re * cos - o_im * sin).sum(2)
    b = (o_re * cos - e_im * sin).sum(2)
    c = (e_im * cos + o_re * sin).sum(2)
    d = (e_re * sin + o_im * cos).sum(2)
    return a, b, c, d


def _check_body_inside(st: SceneTensors, poses: torch.Tensor) -> None:
    """`sim.propagation.check_inside` for the paths that do not go through `paths`."""
    from rotorloc.sim.propagation import check_inside, world_points

    with torch.no_grad():
        _, centres, mics = world_points(st, poses.detach())
        check_inside(st, poses, centres, mics)


def table_moments(st: SceneTensors, poses: torch.Tensor, n_terms: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Image moments as real planes (B, R, P', M, H, 2, J) and rotor-centre distances (B, R, P', M)
    from the rotors' tabulated radiation (`sim.radiation_table`); listeners inside the table's
    radius (a microphone and a rotor both near one wall) are summed exactly."""
    from rotorloc.sim.fast_kernel import compiled
    from rotorloc.sim.radiation_table import carry, exact_near, listeners, pattern_at

    table = st.radiation_table(n_terms)  # a source model too rough to tabulate raises here, saying so
    _check_body_inside(st, poses)
    geometry, moments = (compiled(listeners), compiled(carry)) if st.compiled else (listeners, carry)
    rho, phi, vx, vy = geometry(poses, st.mics_body, st.centre_body, st.img_matrix[1:], st.img_offset[1:])
    f = pattern_at(table.values, table.rho0_m, table.layout_of_rotor.to(poses.device), rho, phi)
    f = exact_near(st, f, torch.stack([vx, vy], -1), torch.nonzero(rho < table.rho0_m), n_terms)
    gain = st.img_gain[1:][None, None, :, None, None]  # (1, 1, P, 1, 1)
    return moments(f, rho, gain, st.omega_h, st.scene.speed_of_sound_m_s), rho


def _kernel_moments(st: SceneTensors, poses: torch.Tensor, n_terms: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Image moments through the compiled source-sum kernel (`sim.fast_kernel`), after the same checks."""
    from rotorloc.sim.fast_kernel import compiled, image_moments

    _check_body_inside(st, poses)
    re, im, centre_dist = compiled(image_moments)(
        poses,
        st.src_body,
        st.centre_body,
        st.mics_body,
        st.img_matrix[1:],
        st.img_offset[1:],
        st.img_gain[1:],
        st.omega_h,
        st.amp.real.T.contiguous(),
        st.amp.imag.T.contiguous(),
        st.scene.speed_of_sound_m_s,
        st.delta_scale_s,
        n_terms,
    )
    return torch.complex(re, im), centre_dist


def path_moments(st: SceneTensors, pa, n_terms: int) -> torch.Tensor:
    """`source_moments` of `sim.propagation.paths`' output (delays, ring offsets, per-harmonic reflection)."""
    c_speed = st.scene.speed_of_sound_m_s
    tau = pa.dist / c_speed
    rel_delta = None if n_terms == 1 else (tau - pa.centre_dist[..., None] / c_speed) / st.delta_scale_s
    return source_moments(st, tau, pa.gain, rel_delta, n_terms, pa.reflection)


def source_moments(
    st: SceneTensors,
    tau: torch.Tensor,
    gain: torch.Tensor,
    rel_delta: torch.Tensor | None,
    n_terms: int,
    reflection: torch.Tensor | None = None,
) -> torch.Tensor:
    """Σ_s g α_sh e^{iψ_sh} e^{−i ω_h τ_s} (δ_s/δ_max)^j, complex (B, R, P, M, H, J).

    reflection (P, H): a 3-D room's per-harmonic reflection of each image (`Paths.reflection`),
    multiplied in after the sum; None (2-D) when g already holds Π γ.

    Real arithmetic throughout (cos and sin of ω_h τ, one batched matmul against the
    powers of δ): complex promotion of the large (…, S) tensors would dominate the cost.
    """
    ang = tau[..., None, :] * st.omega_h[:, None]  # (B, R, P, M, H, S)
    gc, gs = gain[..., None, :] * torch.cos(ang), gain[..., None, :] * torch.sin(ang)
    ar, ai = st.amp.real.T, st.amp.imag.T  # (H, S)
    # (g cos − i g sin)(a_r + i a_i)
    y = torch.cat([gc * ar + gs * ai, gc * ai - gs * ar], -2)  # (B, R, P, M, 2H, S)
    if n_terms == 1:
        m = y.sum(-1, keepdim=True)
    else:
        powers = [torch.ones_like(rel_delta)]
        for _ in range(1, n_terms):
            powers.append(powers[-1] * rel_delta)
        m = y @ torch.stack(powers, -1)  # (B, R, P, M, 2H, J)
    n_h = st.amp.shape[1]
    if reflection is not None:
        m = m * torch.cat([reflection, reflection], -1)[:, None, :, None]  # (P, 1, 2H, 1)
    return torch.complex(m[..., :n_h, :], m[..., n_h:, :])


SMALL_RENDER_BINS = 16  # up to this many bins a direct cosine sum beats an FFT


def render(amp: torch.Tensor, bins: torch.Tensor, st: SceneTensors, n_samples: int, t0_s=0.0) -> torch.Tensor:
    """Model-rate samples p[k] = Re Σ_q P_q exp(i 2π q (t0 + k/f_s)/T_p), (B, M, n_samples).

    A real signal: a bin at −q is the conjugate at +q, folded onto q ≥ 0; then a direct cosine
    sum for a handful of bins, else one real inverse FFT of the period, tiled."""
    n_grid = st.scene.period_samples
    t0 = torch.as_tensor(t0_s, dtype=st.dtype, device=amp.device).reshape(-1, 1, 1)
    if bool((t0 != 0).any()):
        amp = amp * torch.exp(2j * math.pi * bins.to(st.dtype) * t0 / st.scene.period_s)
    if bool((bins < 0).any()):
        amp = torch.where(bins < 0, torch.conj_physical(amp), amp)  # a lazy conj view breaks forward-mode AD
        bins = bins.abs()
    if len(bins) <= SMALL_RENDER_BINS:
        ang = (2 * math.pi / n_grid) * (bins.to(st.dtype)[:, None] * torch.arange(n_samples, device=amp.device))
        ang = torch.remainder(ang, 2 * math.pi)  # q k reaches 10⁵ rad: reduce before float32 cos/sin
        # one real product writes the output once: [Re P | Im P] @ [cos; −sin]
        return torch.cat([amp.real, amp.imag], -1) @ torch.cat([torch.cos(ang), -torch.sin(ang)], 0)
    if int(bins.max()) >= n_grid // 2:
        raise ValueError(f"bin {int(bins.max())} is at or past the model rate's Nyquist bin {n_grid // 2}")
    half = torch.where(bins == 0, 1.0, 0.5).to(st.dtype)  # irfft doubles every bin but DC
    y = torch.zeros(*amp.shape[:-1], n_grid // 2 + 1, dtype=amp.dtype, device=amp.device)
    y = y.index_add(-1, bins, amp * half)
    per = torch.fft.irfft(y, n=n_grid, dim=-1) * n_grid  # (B, M, N)
    reps, rest = divmod(n_samples, n_grid)
    return torch.cat([per] * reps + [per[..., :rest]], -1) if reps else per[..., :n_samples]


def render_at(amp: torch.Tensor, bins: torch.Tensor, st: SceneTensors, t_s: torch.Tensor) -> torch.Tensor:
    """Samples at arbitrary times t_s (T,) seconds — exact band-limited synthesis at any rate."""
    basis = torch.exp(2j * math.pi * bins.to(st.dtype)[:, None] * t_s.to(st.dtype)[None, :] / st.scene.period_s)
    return (amp @ basis.to(amp.dtype)).real


def synthesize(
    scene: Scene | SceneTensors,
    poses: torch.Tensor,
    phases: torch.Tensor | None = None,
    n_samples: int | None = None,
    t0_s: float | torch.Tensor = 0.0,
    chunk: int = 64,
    band_tol: float = DEFAULT_BAND_TOL,
    taylor_tol: float = DEFAULT_TAYLOR_TOL,
) -> torch.Tensor:
    """Fast path: microphone signals (B, M, n_samples) at the model rate for poses (B, 3)
    (3-D rooms: (B, 4) x, y, z, yaw or (B, 6) with roll, pitch; `sim.geometry`).

    phases: rotor phase φ samples on the period grid, (R, N) or (B, R, N); None = nominal.
    Differentiable with respect to `phases` and `poses`. Chunked over poses.
    """
    from rotorloc.sim.constants import WINDOW_SAMPLES

    st = _as_tensors(scene)
    n_samples = WINDOW_SAMPLES if n_samples is None else n_samples
    poses = torch.as_tensor(poses, dtype=st.dtype, device=st.src_body.device)
    poses = poses[None] if poses.dim() == 1 else poses
    t0 = torch.as_tensor(t0_s, dtype=st.dtype, device=st.src_body.device).reshape(-1)
    out = []
    for i in range(0, poses.shape[0], chunk):
        ph = phases
        if phases is not None and phases.dim() == 3 and phases.shape[0] > 1:
            ph = phases[i : i + chunk]
        amp, bins = spectrum(st, poses[i : i + chunk], ph, band_tol=band_tol, taylor_tol=taylor_tol)
        t0_chunk = t0 if t0.numel() == 1 else t0[i : i + chunk]
        out.append(render(amp, bins, st, n_samples, t0_chunk))
    return torch.cat(out)


def trig_phase_fn(phases: torch.Tensor, period_s: float, tol: float = 1e-13) -> Callable[[torch.Tensor], torch.Tensor]:
    """φ_r(t) at arbitrary times by trigonometric interpolation of its period samples (R, N).

    Exact for band-limited φ (every plan in the cosine basis). The returned function maps
    t of shape (R, …) to φ of the same shape.
    """
    n_grid = phases.shape[-1]
    coef = torch.fft.fft(phases.to(torch.float64), dim=-1) / n_grid  # (R, N)
    nb = band_limit((coef.abs() ** 2).sum(0), tol)
    n = torch.arange(-nb, nb + 1)
    cn = coef[:, n % n_grid]  # (R, Nb)

    def phi(t: torch.Tensor) -> torch.Tensor:
        ang = 2 * math.pi * t.to(torch.float64)[..., None] * n.to(torch.float64) / period_s
        shape = (cn.shape[0],) + (1,) * (t.dim() - 1) + (cn.shape[1],)
        return (cn.reshape(shape) * torch.exp(1j * ang)).sum(-1).real.to(phases.dtype)

    return phi


def reference_inputs(
    st: SceneTensors, phases: torch.Tensor | None, batch: int, dtype: torch.dtype
) -> tuple[Callable[[torch.Tensor], torch.Tensor] | None, torch.Tensor, torch.Tensor, torch.Tensor]:
    """What the sample-by-sample references share: φ(t) of one modulation (R, N) (None: unmodulated)
    and the source model's harmonics (H,), amplitudes α and phases ψ (S, H)."""
    scene = st.scene
    phi_fn = None
    if phases is not None:
        phases = check_phases(phases, st, batch)
        if phases.dim() == 3:
            raise ValueError("the reference takes one modulation (R, N) for the whole batch")
        phi_fn = trig_phase_fn(phases, scene.period_s)
    harm = torch.as_tensor(scene.sources.harmonics, dtype=dtype)
    alpha = torch.as_tensor(scene.sources.amplitude, dtype=dtype)
    psi = torch.as_tensor(scene.sources.phase_rad, dtype=dtype)
    return phi_fn, harm, alpha, psi


def synthesize_reference(
    scene: Scene,
    poses: torch.Tensor,
    phases: torch.Tensor | None = None,
    n_samples: int | None = None,
    t0_s: float = 0.0,
    chunk_sources: int = 16,
    dtype: torch.dtype = torch.float64,
) -> torch.Tensor:
    """Exact reference: the direct sum over rotors, images, sources, harmonics and samples.

    Each source's emission is evaluated at its own retarded time t − d/c, with the rotor
    phase φ_r there (trigonometric interpolation of the period samples). (B, M, n_samples).
    """
    from rotorloc.sim.constants import WINDOW_SAMPLES

    st = scene.tensors(dtype, exact_images=True)
    n_samples = WINDOW_SAMPLES if n_samples is None else n_samples
    pa = paths(st, torch.as_tensor(poses, dtype=dtype))
    batch, n_rot, n_img, n_mic, n_src = pa.dist.shape
    t = t0_s + torch.arange(n_samples, dtype=dtype) / scene.model_rate_hz
    omega = scene.drone.shaft_rate_rad_s
    phi_fn, harm, alpha, psi = reference_inputs(st, phases, batch, dtype)
    out = torch.zeros(batch, n_mic, n_samples, dtype=dtype)
    for s0 in range(0, n_src, chunk_sources):
        sl = slice(s0, s0 + chunk_sources)
        te = t - pa.dist[..., sl, None] / scene.speed_of_sound_m_s  # (B, R, P, M, Sc, T)
        theta = omega * te
        if phi_fn is not None:
            theta = theta + phi_fn(te.movedim(1, 0)).movedim(0, 1)
        g = pa.gain[..., sl, None]
        for k, h in enumerate(harm):
            a = alpha[sl, k][:, None]
            ps = psi[sl, k][:, None]
            gk = g if pa.reflection is None else g * pa.reflection[:, k, None, None, None]  # (P, 1, 1, 1)
            out += (gk * a * torch.cos(2 * h * theta + ps)).sum(dim=(1, 2, 4))
    return out
