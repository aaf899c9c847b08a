"""Why the robustness figure of the shipped model (`models/data/neural_small_posthoc`, the
model `rotorloc train-report` sweeps) showed ≈ 2 m at every finite phase SNR.

    .venv/bin/python reports/neural/phase_snr_probe.py

48 random windows (not the report's test split), the shipped model (noiseless-trained),
no sensor noise. Prints: the learned plan's power with and without its rotors' constants (the old
phase-SNR definition measured the noise against mean(φ²), constants included); the RMS error at
phase SNRs under the current definition (modulation about each rotor's mean,
`sim.phase_loop.realize_phase`) and under the old one (emulated by lowering the SNR by that ratio);
the largest standardized phase-branch feature (the standardizer's floor caps it at 2/0.01); and
which input the noise breaks: the noisy sound with the noiseless phases shown to the network,
and the noiseless sound with the noisy phases shown.
"""

from __future__ import annotations

import math

import torch
from rotorloc.models.neural.data import simulate_offset_windows
from rotorloc.models.neural.estimator import NeuralEstimator
from rotorloc.models.neural.report import test_offsets
from rotorloc.models.neural.shipped import SHIPPED_DIR
from rotorloc.sim.scene import Scene

N_WINDOWS = 48
SNRS_DB = (math.inf, 35.0, 25.0, 15.0, 5.0)


def main() -> None:
    est = NeuralEstimator.load(SHIPPED_DIR)
    scene = Scene()
    st = scene.tensors(torch.float32)
    gen = torch.Generator().manual_seed(1)
    pos = 0.95 + 3.1 * torch.rand(N_WINDOWS, 2, generator=gen)
    az = 2 * math.pi * torch.rand(N_WINDOWS, generator=gen)
    cmd = est.commanded_phases(scene.period_samples).double()
    offsets = test_offsets(N_WINDOWS, cmd.shape[0], est.offset_spread_rad)
    total, about_mean = cmd.pow(2).mean(), (cmd - cmd.mean(-1, keepdim=True)).pow(2).mean()
    shift_db = 10 * math.log10(float(total / about_mean))
    print(f"plan: rms {float(total.sqrt()):.3f} rad, about each rotor's mean {float(about_mean.sqrt()):.3f} rad")
    print(f"old definition: {shift_db:.1f} dB more noise than the modulation's SNR")
    seen: dict[str, torch.Tensor] = {}
    est.localizer.phase_branch.standardize.register_forward_hook(lambda m, i, o: seen.__setitem__("x", o))

    def rms(sig: torch.Tensor, ph: torch.Tensor) -> float:
        est_m = est.estimate(sig, ph, az).position_m
        return float(((est_m - pos) ** 2).sum(1).mean().sqrt())

    clean_sig, clean_ph = simulate_offset_windows(st, pos, az, cmd, offsets, math.inf, math.inf)
    print(
        "| phase SNR (dB) | RMS (m), modulation SNR | RMS (m), old definition | max standardized phase feature "
        "| RMS (m), noisy sound, noiseless phases shown | RMS (m), noiseless sound, noisy phases shown |"
    )
    print("|---|---|---|---|---|---|")
    for snr in SNRS_DB:
        noise = torch.Generator().manual_seed(2)
        sig, ph = simulate_offset_windows(st, pos, az, cmd, offsets, math.inf, snr, noise)
        now = rms(sig, ph)
        feature = float(seen["x"].abs().max())
        # which input the noise breaks: the sound it shapes, or the phases the network is shown
        sound_only, phases_only = rms(sig, clean_ph), rms(clean_sig, ph)
        noise = torch.Generator().manual_seed(2)
        old = rms(*simulate_offset_windows(st, pos, az, cmd, offsets, math.inf, snr - shift_db, noise))
        print(f"| {snr:g} | {now:.2f} | {old:.2f} | {feature:.0f} | {sound_only:.2f} | {phases_only:.2f} |")


if __name__ == "__main__":
    main()
