"""The neural localizer: shapes, parameter counts, configs, input errors (paper §IV-A)."""

from __future__ import annotations

import math

import pytest
import torch
from rotorloc.models.neural.config import (
    NET_PRESETS,
    NetConfig,
    load_train_config,
    train_config_from_dict,
)
from rotorloc.models.neural.network import Localizer, count_parameters, stft_features, stft_shape


def test_paper_network_has_the_papers_widths_and_34_million_parameters():
    """Paper §VIII-A: Conv3d → 1024 channels, a 3-layer encoder with a 1024 hidden dimension."""
    cfg = NET_PRESETS["paper"]
    assert cfg.d_model == cfg.ff_dim == 1024 and cfg.fusion_layers == 3 and cfg.conv_kernel == (3, 3, 2)
    n = count_parameters(Localizer(cfg))
    assert 34.3e6 < n < 34.5e6, n  # 34,402,584 (a feed-forward width of 1280 gives 37.5 M)


def test_small_network_is_under_two_million_parameters_and_20_mb():
    n = count_parameters(Localizer(NET_PRESETS["small"]))
    assert 0.3e6 < n < 2e6
    assert 4 * n < 20e6  # float32 weights fit the 20 MB shipping limit


def test_stft_harmonics_land_on_their_bins():
    # n_fft = 128 samples = one revolution: the blade-pass harmonic (2 per rev) is bin 2.
    cfg = NET_PRESETS["small"]
    t = torch.arange(1025, dtype=torch.float32)
    x = torch.cos(2 * math.pi * 2 * t / 128)[None, None, :]  # (1, 1, T)
    feats = stft_features(x, cfg)  # (1, 3, F, frames, 1)
    assert feats.shape == (1, 3, *stft_shape(cfg, 1025), 1)
    mag = feats[0, 0, :, 5, 0]
    assert int(mag.argmax()) == 2


def test_token_counts_follow_the_conv3d_stride():
    cfg = NET_PRESETS["paper"]
    model = Localizer(cfg)
    bins, frames = stft_shape(cfg, 1025)
    assert (bins, frames) == (201, 11)  # n_fft 400, hop 100 (the authors' code)
    assert model.signal_branch.n_tokens == (201 // 3) * (11 // 3) * (8 // 2)
    assert model.phase_branch.n_tokens == (201 // 3) * (11 // 3) * (4 // 2)


def test_forward_shapes_and_gradient_reaches_phases():
    model = Localizer(NET_PRESETS["tiny"])
    sig = torch.randn(3, 8, 1025)
    ph = (0.1 * torch.randn(3, 4, 1024)).requires_grad_()
    out = model(sig, ph, torch.rand(3))
    assert out.shape == (3, 2)
    out.sum().backward()
    assert ph.grad is not None and ph.grad.abs().sum() > 0


def test_output_is_invariant_to_signal_gain():
    model = Localizer(NET_PRESETS["tiny"]).eval()
    sig, ph, az = torch.randn(2, 8, 1025), torch.zeros(2, 4, 1024), torch.rand(2)
    with torch.no_grad():
        louder = model(7.0 * sig, ph, az)
        torch.testing.assert_close(model(sig, ph, az), louder, rtol=1e-4, atol=1e-5)


def test_azimuth_changes_the_output():
    model = Localizer(NET_PRESETS["tiny"]).eval()
    sig, ph = torch.randn(1, 8, 1025), torch.zeros(1, 4, 1024)
    with torch.no_grad():
        east, other = model(sig, ph, torch.tensor([0.0])), model(sig, ph, torch.tensor([2.0]))
    assert not torch.allclose(east, other)


def test_relative_units_round_trip():
    model = Localizer(NetConfig(origin_m=(0.93, 0.93), span_m=3.14))
    p = torch.tensor([[0.93, 4.07], [2.5, 2.5]])
    torch.testing.assert_close(model.to_metres(model.to_relative(p)), p)
    torch.testing.assert_close(model.to_relative(p)[0], torch.tensor([0.0, 1.0]))


def test_wrong_input_shape_is_a_clear_error():
    model = Localizer(NET_PRESETS["tiny"])
    with pytest.raises(ValueError, match=r"signals must be \(B, 8, 1025\)"):
        model(torch.randn(2, 4, 1025), torch.zeros(2, 4, 1024), torch.zeros(2))
    with pytest.raises(ValueError, match=r"phases must be \(B, 4, 1024\)"):
        model(torch.randn(2, 8, 1025), torch.zeros(2, 4, 1000), torch.zeros(2))


def test_shipped_configs_load(tmp_path):
    for name in ("small", "small-noisy", "paper", "paper-noisy", "tiny"):
        cfg = load_train_config(f"configs/train/{name}.toml")
        assert cfg.name == name
    noisy = load_train_config("configs/train/small-noisy.toml")
    assert noisy.sensor_snr_db == (15.0, 35.0) and noisy.phase_snr_db == (15.0, 24.0)
    assert load_train_config("configs/train/paper.toml").total_epochs == 160
    fixed = load_train_config("configs/train/small-fixed.toml")
    assert fixed.rotor_cycle_epochs == fixed.joint_epochs == 0
    small = load_train_config("configs/train/small.toml")
    for m in ("constant", "slow_sine", "fast_sine", "gradual_frequency", "offset"):
        cfg = load_train_config(f"configs/train/fig6/small-fixed-{m}.toml")
        assert cfg.init_modulation == m and cfg.name == f"small-fixed-{m}"
        # Fig. 6: the same budget as the learned entry (small stopped at this epoch)
        assert cfg.total_epochs * cfg.steps_per_epoch == 12 * small.steps_per_epoch
        assert cfg.net == small.net and cfg.random_rotor_offsets == small.random_rotor_offsets
    learned = load_train_config("configs/train/fig6/small-learned-gradual_frequency.toml")
    assert learned.total_epochs * learned.steps_per_epoch == 12 * small.steps_per_epoch
    assert learned.joint_epochs > 0 and learned.init_modulation == "gradual_frequency"
    fixed_gf = load_train_config("configs/train/fig6/small-fixed-gradual_frequency.toml")
    same = ("seed", "batch_size", "steps_per_epoch", "network_lr", "net", "rotor_offset_spread_rad")
    assert all(getattr(learned, k) == getattr(fixed_gf, k) for k in same)


def test_config_errors_name_the_key(tmp_path):
    with pytest.raises(ValueError, match="unknown key.*'batchsize'"):
        train_config_from_dict({"batchsize": 3})
    with pytest.raises(ValueError, match="unknown net preset 'huge'"):
        train_config_from_dict({"net": {"preset": "huge"}})
    bad = tmp_path / "bad.toml"
    bad.write_text("name = \n")
    with pytest.raises(ValueError, match="not valid TOML"):
        load_train_config(bad)


def test_running_standardizer_learns_statistics_in_training_only():
    from rotorloc.models.neural.network import RunningStandardizer

    std = RunningStandardizer((3,))
    x = torch.tensor([[1.0, 10.0, -5.0], [3.0, 30.0, -5.0]])
    out = std(x)  # first batch: statistics taken whole
    torch.testing.assert_close(std.mean, torch.tensor([2.0, 20.0, -5.0]))
    torch.testing.assert_close(out[:, 0], torch.tensor([-1.0, 1.0]), atol=1e-3, rtol=0)
    assert float(out[:, 2].abs().max()) == 0.0  # constant inputs: floored, not divided by 0
    std.eval()
    before = std.mean.clone()
    std(x + 100.0)
    torch.testing.assert_close(std.mean, before)


def test_initial_plan_from_a_plan_file_equals_the_preset_it_holds(tmp_path):
    from rotorloc.models.neural.plan_param import initial_plan
    from rotorloc.sim.presets import preset

    path = preset("offset").save(tmp_path / "offset.json")
    beta, offset = initial_plan(f"plan:{path}", 4, 10)
    ref_beta, ref_offset = initial_plan("offset", 4, 10)
    torch.testing.assert_close(torch.as_tensor(beta), torch.as_tensor(ref_beta))
    torch.testing.assert_close(torch.as_tensor(offset), torch.as_tensor(ref_offset))
    assert abs(offset).max() > 1.0  # offset's r·90° constants came through the file
    with pytest.raises(FileNotFoundError, match="not found"):
        initial_plan(f"plan:{tmp_path / 'missing.json'}", 4, 10)
