"""Streaming microphone audio at absolute time for a slowly moving pose.

A block [t0, t0 + n/rate) is rendered from the bin amplitudes at the pose of its start
and of its end, cross-faded linearly over the block: p(t) = Re Σ_q [(1 − u) P_q(pose₀) +
u P_q(pose₁)] e^{i 2π q t / T_p}, u = (t − t0)·rate / n. Consecutive blocks share the pose
at their boundary, so the stream is continuous; the error against the exact moving-source
field is second order in the pose change over one block (keep blocks short against the
motion). Any rate works — sinusoids are band-limited by construction, so 44.1/48 kHz
audio needs no resampling filter. The rotor phases are T_p-periodic in absolute time
(t = 0 starts a period), as the flight controller runs them.
"""

from __future__ import annotations

import torch
from rotorloc.sim.scene import Scene
from rotorloc.sim.synthesis import render_at, spectrum


class MicrophoneStream:
    def __init__(self, scene: Scene, rate_hz: float | None = None, dtype: torch.dtype = torch.float64):
        self.scene = scene
        self.st = scene.tensors(dtype)
        self.rate_hz = scene.model_rate_hz if rate_hz is None else float(rate_hz)
        if not self.rate_hz > 0:
            raise ValueError(f"rate_hz = {rate_hz}: must be positive")
        self.phases: torch.Tensor | None = None
        self._cache: tuple[tuple[float, ...], torch.Tensor, torch.Tensor] | None = None

    def set_phases(self, phases: torch.Tensor | None) -> None:
        """Rotor phase samples over one period (R, N), or None for nominal."""
        self.phases = None if phases is None else phases.to(self.st.dtype)
        self._cache = None

    def _spectrum(self, pose) -> tuple[torch.Tensor, torch.Tensor]:
        key = tuple(float(v) for v in pose)
        if self._cache is not None and self._cache[0] == key:
            return self._cache[1], self._cache[2]
        amp, bins = spectrum(self.st, torch.tensor([key], dtype=self.st.dtype), self.phases)
        self._cache = (key, amp[0], bins)
        return amp[0], bins

    def render(self, t0_s: float, n: int, pose_start, pose_end=None) -> torch.Tensor:
        """(M, n) samples at t0 + k / rate for k < n."""
        if n <= 0:
            raise ValueError(f"block length {n} must be positive")
        pose_end = pose_start if pose_end is None else pose_end
        a0, bins = self._spectrum(pose_start)
        a1, _ = self._spectrum(pose_end)
        k = torch.arange(n, dtype=self.st.dtype)
        t = t0_s + k / self.rate_hz
        p0 = render_at(a0, bins, self.st, t)
        if tuple(pose_start) == tuple(pose_end):
            return p0
        p1 = render_at(a1, bins, self.st, t)
        u = k / n
        return (1 - u) * p0 + u * p1
