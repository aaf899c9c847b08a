"""The room's noise as the likelihood must see it: tones off the bin grid, coloured noise.

One period of N samples gives rfft bins u = 0 … N/2; the drone's sound is N-periodic, so it
lies exactly on bins — the support U (`SpectralModel.support`) — and every other bin carries
only the room's noise. Two things break the white, one-level noise the ML cost assumes:

**A tone between bins** (a fan's blade pass, mains hum at 60 Hz: ν = f N / f_s not an integer)
leaks into every bin, |K(ν − u)| ≈ N |sin πν| / (π |ν − u|): a −20 dB tone still outweighs the
sensor noise (30 dB SNR) 30 bins away, so excising bins cannot remove it. It is a sinusoid,
x_m(t) = c_m e^{i2πνt/N} + c.c., whose rfft is

    T_mu = c_m K(ν − u) + c̄_m K(−ν − u),   K(d) = Σ_{t<N} e^{i2πdt/N} = e^{iπd(N−1)/N} sin(πd) / sin(πd/N),

so `find_tones` fits it to the residual R = X − S(θ̂₁) of a first fit θ̂₁ (X itself off the
support): ν by a search around the strongest bin (a peak `tone_ratio` × above the local level),
c_m by linear least squares per microphone, and subtracts it from X over all bins; the bins
nearest ν are excised (β = 0: they carry what the fit of c took from the rotor's residual,
and their 2M degrees of freedom pay for its 2M amplitudes). Up to `max_tones` per window, each
only where its leakage beyond those bins exceeds `tone_ratio` × the noise floor: a peak on the
grid (a tone at a harmonic, or the model's own error at a strong bin) is one bin's excess, left
to `robust_bins`' excision and its `min_kept_fraction`.

**Coloured broadband noise** (a fan's low-pass spectrum) makes the support's noise differ from
the σ̂² read above it. `noise_profile` estimates the PSD from the bins that carry no rotor
signal only — never from the residual on the support, which a wrong model would fill (a room of
γ 0.95 then passes its χ² test: `robust_bins`' `coloured_noise`) — as a line in log PSD against
frequency fitted by maximum likelihood to the `profile_bins` bins above the support (their
mic-averaged power is PSD × Gamma(M, 1/M); bins `outlier_ratio` × above the line, a tone's
leftovers, are left out): for bench_reality's fan noise (first order, 300 Hz corner) 3–8 % low
with a scatter of 6 % per window (`tests/test_room_noise.py`), where a first-order corner at
80 Hz is 4× low (its curvature lies on the support: the χ² test then refuses). The line is
extrapolated over the support: κ_u = PSD(u)/σ̂², at least 1 (σ̂² is floored for the model's
own rounding, `MLConfig.noise_floor_rel`; a rising PSD is taken for white: conservative) and at
most `max_extrapolation` × the line's highest value on the profile. Where the
slope is not significant (|t| < `slope_t`: white noise) κ = 1, the likelihood of `ml_estimator`
unchanged. The cost is weighted by β_u = 1/κ_u (generalised least squares), so σ̂² A_β⁻¹ and the
χ² test keep their meaning.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch

NEWTON_TOL = 1e-9  # `_gamma_fit` stops when Newton's step on (a, b) is below this (float64; it converges quadratically)


@dataclass(frozen=True)
class RoomNoiseConfig:
    max_tones: int = 2  # tones fitted and removed per window
    tone_ratio: float = 30.0  # a bin's residual power, mean over mics, this × its local median: a tone
    # (Gamma(8, 1/8) exceeds 30 × its median with P < 1e-30; a −30 dB tone between bins: ≈ 10⁴)
    local_bins: int = 16  # the local median over bins u − k … u + k
    search_bins: float = 0.6  # ν searched within this of the peak bin …
    search_points: int = 25  # … on this many points, then refined by a parabola
    fit_bins: int = 40  # c_m fitted on the bins within this of the peak (leakage beyond is below the noise)
    coloured: bool = True  # κ_u from the off-support PSD (off: κ = 1, the white likelihood)
    profile_bins: int = 192  # the PSD from this many off-support bins above the support (as σ̂²)
    min_profile_bins: int = 48  # fewer: κ = 1
    outlier_ratio: float = 8.0  # a bin this × above the line is left out (Gamma(8, 1/8): P ≈ 1e-20)
    outlier_rounds: int = 2
    max_extrapolation: float = 4.0  # the PSD on the support at most this × the line's highest on the profile
    slope_t: float = 4.0  # the line's slope used only where |slope / its standard error| exceeds this


def dirichlet(d: torch.Tensor, n: int) -> torch.Tensor:
    """K(d) = Σ_{t<n} e^{i2πdt/n} (complex128), d (…) real (bins)."""
    d = d.to(torch.float64)
    s = torch.sin(math.pi * d / n)
    near = s.abs() < 1e-12
    limit = float(n) * torch.cos(math.pi * d) / torch.cos(math.pi * d / n)  # d a multiple of n
    ratio = torch.where(near, limit, torch.sin(math.pi * d) / torch.where(near, 1.0, s))
    return ratio * torch.exp(1j * math.pi * d * (n - 1) / n)


def tone_spectrum(nu: torch.Tensor, c: torch.Tensor, n: int, n_bins: int) -> torch.Tensor:
    """T (B, M, F) over rfft bins 0 … F−1 of tones ν (B,) bins with amplitudes c (B, M) (module docstring)."""
    u = torch.arange(n_bins, dtype=torch.float64, device=nu.device)
    a, b = dirichlet(nu[:, None] - u, n), dirichlet(-nu[:, None] - u, n)  # (B, F)
    return c[..., None] * a[:, None] + c.conj()[..., None] * b[:, None]


def _amplitudes(r: torch.Tensor, nu: torch.Tensor, u: torch.Tensor, n: int) -> tuple[torch.Tensor, torch.Tensor]:
    """c (B, K, M) least squares of R (B, M, L) at bins u (B, L) for candidates ν (B, K); its residual (B, K)."""
    a = dirichlet(nu[..., None] - u[:, None], n)  # (B, K, L)
    b = dirichlet(-nu[..., None] - u[:, None], n)
    # R = p (a + b) + q i(a − b), p, q real: the 2 × 2 real normal equations per microphone
    cols = torch.stack([a + b, 1j * (a - b)], -1)  # (B, K, L, 2)
    g = torch.einsum("bkli,bklj->bkij", cols.conj(), cols).real  # (B, K, 2, 2)
    rhs = torch.einsum("bkli,bml->bkmi", cols.conj(), r).real  # (B, K, M, 2)
    pq = torch.linalg.solve(g[:, :, None], rhs[..., None])[..., 0]  # (B, K, M, 2)
    fit = torch.einsum("bkli,bkmi->bkml", cols, pq.to(cols.dtype))
    return torch.complex(pq[..., 0], pq[..., 1]), (r[:, None] - fit).abs().pow(2).sum((-2, -1))


def local_level(p: torch.Tensor, k: int) -> torch.Tensor:
    """The median of p (B, F) over bins u − k … u + k (B, F)."""
    win = torch.nn.functional.pad(p, (k, k), value=math.nan).unfold(-1, 2 * k + 1, 1)
    return win.nanmedian(-1).values


def find_tones(
    r: torch.Tensor, n: int, noise_var: torch.Tensor, cfg: RoomNoiseConfig
) -> tuple[torch.Tensor, torch.Tensor]:
    """The tones in a residual spectrum R (B, M, F) over rfft bins 0 … F−1: (their spectrum (B, M, F),
    the bins nearest them (B, F) bool); `max_tones` at most, each a peak `tone_ratio` × its local
    level and × the noise floor N σ̂² (B,) (a noiseless window's rounding is no tone)."""
    b, _, f = r.shape
    r = r.to(torch.complex128)
    total = torch.zeros_like(r)
    nearest = torch.zeros(b, f, dtype=torch.bool, device=r.device)
    offsets = torch.linspace(-cfg.search_bins, cfg.search_bins, cfg.search_points, dtype=torch.float64, device=r.device)
    rows = torch.arange(b, device=r.device)
    for _ in range(cfg.max_tones):
        p = r.abs().pow(2).mean(1)
        p[:, 0] = p[:, -1] = 0.0  # the real bins: no tone there
        floor = n * noise_var.double()[:, None]
        ratio = p / torch.maximum(local_level(p, cfg.local_bins), floor)
        peak_ratio, peak = ratio.max(-1)
        found = peak_ratio > cfg.tone_ratio
        if not found.any():
            break
        lo = (peak - cfg.fit_bins).clamp(1, f - 2 * cfg.fit_bins - 2)
        u = lo[:, None] + torch.arange(2 * cfg.fit_bins + 1, device=r.device)  # (B, L)
        seg = torch.gather(r, -1, u[:, None].expand(-1, r.shape[1], -1))
        nu = peak[:, None].double() + offsets  # (B, K)
        _, cost = _amplitudes(seg, nu, u.double(), n)
        j = cost.argmin(-1).clamp(1, len(offsets) - 2)  # a parabola through the best and its neighbours
        c0, c1, c2 = (cost[rows, j + i] for i in (-1, 0, 1))
        step = float(offsets[1] - offsets[0])
        shift = 0.5 * (c0 - c2) / (c0 - 2 * c1 + c2).clamp_min(torch.finfo(torch.float64).tiny)
        best = nu[rows, j] + step * shift.clamp(-1, 1)
        amp, _ = _amplitudes(seg, best[:, None], u.double(), n)
        tone = tone_spectrum(best, amp[:, 0], n, f)
        mark = torch.zeros_like(nearest)
        for v in (torch.floor(best), torch.ceil(best)):
            near = (best - v).abs() < 0.75  # the nearest bin, both where ν is near half-way
            mark[rows, v.long().clamp(0, f - 1)] |= near
        # a sinusoid's leakage beyond its nearest bins: none on the grid, where a peak is one bin's
        # excess (a tone on a harmonic, or the model's error there: `robust_bins`' excision judges it)
        leak = (tone.abs().pow(2).mean(1) * ~mark).sum(-1) / floor[:, 0]
        found &= leak > cfg.tone_ratio
        if not found.any():
            break
        tone = tone * found[:, None, None]
        r, total = r - tone, total + tone
        nearest |= mark & found[:, None]
    return total, nearest


def _gamma_fit(
    p: torch.Tensor, x: torch.Tensor, keep: torch.Tensor, m: int, steps: int = 8
) -> tuple[torch.Tensor, torch.Tensor]:
    """(a, b) (B, 2) of log PSD = a + b x, fitted by maximum likelihood to p (B, L) ~ PSD Gamma(m, 1/m)
    at the bins `keep` (B, L), and the slope's standard error (B,) (Newton's method on the Gamma likelihood)."""
    design = torch.stack([torch.ones_like(x), x], -1)  # (L, 2)
    kf = keep.double()
    a0 = torch.log((p * kf).sum(-1) / kf.sum(-1))
    theta = torch.stack([a0, torch.zeros_like(a0)], -1)  # flat start: the mean
    for _ in range(steps):
        ratio = p * torch.exp(-(design @ theta[..., None])[..., 0]) * kf  # p/μ at the kept bins
        g = m * ((kf - ratio)[..., None] * design).sum(-2)
        h = m * ((design.T * ratio[:, None, :]) @ design)  # Σ_l ratio_l d_l d_lᵀ
        step = torch.linalg.solve(h, g[..., None])[..., 0]
        theta = theta - step
        if float(step.abs().max()) < NEWTON_TOL:  # (quadratic convergence: the next step ≈ its square)
            break
    fisher = m * ((design.T * kf[:, None, :]) @ design)
    return theta, torch.linalg.inv(fisher)[:, 1, 1].sqrt()


def noise_profile(
    x: torch.Tensor, support: torch.Tensor, noise_var: torch.Tensor, cfg: RoomNoiseConfig
) -> torch.Tensor:
    """κ (B, U): the noise on the support's bins over σ̂² (B,), from the off-support bins of the
    full rfft X (B, M, F) (module docstring); 1 where the PSD is flat within its scatter."""
    b, m, f = x.shape
    n = 2 * (f - 1)
    off = torch.ones(f, dtype=torch.bool, device=x.device)
    off[support] = False
    off[0] = off[-1] = False
    idx = torch.nonzero(off)[:, 0]
    idx = idx[idx > support.max()][: cfg.profile_bins]
    ones = torch.ones(b, len(support), dtype=noise_var.dtype, device=x.device)
    if len(idx) < cfg.min_profile_bins:
        return ones
    power = (x[..., idx].abs() ** 2).mean(-2).double() / n  # (B, L): per-sample variance units
    scale = float(idx.max() - idx.min())
    xs = (idx.double() - float(idx.min())) / scale  # 0 … 1 over the profile's bins
    power = power.clamp_min(torch.finfo(power.dtype).tiny)  # a silent bin (noiseless window) has a log
    keep = torch.ones_like(power, dtype=torch.bool)
    enough = torch.ones(b, dtype=torch.bool, device=x.device)
    for _ in range(cfg.outlier_rounds):  # a tone's leftovers: bins far above the line, out
        theta, se = _gamma_fit(power, xs, keep, m)
        mu = torch.exp(theta[:, :1] + theta[:, 1:] * xs)
        keep = power < cfg.outlier_ratio * mu
        # too few bins left to fit a line (a window with no noise to speak of): no profile for it
        enough &= keep.sum(-1) >= cfg.min_profile_bins
        keep = torch.where(enough[:, None], keep, torch.ones_like(keep))
    theta, se = _gamma_fit(power, xs, keep, m)
    significant = enough & ((theta[:, 1] / se).abs() > cfg.slope_t)
    log_psd = theta[:, :1] + theta[:, 1:] * ((support.double() - float(idx.min())) / scale)  # (B, U)
    edge = theta[:, :1] + theta[:, 1:].clamp_min(0)  # the line's highest point on the profile
    log_psd = torch.minimum(log_psd, edge + math.log(cfg.max_extrapolation))
    kappa = (log_psd.exp() / noise_var.double()[:, None]).clamp_min(1.0)  # never below σ̂² (and its floor)
    return torch.where(significant[:, None], kappa, ones.double()).to(noise_var.dtype)


def cleaned(
    x_full: torch.Tensor,
    model: torch.Tensor | None,
    support: torch.Tensor,
    noise_var: torch.Tensor,
    cfg: RoomNoiseConfig,
    reread: Callable[[torch.Tensor], torch.Tensor] | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """What the likelihood sees of the room: (X − T on the support (B, M, U), β₀ = 1/κ_u with the
    tones' nearest bins 0 (B, U), whether a tone was found (B,), σ̂² (B,)), from the full rfft X
    (B, M, F), the model's spectrum S (B, M, U) on the support bins u (U,) and σ̂² (B,). The tones
    T are fitted to the residual X − S (S is 0 off the support); κ from X − T (`noise_profile`).
    S None: no model good enough to tell a tone from its own error yet — κ only, no tones. With
    `reread` (X − T full → σ̂² (B,)), a window with a tone has its σ̂² read again without it: the
    tone's leakage into the bins σ̂² is read from raised it (a −20 dB tone between bins: χ²/dof
    5 σ below 1, the covariance too large), and κ is taken against that. The localizer's
    (`robust_bins`) and the calibration's (`calibration`) one path."""
    b, _, f = x_full.shape
    if model is None:
        tones = torch.zeros_like(x_full, dtype=torch.complex128)
        nearest = torch.zeros(b, f, dtype=torch.bool, device=x_full.device)
    else:
        resid = x_full.to(torch.complex128).clone()
        resid[..., support] -= model.to(resid.dtype)
        tones, nearest = find_tones(resid, 2 * (f - 1), noise_var, cfg)
    clean = x_full - tones
    toned = nearest.any(-1)
    if reread is not None and bool(toned.any()):
        noise_var = torch.where(toned, torch.minimum(reread(clean).to(noise_var.dtype), noise_var), noise_var)
    if cfg.coloured:
        kappa = noise_profile(clean, support, noise_var, cfg).double()
    else:
        kappa = torch.ones_like(clean[:, 0, support].real, dtype=torch.float64)
    prior = torch.where(nearest[:, support], 0.0, 1.0 / kappa)
    return clean[..., support], prior.to(noise_var.dtype), toned, noise_var
