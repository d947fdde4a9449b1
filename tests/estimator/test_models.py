"""Architectures: shapes, parameter/MAC counts against imunet.md, stem widening, head replacement."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from stability_nav.errors import DatasetError, ModelError
from stability_nav.estimator.models import (
    ARCHITECTURES,
    NormalizedModel,
    build_model,
    count_macs,
    count_params,
    replace_head,
    validate_windows,
    widen_stem,
)
from stability_nav.spec import WINDOW_SPEC


def _randomise_bn(model: nn.Module, seed: int = 0) -> nn.Module:
    """Give every BatchNorm non-trivial running statistics so eval mode is not an identity."""
    gen = torch.Generator().manual_seed(seed)
    for mod in model.modules():
        if isinstance(mod, nn.BatchNorm1d):
            mod.running_mean.copy_(torch.randn(mod.num_features, generator=gen) * 0.1)
            mod.running_var.copy_(torch.rand(mod.num_features, generator=gen) + 0.5)
    return model


@pytest.mark.parametrize("arch", sorted(ARCHITECTURES))
@pytest.mark.parametrize(("in_channels", "n_outputs"), [(8, 1), (6, 2)])
def test_output_shape_and_config(arch: str, in_channels: int, n_outputs: int) -> None:
    model = build_model(arch, in_channels, n_outputs).eval()
    out = model(torch.randn(3, in_channels, WINDOW_SPEC.length))
    assert out.shape == (3, n_outputs)
    rebuilt = build_model(arch, **model.config())
    assert count_params(rebuilt) == count_params(model)
    assert model.arch == arch


@pytest.mark.parametrize("arch", sorted(ARCHITECTURES))
def test_stability_output_is_bounded_and_velocity_is_not(arch: str) -> None:
    torch.manual_seed(0)
    x = torch.randn(16, 8, 200) * 50.0
    stab = build_model(arch, 8, 1).eval()
    with torch.no_grad():
        y = stab(x)
    assert stab.output_activation == "sigmoid"
    assert float(y.min()) >= 0.0 and float(y.max()) <= 1.0
    vel = build_model(arch, 6, 2).eval()
    assert vel.output_activation == "identity"
    with torch.no_grad():
        v = vel(x[:, :6])
    assert float(v.min()) < 0.0  # unbounded: a sigmoid would never go below 0


def test_imunet_layer_shapes() -> None:
    model = build_model("imunet", 8, 1).eval()
    with torch.no_grad():
        feat = model.body(model.stem(torch.zeros(2, 8, 200)))
    assert tuple(feat.shape) == (2, 1024, 4)
    assert model.head.in_features == 400 * 4 == 1600
    assert any(isinstance(m, nn.Dropout) and m.p == 0.5 for m in model.neck)


# imunet.md: 2024 model ~3.66 M params incl. the 2 x 1200 noise-block vectors and ~18.4 M MACs per 6x200
# window (k2 head conv, 2 outputs); 2022 variant ~1.50 M; RoNIN ResNet1D-18 4.63 M.
@pytest.mark.parametrize(
    ("arch", "in_channels", "n_outputs", "kwargs", "expected", "rel"),
    [
        ("imunet", 6, 2, {"head_kernel": 2}, 3.66e6 - 2400, 0.01),
        ("imunet", 8, 1, {}, 3.25e6, 0.01),  # adapted: k1 head conv, no noise block
        ("imunet2022", 6, 2, {}, 1.50e6, 0.02),
        ("resnet1d", 6, 2, {}, 4.63e6, 0.01),
    ],
)
def test_param_counts(
    arch: str, in_channels: int, n_outputs: int, kwargs: dict, expected: float, rel: float
) -> None:
    assert count_params(build_model(arch, in_channels, n_outputs, **kwargs)) == pytest.approx(
        expected, rel=rel
    )


def test_macs_of_original_imunet_layout() -> None:
    original = build_model("imunet", 6, 2, head_kernel=2)
    assert count_macs(original, (6, 200)) == pytest.approx(18.4e6, rel=0.01)
    adapted = build_model("imunet", 8, 1)
    # k1 head: 1024*400*4 MACs instead of 1024*400*2*3; stem: 8 instead of 6 channels.
    assert count_macs(adapted, (8, 200)) == pytest.approx(17.7e6, rel=0.01)


def test_count_macs_by_hand() -> None:
    model = nn.Sequential(
        nn.Conv1d(2, 3, 3), nn.Conv1d(3, 3, 3, groups=3, padding=1), nn.Flatten(), nn.Linear(24, 5)
    )
    # conv: 3 out ch * 8 positions * (2 in * 3 taps); depthwise: 3 * 8 * 3; linear: 24 * 5
    assert count_macs(model, (2, 10)) == 3 * 8 * 6 + 3 * 8 * 3 + 24 * 5


def test_widen_stem_with_zero_init_preserves_function() -> None:
    torch.manual_seed(1)
    model = _randomise_bn(build_model("imunet", 6, 2)).eval()
    x6 = torch.randn(4, 6, 200)
    with torch.no_grad():
        before = model(x6)
        widen_stem(model, 8, init_std=0.0)
        after = model(torch.cat([x6, torch.randn(4, 2, 200) * 10], dim=1))
    assert model.in_channels == 8 and model.stem[0].in_channels == 8
    torch.testing.assert_close(after, before)


def test_widen_stem_copies_weights_and_inits_new_channels_small() -> None:
    model = build_model("imunet2022", 6, 2)
    old = model.stem[0].weight.detach().clone()
    widen_stem(model, 8, init_std=1e-3, seed=3)
    w = model.stem[0].weight.detach()
    torch.testing.assert_close(w[:, :6], old, rtol=0, atol=0)
    new = w[:, 6:]
    assert 0 < float(new.abs().max()) < 1e-2
    again = widen_stem(build_model("imunet2022", 6, 2), 8, init_std=1e-3, seed=3).stem[0].weight[:, 6:]
    torch.testing.assert_close(again.detach(), new)
    assert model.stem[0].weight.requires_grad


def test_widen_stem_rejects_fewer_channels() -> None:
    with pytest.raises(ModelError, match="more channels than the current 8"):
        widen_stem(build_model("imunet", 8, 1), 6)


def test_replace_head_keeps_body_and_sets_sigmoid() -> None:
    model = build_model("imunet", 6, 2)
    body_before = {k: v.clone() for k, v in model.body.state_dict().items()}
    replace_head(model, 1)
    assert model.n_outputs == 1 and model.head.out_features == 1
    assert model.output_activation == "sigmoid" and isinstance(model.out_act, nn.Sigmoid)
    for k, v in model.body.state_dict().items():
        torch.testing.assert_close(v, body_before[k])
    assert model.eval()(torch.randn(2, 6, 200)).shape == (2, 1)
    assert build_model(arch="imunet", **model.config()).head.out_features == 1


def test_build_model_errors() -> None:
    with pytest.raises(ModelError, match="Unknown architecture 'imunet3'"):
        build_model("imunet3")
    with pytest.raises(ModelError, match="Bad arguments for architecture 'imunet'"):
        build_model("imunet", 8, 1, width=3)
    with pytest.raises(ModelError, match="Unknown output activation 'tanh'"):
        build_model("resnet1d", 8, 1, output_activation="tanh")


def test_normalized_model_applies_channel_normalisation() -> None:
    model = _randomise_bn(build_model("imunet2022")).eval()
    mean = np.arange(8, dtype=np.float32)
    std = np.linspace(0.5, 2.0, 8).astype(np.float32)
    x = torch.randn(3, 8, 200) * 3 + 9.81
    with torch.no_grad():
        expected = model((x - torch.from_numpy(mean)[None, :, None]) / torch.from_numpy(std)[None, :, None])
        torch.testing.assert_close(NormalizedModel(model, mean, std)(x), expected)


def test_validate_windows_messages() -> None:
    with pytest.raises(ModelError, match=r"shape \(N, 8, 200\).*found \(2, 6, 200\)"):
        validate_windows(np.zeros((2, 6, 200)), (8, 200))
    with pytest.raises(DatasetError, match=r"X_train must have shape"):
        validate_windows(np.zeros((8, 200)), (8, 200), DatasetError, "X_train")
    bad = np.zeros((3, 8, 200))
    bad[1, 2, 5] = np.nan
    with pytest.raises(ModelError, match="NaN/inf in 1 of 3 windows"):
        validate_windows(bad, (8, 200))
    with pytest.raises(ModelError, match="is empty"):
        validate_windows(np.zeros((0, 8, 200)), (8, 200))
    out = validate_windows(np.zeros((2, 8, 200), np.float64), (8, 200))
    assert out.dtype == np.float32 and out.flags.c_contiguous
