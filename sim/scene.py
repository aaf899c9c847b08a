"""A complete simulated setup — drone, microphones, room, source model, medium — and its
pre-computed tensors (one home for the geometry every synthesis path uses)."""

from __future__ import annotations

import dataclasses
import math
from collections import OrderedDict
from dataclasses import dataclass, field

import torch
from rotorloc.sim.constants import PERIOD_REVS, SAMPLES_PER_REV, SPEED_OF_SOUND_M_S
from rotorloc.sim.geometry import CLOCKWISE, Drone, MicArray
from rotorloc.sim.inference import builds_cache
from rotorloc.sim.room import ImageMap, Room
from rotorloc.sim.sources import SourceModel, default_source_model


@dataclass(frozen=True)
class Scene:
    drone: Drone = field(default_factory=Drone)
    mics: MicArray = field(default_factory=MicArray)
    room: Room = field(default_factory=Room.rectangle)
    sources: SourceModel = field(default_factory=default_source_model)
    speed_of_sound_m_s: float = SPEED_OF_SOUND_M_S
    samples_per_rev: int = SAMPLES_PER_REV
    period_revs: int = PERIOD_REVS

    def __post_init__(self) -> None:
        if not (self.speed_of_sound_m_s > 0 and math.isfinite(self.speed_of_sound_m_s)):
            raise ValueError(f"speed_of_sound_m_s = {self.speed_of_sound_m_s}: must be a positive number")
        for h in self.sources.harmonics:
            q = 2 * h * self.period_revs
            if abs(q - round(q)) > 1e-9:
                raise ValueError(
                    f"harmonic {h} × blade-pass is not periodic over {self.period_revs} revolutions "
                    f"(2·h·period_revs = {q} is not an integer)"
                )

    @property
    def model_rate_hz(self) -> float:
        """f_s: `samples_per_rev` samples per nominal revolution."""
        return self.samples_per_rev * self.drone.shaft_rate_rad_s / (2 * math.pi)

    @property
    def period_s(self) -> float:
        """T_p: the modulation (and signal) period."""
        return self.period_revs * 2 * math.pi / self.drone.shaft_rate_rad_s

    @property
    def period_samples(self) -> int:
        return self.samples_per_rev * self.period_revs

    @property
    def harmonic_freqs_hz(self) -> tuple[float, ...]:
        """Each source harmonic's frequency 2h Ω / 2π (the blade-pass multiples), Hz."""
        return tuple(2 * h * self.drone.shaft_rate_rad_s / (2 * math.pi) for h in self.sources.harmonics)

    def tensors(
        self,
        dtype: torch.dtype = torch.float32,
        device=None,
        compiled: bool = False,
        tabulated: bool = True,
        exact_images: bool = False,
    ) -> SceneTensors:
        """Pre-computed tensors.

        `tabulated=True` (default) reads the image paths' source sums from each rotor's
        tabulated radiation pattern (`sim.radiation_table`, built on first use) wherever every
        image path is visible and the poses need no gradient; otherwise the sum runs over the
        sources, eagerly or, with `compiled=True`, through torch.compile (`sim.fast_kernel`,
        ~10–20 s to compile once per process).

        `exact_images=True` takes every surface sequence with its visibility test
        (`Room.sequence_image_maps`) instead of a box's lattice of distinct images: the exact
        reference's images (the same as the default in 2-D)."""
        st = SceneTensors.build(self, dtype, device, exact_images)
        st.compiled = compiled
        st.tabulated = tabulated
        return st


MODULATED_TABLE_TERMS = 16  # Taylor orders tabulated for modulated synthesis (enough for n_b ≲ 90 at 1e-7)
_SHARED_CACHES = ("_direct_moments", "_radiation_tables", "_radiation_tables_3d", "_direct_bins")
# … and of those, the ones a scene that differs only in its room shares (the 3-D tables are the box's)
_BODY_CACHES = ("_direct_moments", "_radiation_tables", "_direct_bins")
BODY_CACHE_SCENES = 4  # bodies whose caches `SceneTensors.build` keeps for the next scene of the same body
_bodies: OrderedDict[tuple, dict[str, dict]] = OrderedDict()


def _shared_body_caches(st: SceneTensors) -> dict[str, dict]:
    """The `_BODY_CACHES` of every SceneTensors of this body — sources, rotors, microphones, air,
    dtype and device — whatever its room: a localizer rebuilt for a wall's new γ (the drift
    tracker's, `models.physics.drift_estimator`) reuses the rotors' radiation table (2 s to build)."""
    parts = (st.src_body, st.centre_body, st.amp, st.omega_h, st.bin_h, st.mics_body)
    key = (
        str(st.src_body.dtype),
        str(st.src_body.device),
        st.scene.speed_of_sound_m_s,
        *((tuple(t.shape), t.detach().cpu().numpy().tobytes()) for t in parts),
    )
    if key not in _bodies:
        _bodies[key] = {c: {} for c in _BODY_CACHES}
        while len(_bodies) > BODY_CACHE_SCENES:
            _bodies.popitem(last=False)
    _bodies.move_to_end(key)
    return _bodies[key]


@dataclass
class SceneTensors:
    scene: Scene
    src_body: torch.Tensor  # (R, S, D) source positions in the body frame, D = 2, or 3 in a 3-D room
    centre_body: torch.Tensor  # (R, D)
    amp: torch.Tensor  # (S, H) complex α e^{iψ}
    omega_h: torch.Tensor  # (H,) angular frequency 2hΩ of each harmonic, rad/s
    bin_h: torch.Tensor  # (H,) long: harmonic frequency in units of 1/T_p
    mics_body: torch.Tensor  # (M, D)
    image_maps: list[ImageMap]
    img_matrix: torch.Tensor  # (P, D, D)
    img_offset: torch.Tensor  # (P, D)
    img_gain: torch.Tensor  # (P,) Π γ (2-D); ones in a 3-D room, whose reflection is per harmonic:
    img_refl: torch.Tensor | None  # (P, H) Π_w √(1 − α_w(f_h)) in a 3-D room, else None
    all_visible: bool  # True when every image path is valid for interior points
    compiled: bool = False  # fast path through torch.compile (sim.fast_kernel)
    tabulated: bool = True  # image moments from the rotors' tabulated radiation (sim.radiation_table)
    include_direct: bool = True  # on-board array: add the (cached) direct path

    @builds_cache
    def with_images(self, keep: list[int], include_direct: bool) -> SceneTensors:
        """A view with only image maps `keep` (indices ≥ 1 into `image_maps`), for sums that
        are split by image (`sim.grid_synthesis`); the direct path is added iff `include_direct`."""
        idx = [0] + list(keep)
        view = dataclasses.replace(
            self,
            image_maps=[self.image_maps[i] for i in idx],
            img_matrix=self.img_matrix[idx],
            img_offset=self.img_offset[idx],
            img_gain=self.img_gain[idx],
            img_refl=None if self.img_refl is None else self.img_refl[idx],
            include_direct=include_direct,
        )
        for cache in _SHARED_CACHES:  # they depend on the drone and its sources, not on the images
            view.__dict__[cache] = self.__dict__.setdefault(cache, {})
        return view

    @classmethod
    def build(cls, scene: Scene, dtype: torch.dtype, device, exact_images: bool = False) -> SceneTensors:
        cdtype = torch.complex64 if dtype == torch.float32 else torch.complex128
        src = scene.sources
        pos_ccw = torch.as_tensor(src.positions_m, dtype=dtype, device=device)
        pos_cw = torch.as_tensor(src.mirrored_positions(), dtype=dtype, device=device)
        centres = scene.drone.centres(dtype, device)
        src_body = torch.stack(
            [centres[r] + (pos_cw if s == CLOCKWISE else pos_ccw) for r, s in enumerate(scene.drone.spin)]
        )
        h = torch.tensor(src.harmonics, dtype=dtype, device=device)
        room = scene.room
        all_maps = room.sequence_image_maps() if exact_images else room.image_maps()
        maps = [m for m in all_maps if m.gain > 0]  # a γ = 0 path adds nothing
        mics = scene.mics.positions(dtype, device, dim=room.dim)
        refl = None
        if room.is_3d:  # the rotor plane is the body's z = 0
            pad = torch.zeros(*src_body.shape[:-1], 1, dtype=dtype, device=device)
            src_body, centres = torch.cat([src_body, pad], -1), torch.cat([centres, pad[:, 0]], -1)
            refl = torch.tensor(room.image_reflection(maps, scene.harmonic_freqs_hz), dtype=dtype, device=device)
        st = cls(
            scene=scene,
            src_body=src_body,
            centre_body=centres,
            amp=src.complex_amplitude(cdtype, device),
            omega_h=2 * h * scene.drone.shaft_rate_rad_s,
            bin_h=torch.round(2 * h * scene.period_revs).long(),
            mics_body=mics,
            image_maps=maps,
            img_matrix=torch.tensor([m.matrix for m in maps], dtype=dtype, device=device),
            img_offset=torch.tensor([m.offset for m in maps], dtype=dtype, device=device),
            img_gain=torch.tensor([1.0 if room.is_3d else m.gain for m in maps], dtype=dtype, device=device),
            img_refl=refl,
            all_visible=room.all_paths_visible and not (exact_images and room.is_3d),
        )
        st.__dict__.update(_shared_body_caches(st))
        return st

    @property
    def dim(self) -> int:
        """2 (the paper's plane) or 3."""
        return self.src_body.shape[-1]

    @property
    def dtype(self) -> torch.dtype:
        return self.src_body.dtype

    @property
    def delta_scale_s(self) -> float:
        """Bound on |τ_source − τ_rotor centre|: the largest source radius over c (computed once: the
        body's tensors are not changed in place)."""
        if "_delta_scale_s" not in self.__dict__:
            radius = float(torch.linalg.vector_norm(self.src_body - self.centre_body[:, None], dim=-1).max())
            self.__dict__["_delta_scale_s"] = max(radius, 1e-9) / self.scene.speed_of_sound_m_s
        return self.__dict__["_delta_scale_s"]

    @builds_cache
    def direct_paths(self):
        """The on-board array's direct path (`sim.propagation.direct_paths`), computed once."""
        if "_direct_paths" not in self.__dict__:
            from rotorloc.sim.propagation import direct_paths

            self.__dict__["_direct_paths"] = direct_paths(self)
        return self.__dict__["_direct_paths"]

    def direct_centre_dist(self) -> torch.Tensor:
        """(1, R, 1, M) distance from each rotor centre to each microphone (body frame)."""
        return self.direct_paths().centre_dist

    @builds_cache
    def direct_moments(self, n_terms: int) -> torch.Tensor:
        """Source moments of the direct path (1, R, 1, M, H, J), computed once and cached:
        the microphones ride on the body, so the direct path is the same for every pose."""
        cache = self.__dict__.setdefault("_direct_moments", {})
        if n_terms not in cache:
            from rotorloc.sim.synthesis import source_moments

            dp = self.direct_paths()
            tau = dp.dist / self.scene.speed_of_sound_m_s
            rel = (tau - dp.centre_dist[..., None] / self.scene.speed_of_sound_m_s) / self.delta_scale_s
            cache[n_terms] = source_moments(self, tau, dp.gain, None if n_terms == 1 else rel, n_terms)
        return cache[n_terms]

    @builds_cache
    def radiation_table(self, n_terms: int):
        """Each rotor layout's radiation pattern up to Taylor order `n_terms` (`sim.radiation_table`),
        built on first use and cached. Modulated requests build MODULATED_TABLE_TERMS orders at
        once (~2 s) and are served by contiguous slices of it: the band of the modulation, and
        with it the order, changes from one plan or noisy window to the next."""
        from rotorloc.sim.radiation_table import RadiationTable

        cache = self.__dict__.setdefault("_radiation_tables", {})
        if n_terms not in cache:
            # each order count is served by one build, whatever was asked before: a table's low
            # orders are not a smaller build's to the last bit (1e-8), and the cache is shared by
            # every scene of this body (`_shared_body_caches`), so an order-dependent choice would
            # make one scene's numbers depend on what another computed first. Builds come in whole
            # multiples of MODULATED_TABLE_TERMS: one per order count would rebuild (seconds) for
            # every window whose band needs a new one
            built = 1 if n_terms == 1 else MODULATED_TABLE_TERMS * math.ceil(n_terms / MODULATED_TABLE_TERMS)
            if built not in cache:
                cache[built] = RadiationTable.build(
                    self.src_body,
                    self.centre_body,
                    self.amp,
                    self.omega_h,
                    self.scene.speed_of_sound_m_s,
                    self.delta_scale_s,
                    built,
                    dtype=self.dtype,
                )
            if n_terms != built:
                src = cache[built]
                cache[n_terms] = dataclasses.replace(
                    src, values=src.values[..., :n_terms].contiguous(), n_terms=n_terms
                )
        return cache[n_terms]

    def direct_bin_amplitudes(self, n: torch.Tensor, n_terms: int) -> torch.Tensor:
        """The direct path's share of the modulated bin amplitudes (1, R, M, H, Nb), cached per band."""
        cache = self.__dict__.setdefault("_direct_bins", {})
        key = ((n.shape[0] - 1) // 2, n_terms)  # n is the symmetric band −n_b … n_b: no device read
        if key not in cache:
            cache[key] = self._build_direct_bins(n, n_terms)
        return cache[key]

    @builds_cache
    def _build_direct_bins(self, n: torch.Tensor, n_terms: int) -> torch.Tensor:
        from rotorloc.sim.synthesis import as_planes, bin_amplitudes

        return bin_amplitudes(self, as_planes(self.direct_moments(n_terms)), self.direct_centre_dist(), n, n_terms)

    @property
    def cdtype(self) -> torch.dtype:
        return self.amp.dtype
