"""The ML cost of a batch of windows as a least-squares problem (`lm_solver.LeastSquaresProblem`).

`MaximumLikelihoodLocalizer._refine` hands one to `lm_solver.levenberg_marquardt`; the forward
model is the localizer's (`SpectralModel.rfft_model`), the windows its `PreparedWindows`.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import torch
from rotorloc.models.physics.lm_solver import Parts
from rotorloc.models.physics.spectral_model import Modulation

if TYPE_CHECKING:
    from rotorloc.models.physics.ml_estimator import MaximumLikelihoodLocalizer, PreparedWindows, SeparableImages


class SpectralProblem:
    """The ML cost of a batch of windows as `lm_solver.LeastSquaresProblem` over θ = (x, y), or (x, y, z).

    In a first-order rectangle S = D + A(x) + B(y) (`SpectralModel.separable_images`, given as
    `sep`): ∂S/∂x needs only the x-wall images at x + h, ∂S/∂y the y-wall images at y + h —
    one pose for the Jacobian instead of two; the parts (A, B) at the current point are kept.
    In a 3-D room S = D + T + V(θ): the images that are translations (reflected across two
    parallel surfaces: 6 of the shoebox's 24 at order 2) ride with the body like the direct
    path D, so D + T depends on the yaw alone and is summed once per window
    (`MLConfig.translation_images_once`, `with_fixed`: once a window, shared by its refits); the
    fit evaluates the moving images V only, the LM's first point and its forward differences in
    one call (`evaluate_with_jacobian`).
    """

    def __init__(self, loc: MaximumLikelihoodLocalizer, w: PreparedWindows, sep: SeparableImages | None) -> None:
        self.loc, self.w, self.sep = loc, w, sep
        self.poses = 0.0  # forward-model poses evaluated, summed over windows
        self.secant = loc.dim == 3 and loc.cfg.secant_max_step_m > 0  # `lm_solver.SecantProblem`
        # its k: the support's top frequency's wavenumber (the paths' phases e^{−i2πfd/c})
        top_hz = float(w.support.bins.max()) / loc.scene.period_s
        self.curvature_per_m = 2 * math.pi * top_hz / loc.scene.speed_of_sound_m_s
        if sep is not None:
            n_img = len(loc.model.st.image_maps) - 1
            self.frac = (len(sep[0]) / n_img, len(sep[1]) / n_img)
            origin = torch.zeros(w.spectrum.shape[0], 1, 2, dtype=loc.dtype, device=w.spectrum.device)
            pose = torch.cat([origin, w.azimuth_rad[:, None, None]], -1)
            self.direct = loc.model.rfft_model(pose, w.modulation, w.support, images=[], direct=True)  # (B, 1, M, U)
        self.moving: list[int] | None = None  # 3-D: the moving images, S = self.direct + their sum
        st = loc.model.st
        fixed = None if sep is not None else self.translations(loc)
        if fixed:
            self.moving = [i for i in range(1, len(st.image_maps)) if i not in fixed]
            self.frac_moving = len(self.moving) / (len(st.image_maps) - 1)
            self.direct = self.with_fixed(loc, w).fixed

    @staticmethod
    def translations(loc: MaximumLikelihoodLocalizer) -> list[int] | None:
        """The translation images a 3-D fit sums once a window (`MLConfig.translation_images_once`), else None."""
        if loc.dim != 3 or not loc.cfg.translation_images_once:
            return None
        st = loc.model.st
        eye = torch.eye(st.dim, dtype=st.img_matrix.dtype, device=st.img_matrix.device)
        return [i for i in range(1, len(st.image_maps)) if torch.equal(st.img_matrix[i], eye)] or None

    @staticmethod
    def with_fixed(loc: MaximumLikelihoodLocalizer, w: PreparedWindows) -> PreparedWindows:
        """w with `fixed` (B, 1, M, U): D + T, the direct path and the translations at the windows' yaws
        (any allowed position: they ride with the body), where a 3-D fit uses them; computed once."""
        fixed = SpectralProblem.translations(loc)
        if w.fixed is not None or fixed is None:
            return w
        lo, hi = loc._box()
        centre = (0.5 * (lo + hi)).expand(w.spectrum.shape[0], 1, loc.dim)
        return w._replace(fixed=loc._synth(centre, w.azimuth_rad, w.modulation, w.support, images=fixed, direct=True))

    def _mod(self, ib: torch.Tensor) -> Modulation:
        m = self.w.modulation
        return Modulation(m.coef[ib] if m.coef.shape[0] > 1 else m.coef, m.n, m.n_terms)

    def _part(self, xy: torch.Tensor, ib: torch.Tensor, axis: int) -> torch.Tensor:
        """The axis' wall images' S (Ba, G, M, U) at xy (Ba, G, 2) of windows ib."""
        self.poses += self.frac[axis] * xy.shape[0] * xy.shape[1]
        az, images = self.w.azimuth_rad[ib], self.sep[axis]
        return self.loc._synth(xy, az, self._mod(ib), self.w.support, images=images, direct=False)

    def _moving(self, xy: torch.Tensor, ib: torch.Tensor) -> torch.Tensor:
        """The moving images' S (Ba, G, M, U) at xy (Ba, G, 3) of windows ib (3-D)."""
        self.poses += self.frac_moving * xy.shape[0] * xy.shape[1]
        az = self.w.azimuth_rad[ib]
        return self.loc._synth(xy, az, self._mod(ib), self.w.support, images=self.moving, direct=False)

    def evaluate(self, xy: torch.Tensor, ib: torch.Tensor) -> tuple[torch.Tensor, Parts]:
        """(S (Ba, G, M, U), its parts — (A, B), the moving images' (V,) — or None) at xy (Ba, G, P) of windows ib."""
        if self.moving is not None:
            v = self._moving(xy, ib)
            return self.direct[ib] + v, (v,)
        if self.sep is None:
            self.poses += xy.shape[0] * xy.shape[1]
            return self.loc._synth(xy, self.w.azimuth_rad[ib], self._mod(ib), self.w.support), None
        pa, pb = self._part(xy, ib, 0), self._part(xy, ib, 1)
        return self.direct[ib] + pa + pb, (pa, pb)

    def evaluate_with_jacobian(
        self, xy: torch.Tensor, ib: torch.Tensor, rows: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, Parts, torch.Tensor | None]:
        """(S, its parts, J or None) at xy (Ba, 1, P): `evaluate` and, in a 3-D room, `jacobian`
        (Bj, 1, M, U, P) at the points `rows` (Ba,) bool (default all) from one forward call over
        the points and those points' forward-difference steps."""
        if self.moving is None:
            s, parts = self.evaluate(xy, ib)
            return s, parts, None
        if rows is None:
            h = self.loc._fd_steps(xy)
            steps = torch.diag_embed(h[:, 0])  # (Ba, P, P): h along one axis each
            v = self._moving(torch.cat([xy, xy + steps], 1), ib)  # (Ba, 1 + P, M, U)
            v0, moved = v[:, :1], v[:, 1:]
        else:  # each point a row of its own: (Ba + Bj·P, 1, P)
            p, at = xy.shape[-1], xy[rows]
            h = self.loc._fd_steps(at)
            pts = torch.cat([xy, (at + torch.diag_embed(h[:, 0])).reshape(-1, 1, p)])
            v = self._moving(pts, torch.cat([ib, ib[rows].repeat_interleave(p)]))
            v0, moved = v[: len(xy)], v[len(xy) :].reshape(-1, p, *v.shape[2:])
        base = v0 if rows is None else v0[rows]
        diffs = [moved[:, i : i + 1] - base for i in range(xy.shape[-1])]
        return self.direct[ib] + v0, (v0,), self.loc._jacobian(diffs, h)

    def cost(self, s: torch.Tensor, ib: torch.Tensor) -> torch.Tensor:
        return self.loc._cost(self.w.spectrum[ib], s, self.w.weights(ib))

    def normal_equations(
        self, xy: torch.Tensor, s0: torch.Tensor, parts: Parts, ib: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """A, g (Ba, 1, P, P), (Ba, 1, P) at xy (Ba, 1, P) with S = s0 there."""
        return self.normal_from_jacobian(self.jacobian(xy, s0, parts, ib), s0, ib)

    def jacobian(self, xy: torch.Tensor, s0: torch.Tensor, parts: Parts, ib: torch.Tensor) -> torch.Tensor:
        """J (Ba, 1, M, U, P) by forward differences at xy (Ba, 1, P) with S = s0 there."""
        loc = self.loc
        h = loc._fd_steps(xy)
        steps = [torch.zeros_like(xy) for _ in range(xy.shape[-1])]  # h along one axis each
        for i, e in enumerate(steps):
            e[..., i] = h[..., i]
        if self.moving is not None:
            v = self._moving(torch.cat([xy + e for e in steps], 1), ib)
            diffs = [v[:, i : i + 1] - parts[0] for i in range(len(steps))]
        elif parts is None:
            self.poses += len(steps) * xy.shape[0]
            moved = torch.cat([xy + e for e in steps], 1)
            s = loc._synth(moved, self.w.azimuth_rad[ib], self._mod(ib), self.w.support)
            diffs = [s[:, i : i + 1] - s0 for i in range(len(steps))]
        else:
            diffs = [self._part(xy + e, ib, i) - parts[i] for i, e in enumerate(steps)]
        return loc._jacobian(diffs, h)

    def normal_from_jacobian(
        self, jac: torch.Tensor, s0: torch.Tensor, ib: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """A, g (Ba, 1, P, P), (Ba, 1, P) from J (Ba, 1, M, U, P) where S = s0 (Ba, 1, M, U)."""
        return self.loc._normal_from_jacobian(self.w.spectrum[ib], s0, jac, self.w.weights(ib))

    def box(self) -> tuple[torch.Tensor, torch.Tensor]:
        return self.loc._box()

    def project(self, xy: torch.Tensor) -> torch.Tensor:
        return self.loc._project(xy)

    def feasible(self, xy: torch.Tensor) -> torch.Tensor:
        return self.loc._feasible(xy)
