"""Source models (authors' npz layout, own format, fitter) and TOML setups."""

import math

import numpy as np
import pytest
import torch
from rotorloc.sim.config import ConfigError, load_scene, scene_from_dict, shipped_setups
from rotorloc.sim.source_fit import FitConfig, fit_source_model, synthesize_free_field
from rotorloc.sim.sources import SourceModel, load_authors_npz, ring_positions


def _authors_file(path, rng, rotors_identical=True):
    coeffs = rng.uniform(0, 0.05, (4, 256))
    phi = rng.uniform(-math.pi, math.pi, (4, 256))
    c = np.tile(coeffs, (1, 4))
    p = np.tile(phi, (1, 4))
    if not rotors_identical:
        c[1, 300] += 0.01
    np.savez(
        path,
        omega=46.9333688,
        fs=3003.7356,
        duration=0.5,
        harmonies=np.array([0.5, 1, 2, 3]),
        num_rotors=4,
        coeffs=c,
        phi_0=p,
    )
    return coeffs, phi


def test_authors_npz_layout_maps_columns_to_rings(tmp_path):
    coeffs, phi = _authors_file(tmp_path / "p.npz", np.random.default_rng(0))
    model = load_authors_npz(tmp_path / "p.npz")
    # column j of a rotor block: ring j // 128 at angle 2π (j mod 128) / 128
    j = 128 + 37
    np.testing.assert_allclose(
        model.positions_m[j], 0.51 * np.array([math.cos(2 * math.pi * 37 / 128), math.sin(2 * math.pi * 37 / 128)])
    )
    assert model.amplitude[j, 2] == coeffs[2, j] and model.phase_rad[j, 3] == phi[3, j]
    assert model.harmonics == (0.5, 1.0, 2.0, 3.0)


def test_clockwise_mirror_follows_the_authors_127_minus_k_convention():
    model = SourceModel((1.0,), ring_positions(), np.ones((256, 1)), np.zeros((256, 1)))
    mirrored = model.mirrored_positions()
    ang = np.mod(np.arctan2(mirrored[:128, 1], mirrored[:128, 0]), 2 * np.pi)
    k = np.round(ang / (2 * np.pi / 128)).astype(int) % 128
    np.testing.assert_array_equal(k, 127 - np.arange(128))


@pytest.mark.parametrize(
    "damage,match",
    [
        ("missing", "missing array 'phi_0'"),
        ("shape", "coeffs has shape"),
        ("nan", "non-finite"),
        ("rotors", "rotor block 1 differs"),
        ("garbage", "not a readable .npz"),
    ],
)
def test_malformed_authors_npz_gets_a_clear_error(tmp_path, damage, match):
    path = tmp_path / "p.npz"
    rng = np.random.default_rng(1)
    if damage == "rotors":
        _authors_file(path, rng, rotors_identical=False)
    elif damage == "garbage":
        path.write_bytes(b"PK\x03\x04 this is not a zip")
    else:
        c = np.tile(rng.uniform(0, 1, (4, 256)), (1, 4))
        arrays = {"harmonies": np.array([0.5, 1, 2, 3]), "num_rotors": 4, "coeffs": c, "phi_0": c.copy()}
        if damage == "missing":
            del arrays["phi_0"]
        if damage == "shape":
            arrays["coeffs"] = c[:, :1000]
        if damage == "nan":
            arrays["phi_0"][2, 5] = np.nan
        np.savez(path, **arrays)
    with pytest.raises(ValueError, match=match):
        load_authors_npz(path)


def test_own_format_round_trips(tmp_path):
    rng = np.random.default_rng(2)
    m = SourceModel(
        (0.5, 1.0),
        ring_positions(),
        rng.uniform(0, 1, (256, 2)),
        rng.uniform(-3, 3, (256, 2)),
        name="x",
        provenance={"a": 1},
    )
    m.save(tmp_path / "m.npz")
    back = SourceModel.load(tmp_path / "m.npz")
    np.testing.assert_array_equal(back.amplitude, m.amplitude)
    assert back.provenance == {"a": 1} and back.harmonics == (0.5, 1.0)


def test_fitter_recovers_known_sources_from_noisy_recordings():
    """A well-posed case: 2 rings × 4 sources, 96 microphones at the recording radii, 1 % noise.
    (With 8 per ring the inner ring's high angular orders are lost in the noise: the fit
    matches the data to the noise level but the parameters are not identifiable.)"""
    rng = np.random.default_rng(3)
    pos = ring_positions((0.2286, 0.51), 4)
    truth = SourceModel((0.5, 1.0, 2.0, 3.0), pos, rng.uniform(0.01, 0.05, (8, 4)), rng.uniform(-3, 3, (8, 4)))
    ang = 2 * np.pi * (np.arange(24) + 0.5) / 24
    mics = np.concatenate([np.stack([r * np.cos(ang), r * np.sin(ang)], -1) for r in (0.53, 0.68, 0.83, 1.03)])
    clean = synthesize_free_field(truth, mics, 256)
    noisy = clean + 0.01 * clean.std() * rng.standard_normal(clean.shape)
    fit = fit_source_model(mics, noisy, pos, FitConfig(ridge=0.0))
    a_true, a_fit = truth.complex_amplitude().numpy(), fit.model.complex_amplitude().numpy()
    assert np.abs(a_fit - a_true).max() / np.abs(a_true).max() < 0.03
    assert fit.relative_residual == pytest.approx(0.01, rel=0.3)  # fits down to the noise, not below


def test_fitter_refuses_bad_recordings():
    with pytest.raises(ValueError, match="signals must be"):
        fit_source_model(np.zeros((3, 2)) + 1, np.zeros((4, 256)))
    with pytest.raises(ValueError, match="NaN"):
        fit_source_model(np.ones((1, 2)), np.full((1, 256), np.nan))


def test_shipped_setups_load_and_reference_matches_the_paper():
    names = shipped_setups()
    assert {"reference", "scaled-0.5", "aspect-2.0", "sheared-45.0", "gamma-0.95"} <= set(names)
    ref = load_scene("reference")
    assert ref.room.vertices_m == ((0, 0), (5, 0), (5, 5), (0, 5))
    assert ref.room.reflection == (0.5,) * 4 and ref.room.max_order == 1
    assert ref.mics.n_mics == 8 and ref.drone.spin == (-1, 1, 1, -1)
    sheared = load_scene("sheared-45.0")
    assert sheared.room.area_m2 == pytest.approx(25.0)
    for n in names:
        load_scene(n)


@pytest.mark.parametrize(
    "doc,match",
    [
        ({"room": {"kind": "hexagon"}}, "room.kind"),
        ({"room": {"gamma": "high"}}, r"room.gamma: expected float"),
        ({"room": {"kind": "rectangle", "width": 5}}, r"room: unknown field\(s\) \['width'\]"),
        ({"mics": {"count": 0}}, "mics.count"),
        ({"drone": {"spin": [1, 1, 2, 1]}}, r"drone.spin\[2\]"),
        ({"drone": {"rotor_centres_m": [[0, 0], [1]]}}, r"drone.rotor_centres_m\[1\]"),
        ({"sources": {"model": "authors_npz", "path": "/nonexistent.npz"}}, "sources.path"),
        ({"room": {"kind": "polygon", "vertices_m": [[0, 0], [4, 0], [4, 2], [2, 2], [2, 4], [0, 4]]}}, "not convex"),
        ({"rooms": {}}, r"unknown field\(s\) \['rooms'\]"),
    ],
)
def test_malformed_setup_errors_name_the_field(doc, match):
    with pytest.raises(ConfigError, match=match):
        scene_from_dict(doc)


def test_invalid_toml_file_is_reported_with_its_path(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("[room\nkind = 1")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_scene(p)


def test_scene_from_toml_runs_the_forward_model(tmp_path):
    from rotorloc.sim.synthesis import synthesize

    p = tmp_path / "s.toml"
    p.write_text('[room]\nkind = "polygon"\nvertices_m = [[0,0],[6,0],[6,5],[1,5]]\ngamma = 0.4\n[mics]\ncount = 4\n')
    sc = load_scene(p)
    sig = synthesize(sc, torch.tensor([[3.0, 2.5, 0.2]]), n_samples=32)
    assert sig.shape == (1, 4, 32) and torch.isfinite(sig).all()
