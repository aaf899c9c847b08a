"""The 3-D tabulated radiation: the modulated orders against the exact source sum,
the error budget that decides which bands it serves, and its on-disk cache."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from rotorloc.sim import radiation_table3d as rt
from rotorloc.sim.geometry import MicArray
from rotorloc.sim.modulation import period_grid, phase
from rotorloc.sim.room import Room
from rotorloc.sim.scene import Scene
from rotorloc.sim.sources import SourceModel
from rotorloc.sim.synthesis import band_x, modulation_coefficients, synthesize

POSES = torch.tensor([[2.4, 2.1, 1.5, 0.3, 0.0, 0.0], [1.3, 3.7, 0.8, 2.0, 0.04, -0.03]], dtype=torch.float64)


def _scene(amplitude: float = 0.05) -> Scene:
    """Three sources per rotor on both rings, two harmonics, three microphones below the rotors."""
    model = SourceModel(
        (1.0, 3.0),
        np.array([[0.2286, 0.0], [-0.1, 0.45], [0.36, -0.36]]),
        np.array([[0.02, amplitude], [0.03, 0.01], [0.01, 0.02]]),
        np.array([[0.1, 0.7], [-0.4, 1.3], [2.0, -1.0]]),
        name="three sources",
    )
    room = Room.rectangle(5, 5, 0.5, 2).extruded(0.0, 3.0, "concrete_floor", "ceiling_plasterboard")
    return Scene(sources=model, mics=MicArray(((0.9, 0.1), (-0.3, 0.8), (0.2, -0.85)), -0.1), room=room)


def _phases(dtype=torch.float64):
    beta = torch.zeros(4, 10, dtype=dtype)
    beta[:, 0] = torch.tensor([40.0, -30.0, 20.0, 35.0])
    beta[:, 4] = torch.tensor([5.0, 8.0, -6.0, 4.0])
    return phase(beta, period_grid(dtype=dtype))


@pytest.fixture(scope="module", autouse=True)
def _module_cache(tmp_path_factory):
    """One private cache for the module: the shipped grid's table is built once (≈ 10 s), not per test."""
    with pytest.MonkeyPatch.context() as m:
        m.setenv("ROTORLOC_CACHE_DIR", str(tmp_path_factory.mktemp("cache")))
        yield


@pytest.fixture
def _private_cache(monkeypatch: pytest.MonkeyPatch, tmp_path):
    """An empty cache of its own, and a coarse grid: the cache's behaviour, not the table's accuracy."""
    monkeypatch.setenv("ROTORLOC_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setattr(rt, "GRID_3D", (8, 8, 16, 9, 9, 32))
    return tmp_path / "cache"


def test_modulated_3d_fast_path_reads_the_table_and_matches_the_exact_sum_to_1e_4():
    sc = _scene()
    ph = _phases()
    exact = synthesize(sc.tensors(torch.float64, tabulated=False), POSES, ph, n_samples=64)
    st = sc.tensors(torch.float32)
    fast = synthesize(st, POSES.float(), ph.float(), n_samples=64)
    served = [j for j, t in st.__dict__["_radiation_tables_3d"].items() if j > 1]
    assert served and max(served) == rt.MODULATED_TERMS_3D  # the modulated orders came from the table
    err = (fast.double() - exact).norm(dim=-1) / exact.norm(dim=-1)
    assert float(err.max()) < 1e-4, float(err.max())


def test_the_error_budget_serves_small_bands_and_refuses_large_ones():
    """Order j's measured error enters as ε_j x^j/j!: the hover band (x ≈ 1) is served, a band
    40 times as wide is not (the exact sum takes it)."""
    st = _scene().tensors(torch.float32)
    coef, n = modulation_coefficients(_phases(torch.float32), st)
    x = band_x(st, n)
    assert 0.3 < x < 2.0
    table = rt.table_for(st, 10, x)
    assert table is not None and len(table.term_errors) == 10
    assert table.error_at(x) <= rt.TABLE_TOL_3D
    assert table.error_at(0.0) == pytest.approx(table.term_errors[0])
    assert 1e-8 < table.term_errors[0] < table.error_at(x)  # measured, not zero
    assert rt.table_for(st, 10, 40 * x) is None
    assert rt.table_for(st, rt.MODULATED_TERMS_3D + 1, x) is None  # past the built orders


def test_tables_are_cached_on_disk_and_rebuilt_when_the_sources_change(_private_cache, monkeypatch):
    sc = _scene()
    first = rt.cached_table(sc.tensors(torch.float32), 1)
    files = list((_private_cache / "radiation3d").glob("*.pt"))
    assert len(files) == 1

    def no_build(*args, **kwargs):
        raise AssertionError("a cached table was rebuilt")

    with monkeypatch.context() as m:
        m.setattr(rt.RadiationTable3D, "build", no_build)
        again = rt.cached_table(sc.tensors(torch.float32), 1)  # a new process' scene: read from disk
    torch.testing.assert_close(again.values, first.values, rtol=0, atol=0)
    assert again.term_errors == first.term_errors
    other = rt.cached_table(_scene(amplitude=0.06).tensors(torch.float32), 1)  # another source model: a new key
    assert len(list((_private_cache / "radiation3d").glob("*.pt"))) == 2
    assert not torch.equal(other.values, first.values)


def test_a_damaged_cache_file_is_rebuilt(_private_cache):
    st = _scene().tensors(torch.float32)
    path = _private_cache / "radiation3d" / f"{rt.cache_key(st, 1, torch.float32)}.pt"
    path.parent.mkdir(parents=True)
    path.write_bytes(b"not a table")
    table = rt.cached_table(st, 1)
    assert table.values.shape[-1] == 1
    assert torch.load(path, weights_only=True)["values"].shape == table.values.shape


def test_the_unmodulated_phi_stencil_lookup_is_the_64_node_interpolant():
    """The unmodulated fast path reads 16 rows of 4 φ taps (`lookup3d_phi_stencils`) instead of 64
    nodes (`lookup3d`): the same nodes and weights, so the same values to float32 rounding —
    including listeners whose φ stencil wraps past 2π and listeners below the rotor plane."""
    st = _scene().tensors(torch.float32)
    table = rt.table_for(st, 1)
    assert table is not None and table.stencils is not None  # unmodulated: the stencil table is in use
    assert table.stencils.shape == (*table.values.shape[:4], 4, *table.values.shape[4:])
    rho0, v, layout = _listeners(table, 4000, 3)
    nodes = rt.lookup3d(table.values, rho0, layout, v)
    taps = rt.lookup3d_phi_stencils(table.stencils, rho0, layout, v)
    scale = float(nodes.abs().max())
    assert scale > 0
    assert float((taps - nodes).abs().max()) < 1e-5 * scale
    # and a wrong φ tap order (the stencil read from the node before) would not pass
    shifted = rt.lookup3d_phi_stencils(table.stencils.roll(1, dims=3), rho0, layout, v)
    assert float((shifted - nodes).abs().max()) > 1e-3 * scale


def test_the_modulated_phi_padded_lookup_is_the_64_node_interpolant():
    """A modulated table is read through its φ-padded copy (`lookup3d_padded`: no wrap, one int32 sum
    for the 64 rows): the same nodes and weights as `lookup3d`, so the same values to float32
    rounding — at the φ seam too, and for listeners below the rotor plane."""
    st = _scene().tensors(torch.float32)
    table = rt.table_for(st, 6, 0.5)
    assert table is not None and table.stencils is None and table.padded is not None
    assert table.padded.shape == (*table.values.shape[:3], table.values.shape[3] + 3, *table.values.shape[4:])
    rho0, v, layout = _listeners(table, 3000, 4)
    nodes = rt.lookup3d(table.values, rho0, layout, v)
    padded = rt.lookup3d_padded(table.padded, rho0, layout, v)
    scale = float(nodes.abs().max())
    assert padded.shape == nodes.shape and scale > 0
    assert float((padded - nodes).abs().max()) < 1e-5 * scale
    # a padding off by one node would not pass
    wrong = rt.lookup3d_padded(table.padded.roll(1, dims=3), rho0, layout, v)
    assert float((wrong - nodes).abs().max()) > 1e-3 * scale


def test_the_near_listeners_real_arithmetic_sum_is_the_complex_one():
    """The 3-D path sums its near listeners (inside ρ₀) with `ring_sum_planes`: the same exact
    source sum as `ring_sum`, to float64 rounding, each listener with its own rotor's sources."""
    from rotorloc.sim.radiation_table import ring_sum, ring_sum_planes

    st = _scene().tensors(torch.float32)
    rel = (st.src_body - st.centre_body[:, None]).double()
    g = torch.Generator().manual_seed(5)
    v = 0.4 * torch.randn(40, 3, dtype=torch.float64, generator=g)
    rotor = torch.randint(0, rel.shape[0], (40,), generator=g)
    args = (st.amp, st.omega_h, v, st.scene.speed_of_sound_m_s, st.delta_scale_s, 5)
    ring = ring_sum(rel[rotor], *args)
    planes = ring_sum_planes(rel[rotor], *args)
    ref = torch.stack([ring.real, ring.imag], -2)
    assert planes.shape == ref.shape == (40, st.amp.shape[1], 2, 5)
    assert float((planes - ref).abs().max()) < 1e-12 * float(ref.abs().max())
    # each listener its own rotor's sources: one rotor's layout for all would not pass
    wrong = ring_sum_planes(rel[torch.zeros_like(rotor)], *args)
    assert float((wrong - ref).abs().max()) > 1e-6 * float(ref.abs().max())


def _listeners(table, n: int, seed: int):
    """(ρ₀, n listeners (n, 3) from ρ₀ to 21 ρ₀, above and below the plane, 8 of them at the φ seam,
    a layout each) for a table's lookups."""
    g = torch.Generator().manual_seed(seed)
    rho0 = table.rho0_m
    r = rho0 * (1 + 20 * torch.rand(n, generator=g))
    theta = torch.pi * torch.rand(n, generator=g)
    phi = 2 * torch.pi * torch.rand(n, generator=g)
    phi[:8] = torch.tensor([0.0, 1e-6, -1e-6, 2 * torch.pi - 1e-6, 0.02, -0.02, torch.pi, 6.27])  # the seam
    v = torch.stack([r * theta.sin() * phi.cos(), r * theta.sin() * phi.sin(), r * theta.cos()], -1)
    return rho0, v, torch.randint(0, table.values.shape[0], (n,), generator=g)
