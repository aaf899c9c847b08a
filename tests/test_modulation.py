"""Phase modulation basis, presets, explicit waveforms and plan files (paper §VI-A, §VIII-D)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from rotorloc.companion.cli import main as rotorloc_main
from rotorloc.sim.constants import HOVER_SHAFT_RATE_HZ, HOVER_SHAFT_RATE_RAD_S, PERIOD_REVS, PERIOD_S
from rotorloc.sim.modulation import (
    hover_rate,
    mean_square_rate,
    period_grid,
    phase,
    phase_accel,
    phase_rate,
    phase_samples,
)
from rotorloc.sim.phase_plan import PhasePlan, PlanFormatError
from rotorloc.sim.presets import PRESETS, PresetConfig, preset
from rotorloc.sim.waveform import SampledModulation

RNG = np.random.default_rng(7)
BETA = torch.from_numpy(RNG.normal(scale=3.0, size=(4, 10)))  # rad/s


def fine_grid(n: int = 20001) -> torch.Tensor:
    return torch.linspace(0.0, PERIOD_S, n, dtype=torch.float64)


# --- closed forms -------------------------------------------------------------------------


def test_phase_rate_is_the_time_derivative_of_phase() -> None:
    t = fine_grid()
    dt = float(t[1] - t[0])
    numeric = (phase(BETA, t)[:, 2:] - phase(BETA, t)[:, :-2]) / (2 * dt)
    exact = phase_rate(BETA, t)[:, 1:-1]
    assert torch.max(torch.abs(numeric - exact)) < 1e-5 * torch.max(torch.abs(exact))


def test_phase_accel_is_the_time_derivative_of_phase_rate() -> None:
    t = fine_grid()
    dt = float(t[1] - t[0])
    numeric = (phase_rate(BETA, t)[:, 2:] - phase_rate(BETA, t)[:, :-2]) / (2 * dt)
    exact = phase_accel(BETA, t)[:, 1:-1]
    assert torch.max(torch.abs(numeric - exact)) < 1e-5 * torch.max(torch.abs(exact))


def test_phase_is_the_integral_of_phase_rate_from_zero() -> None:
    t = fine_grid()
    integral = torch.cumulative_trapezoid(phase_rate(BETA, t), t, dim=-1)
    exact = phase(BETA, t)[:, 1:]
    assert torch.max(torch.abs(integral - exact)) < 1e-6 * torch.max(torch.abs(exact))


def test_phase_keeps_the_period_factor_the_paper_drops() -> None:
    # β_1 = 1 rad/s gives φ = (T_p / 2π) sin(2πt/T_p): peak T_p/2π ≈ 0.05426 rad, not 1.
    beta = torch.zeros(1, 10, dtype=torch.float64)
    beta[0, 0] = 1.0
    peak = phase(beta, torch.tensor([PERIOD_S / 4], dtype=torch.float64)).item()
    assert peak == pytest.approx(PERIOD_S / (2 * math.pi), rel=1e-12)
    assert peak == pytest.approx(0.054257, rel=1e-4)


def test_phase_samples_match_the_authors_per_sample_form() -> None:
    # Authors: φ[n] = Σ_k a_k sin(2πkn/N)/k with a_k = β_k T_p / 2π (here N = 1024).
    n = 1024
    a = BETA.numpy() * PERIOD_S / (2 * math.pi)
    k = np.arange(1, 11)
    idx = np.arange(n)
    theirs = (a[:, :, None] * np.sin(2 * np.pi * k[:, None] * idx / n) / k[:, None]).sum(1)
    ours = phase_samples(BETA, n).numpy()
    np.testing.assert_allclose(ours, theirs, atol=1e-12)


def test_phase_is_periodic_because_the_rate_has_zero_mean() -> None:
    ends = phase(BETA, torch.tensor([0.0, PERIOD_S], dtype=torch.float64))
    torch.testing.assert_close(ends[:, 0], ends[:, 1], atol=1e-12, rtol=0)


def test_mean_square_rate_is_half_the_sum_of_squared_coefficients() -> None:
    grid_mean = phase_rate(BETA, period_grid(4096)).pow(2).mean(-1)
    torch.testing.assert_close(mean_square_rate(BETA), grid_mean, rtol=1e-12, atol=0)


def test_hover_rate_keeps_the_mean_of_omega_squared_at_nominal() -> None:
    omega = HOVER_SHAFT_RATE_RAD_S
    corrected = hover_rate(BETA, omega)  # (R,)
    mean_sq = (corrected[:, None] + phase_rate(BETA, period_grid(4096))).pow(2).mean(-1)
    torch.testing.assert_close(mean_sq, torch.full((4,), omega**2, dtype=torch.float64), rtol=1e-12, atol=0)
    assert torch.all(corrected < omega)


def test_phase_samples_are_differentiable_in_beta_and_offset() -> None:
    beta = BETA.clone().requires_grad_()
    offset = torch.zeros(4, dtype=torch.float64, requires_grad=True)
    n, sample = 1024, 100
    phase_samples(beta, n, offset_rad=offset)[2, sample].backward()
    k = torch.arange(1, 11, dtype=torch.float64)
    expected = PERIOD_S / (2 * math.pi * k) * torch.sin(2 * math.pi * k * sample / n)
    torch.testing.assert_close(beta.grad[2], expected)
    assert beta.grad[[0, 1, 3]].abs().max() == 0
    assert offset.grad.tolist() == [0.0, 0.0, 1.0, 0.0]


# --- presets ------------------------------------------------------------------------------


def _dominant_bin(x: np.ndarray) -> int:
    return int(np.argmax(np.abs(np.fft.rfft(x - x.mean()))))


@pytest.mark.parametrize(
    ("name", "peak_deg", "cycles"),
    [
        ("slow_sine", 20.0, 1),
        ("fast_sine", 2.0, 10),
        ("offset", 20.0, 1),
        ("offset_quadrature", 20.0, 1),
    ],
)
def test_sine_presets_have_their_stated_peak_and_period(name: str, peak_deg: float, cycles: int) -> None:
    phi = np.degrees(preset(name).phase_samples(4096).numpy())
    for r in range(4):
        swing = 0.5 * (phi[r].max() - phi[r].min())
        assert swing == pytest.approx(peak_deg, rel=1e-5)
        assert _dominant_bin(phi[r]) == cycles  # cycles per 8-revolution period


def test_gradual_frequency_rotor_r_has_r_plus_1_cycles_and_amplitude_over_r_plus_1() -> None:
    phi = np.degrees(preset("gradual_frequency").phase_samples(4096).numpy())
    for r in range(4):
        assert np.max(np.abs(phi[r])) == pytest.approx(20.0 / (r + 1), rel=1e-5)
        assert _dominant_bin(phi[r]) == r + 1


def test_offset_presets_shift_rotors_by_quarter_turns() -> None:
    const = preset("offset").phase_samples(1024).numpy()
    np.testing.assert_allclose(np.degrees(const.mean(1)), [0.0, 90.0, 180.0, 270.0], atol=1e-9)
    quad = np.degrees(preset("offset_quadrature").phase_samples(1024).numpy())
    np.testing.assert_allclose(quad[:, 0], [0.0, 20.0, 0.0, -20.0], atol=1e-9)


def test_constant_preset_is_zero_and_basis_presets_are_plans() -> None:
    assert preset("constant").phase_samples().abs().max().item() == 0.0
    for name in ("constant", "slow_sine", "fast_sine", "gradual_frequency", "offset"):
        assert isinstance(preset(name), PhasePlan), name
    assert isinstance(preset("offset_quadrature"), SampledModulation)


def test_slow_sine_is_one_basis_coefficient_of_2_pi_a_over_period() -> None:
    beta = preset("slow_sine").beta
    expected = 2 * math.pi * math.radians(20.0) / PERIOD_S  # 6.4335 rad/s
    np.testing.assert_allclose(beta[:, 0], expected, rtol=1e-14)
    assert np.count_nonzero(beta) == 4
    assert expected == pytest.approx(6.4335, rel=1e-4)


def test_period_is_eight_nominal_revolutions() -> None:
    assert PERIOD_S * HOVER_SHAFT_RATE_HZ == pytest.approx(PERIOD_REVS, rel=1e-12)
    assert preset("slow_sine").period_s == PERIOD_S


def test_fast_sine_needs_ten_harmonics() -> None:
    with pytest.raises(ValueError, match="needs harmonic 10 but the basis has K = 5"):
        preset("fast_sine", PresetConfig(n_harmonics=5))


def test_unknown_preset_lists_the_known_ones() -> None:
    with pytest.raises(ValueError, match="choose one of .*slow_sine"):
        preset("slow-sine")
    assert set(PRESETS) == {
        "constant",
        "slow_sine",
        "fast_sine",
        "gradual_frequency",
        "offset",
        "offset_quadrature",
    }


def test_sampled_waveform_derivatives_match_the_closed_forms() -> None:
    plan = PhasePlan(BETA.numpy())
    sampled = SampledModulation(plan.phase_samples(512).numpy())
    torch.testing.assert_close(sampled.rate_samples(2048), plan.rate_samples(2048), rtol=0, atol=1e-9)
    torch.testing.assert_close(sampled.accel_samples(2048), plan.accel_samples(2048), rtol=0, atol=1e-6)
    torch.testing.assert_close(sampled.phase_samples(300), plan.phase_samples(300), rtol=0, atol=1e-12)


# --- plan files ---------------------------------------------------------------------------


def test_plan_file_round_trips_exactly(tmp_path) -> None:
    plan = PhasePlan(
        BETA.numpy(),
        name="learned",
        offset_rad=np.array([0.0, 0.1, 0.2, 0.3]),
        provenance={"run": "abc", "epoch": 160},
        limits=None,
    )
    path = plan.save(tmp_path / "plan.json")
    back = PhasePlan.load(path)
    np.testing.assert_array_equal(back.beta, plan.beta)
    np.testing.assert_array_equal(back.offset_rad, plan.offset_rad)
    assert (back.name, back.period_s, back.provenance) == (
        "learned",
        PERIOD_S,
        {"run": "abc", "epoch": 160},
    )


def test_plan_file_keeps_its_limits(tmp_path) -> None:
    from rotorloc.sim.limits import PhysicalLimits

    limits = PhysicalLimits(max_motor_rpm=2000.0)
    back = PhasePlan.load(PhasePlan(BETA.numpy(), limits=limits).save(tmp_path / "p.json"))
    assert back.limits == limits


def _valid_dict() -> dict:
    return PhasePlan(np.ones((4, 3))).to_dict()


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (lambda d: d.update(format="something"), "'format' must be 'rotorloc.phase_plan'"),
        (lambda d: d.update(version=7), "unsupported plan version 7"),
        (lambda d: d.pop("beta_rad_s"), "missing required key 'beta_rad_s'"),
        (lambda d: d.update(beta_rad_s=[[1.0, 2.0], [3.0]]), "rows have different lengths"),
        (lambda d: d.update(beta_rad_s=[[1.0, "x"]]), r"'beta_rad_s'\[0\]\[1\] must be a number"),
        (lambda d: d.update(beta_rad_s=[1.0, 2.0]), "must be a non-empty list of non-empty lists"),
        (lambda d: d.update(offset_rad=[0.0]), r"one entry per rotor, shape \(4,\)"),
        (lambda d: d.update(period_s=-1.0), "'period_s' must be a positive number"),
        (lambda d: d.update(betas=[]), "unknown keys \\['betas'\\]"),
        (lambda d: d.update(limits={"max_rpm": 3}), "unknown limit names \\['max_rpm'\\]"),
    ],
)
def test_malformed_plan_files_are_rejected_with_the_reason(tmp_path, mutate, message) -> None:
    data = _valid_dict()
    mutate(data)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(data))
    with pytest.raises(PlanFormatError, match=message):
        PhasePlan.load(path)


def test_plan_file_with_nan_or_broken_json_is_rejected(tmp_path) -> None:
    path = tmp_path / "nan.json"
    path.write_text(json.dumps(_valid_dict()).replace("1.0", "NaN", 1))
    with pytest.raises(PlanFormatError, match="non-finite number NaN"):
        PhasePlan.load(path)
    path.write_text("{not json")
    with pytest.raises(PlanFormatError, match="not valid JSON"):
        PhasePlan.load(path)
    with pytest.raises(FileNotFoundError, match="phase plan file not found"):
        PhasePlan.load(tmp_path / "missing.json")


def test_saving_a_non_finite_plan_is_refused(tmp_path) -> None:
    beta = np.zeros((4, 10))
    beta[1, 3] = np.nan
    with pytest.raises(ValueError, match="non-finite beta.*sim.governor.govern"):
        PhasePlan(beta).save(tmp_path / "x.json")


def test_plan_constructor_rejects_a_wrong_shape() -> None:
    with pytest.raises(ValueError, match=r"shape \(rotors, harmonics\)"):
        PhasePlan(np.zeros(10))


# --- command line -------------------------------------------------------------------------


def test_cli_plots_and_saves_a_preset(tmp_path, capsys) -> None:
    png, plan_file = tmp_path / "m.png", tmp_path / "slow.json"
    assert rotorloc_main(["sim", "modulation", "--preset", "slow_sine", "--save", str(plan_file)]) == 0
    assert rotorloc_main(["sim", "modulation", "--plan", str(plan_file), "--plot", str(png)]) == 0
    out = capsys.readouterr().out
    assert "slow_sine: peak |φ̇| 6.434 rad/s, peak |φ̈| 118.6 rad/s², feasible" in out
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    np.testing.assert_array_equal(PhasePlan.load(plan_file).beta, preset("slow_sine").beta)


def test_cli_reports_a_malformed_plan_as_an_error(tmp_path, capsys) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "rotorloc.phase_plan", "version": 1}')
    assert rotorloc_main(["sim", "modulation", "--plan", str(bad)]) == 2
    assert "missing required key 'beta_rad_s'" in capsys.readouterr().err
