"""ONNX / TorchScript export: normalisation inside the graph, dynamic batch, outputs match PyTorch."""

from __future__ import annotations

import numpy as np
import onnx
import pytest
import torch
from torch import nn

from stability_nav.errors import ModelError
from stability_nav.estimator.export import INPUT_NAME, export_onnx, export_torchscript, onnx_session
from stability_nav.estimator.models import ARCHITECTURES, NormalizedModel, build_model
from stability_nav.estimator.runtime import StabilityEstimator

MEAN = np.array([0.0, 0.0, 0.0, 0.1, 0.0, 9.81, 1.0, 0.0], np.float32)
STD = np.array([0.2, 0.2, 0.1, 1.0, 1.0, 2.0, 0.4, 0.1], np.float32)
TOL = 1e-5

pytestmark = pytest.mark.filterwarnings("ignore:`torch.jit.load` is deprecated:DeprecationWarning")


def _model(arch: str, output_activation: str | None = None) -> nn.Module:
    torch.manual_seed(0)
    model = build_model(arch, 8, 1, output_activation=output_activation)
    with torch.no_grad():  # non-trivial BatchNorm running statistics
        for _ in range(3):
            model(torch.randn(16, 8, 200) * 2)
    return model.eval()


def _raw(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return (rng.normal(size=(n, 8, 200)) * STD[None, :, None] * 3 + MEAN[None, :, None]).astype(np.float32)


def _reference(module: nn.Module, x: np.ndarray) -> np.ndarray:
    with torch.no_grad():
        return module(torch.from_numpy(x)).numpy()


# "identity" compares the raw regression output, which the sigmoid would otherwise compress.
@pytest.mark.parametrize(
    ("arch", "activation"), [(arch, "identity") for arch in sorted(ARCHITECTURES)] + [("imunet", "sigmoid")]
)
def test_onnx_and_torchscript_match_pytorch(arch: str, activation: str, tmp_path) -> None:
    est = StabilityEstimator(_model(arch, activation), MEAN, STD)
    onnx_path = export_onnx(est, tmp_path / "m.onnx")
    ts_path = export_torchscript(est, tmp_path / "m.ts")
    session = onnx_session(onnx_path, num_threads=1)
    scripted = torch.jit.load(str(ts_path))
    for n, seed in ((1, 1), (7, 2)):  # dynamic batch axis
        x = _raw(n, seed)
        ref = _reference(est.module, x)
        got_onnx = session.run(None, {INPUT_NAME: x})[0]
        with torch.no_grad():
            got_ts = scripted(torch.from_numpy(x)).numpy()
        assert got_onnx.shape == got_ts.shape == (n, 1)
        assert np.abs(got_onnx - ref).max() <= TOL
        assert np.abs(got_ts - ref).max() <= TOL
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.onnx", "m.ts"]  # no temp files left


def test_exported_graph_contains_normalisation(tmp_path) -> None:
    model = _model("imunet2022", "identity")
    path = export_onnx(model, tmp_path / "bare.onnx", mean=MEAN, std=STD)
    graph = onnx.load(str(path)).graph
    assert graph.input[0].type.tensor_type.shape.dim[0].dim_param == "batch"
    ops = {node.op_type for node in graph.node}
    assert {"Sub", "Div"} <= ops
    x = _raw(3, 4)
    got = onnx_session(path, num_threads=1).run(None, {INPUT_NAME: x})[0]
    np.testing.assert_allclose(got, _reference(NormalizedModel(model, MEAN, STD), x), atol=TOL)
    assert np.abs(got - _reference(model, x)).max() > 100 * TOL  # raw input without normalisation differs


def test_export_errors(tmp_path) -> None:
    with pytest.raises(ModelError, match="needs its normalisation: pass mean= and std="):
        export_onnx(_model("imunet2022"), tmp_path / "x.onnx")
    with pytest.raises(ModelError, match="Cannot export 'str'"):
        export_torchscript("model.pt", tmp_path / "x.ts")
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize(("keep_velocity", "clamp"), [(True, False), (False, False), (True, True), (False, True)])
def test_fused_graph_equals_the_reference(keep_velocity: bool, clamp: bool, tmp_path) -> None:
    from stability_nav.estimator.export import FusedIMUNet, fused_module
    from stability_nav.estimator.transform import TransformedModel

    model = _model("imunet", "identity")
    keep = np.ones(8, np.float32) if keep_velocity else np.array([1, 1, 1, 1, 1, 1, 0, 0], np.float32)
    bounds = (MEAN - STD, MEAN + STD) if clamp else (None, None)  # zeroed vx (0) lies below its bound 0.6
    ref = TransformedModel(model, MEAN, STD, keep, *bounds).eval()
    fused = fused_module(ref)
    assert isinstance(fused, FusedIMUNet)
    x = _raw(5, 7)
    assert np.abs(_reference(fused, x) - _reference(ref, x)).max() <= TOL
    path = export_onnx(ref, tmp_path / "fused.onnx", fused=True)
    ops = {node.op_type for node in onnx.load(str(path)).graph.node}
    assert "MatMul" in ops and "Conv" not in ops and "Elu" not in ops and "BatchNormalization" not in ops
    got = onnx_session(path, num_threads=1).run(None, {INPUT_NAME: x})[0]
    assert got.shape == (5, 1) and np.abs(got - _reference(ref, x)).max() <= TOL
    other = NormalizedModel(_model("imunet2022"), MEAN, STD).eval()
    assert fused_module(other) is other  # architectures without a fused form export as they are


def test_fused_graph_of_an_ensemble_fuses_every_member(tmp_path) -> None:
    from stability_nav.estimator.export import FusedIMUNet, fused_module
    from stability_nav.estimator.models import MeanEnsemble

    members = [NormalizedModel(_model("imunet"), MEAN, STD * s).eval() for s in (1.0, 2.0)]
    ref = NormalizedModel(MeanEnsemble(members), np.zeros(8), np.ones(8)).eval()
    fused = fused_module(ref)
    assert all(isinstance(m, FusedIMUNet) for m in fused.model.members)
    x = _raw(6, 3)
    expected = np.mean([np.clip(_reference(m, x), 0, 1) for m in members], axis=0)
    assert np.abs(_reference(fused, x) - expected).max() <= TOL
    path = export_onnx(ref, tmp_path / "ensemble.onnx", fused=True)
    got = onnx_session(path, num_threads=1).run(None, {INPUT_NAME: x})[0]
    assert got.shape == (6, 1) and np.abs(got - expected).max() <= TOL


def test_torchscript_of_an_ensemble_of_clamped_members(tmp_path) -> None:
    """The shipped default's form: an ensemble whose members clamp their inputs; TorchScript and ONNX alike."""
    from stability_nav.estimator.models import MeanEnsemble
    from stability_nav.estimator.transform import TransformedModel

    keep = np.ones(8, np.float32)
    members = [TransformedModel(_model("imunet"), MEAN, STD * s, keep, MEAN - STD, MEAN + STD).eval() for s in (1, 2)]
    ref = NormalizedModel(MeanEnsemble(members), np.zeros(8), np.ones(8)).eval()
    x = _raw(4, 5)
    x[:, 5] *= 4.0  # far beyond the clamp
    expected = _reference(ref, x)
    assert np.abs(expected - _reference(ref, np.clip(x, (MEAN - STD)[:, None], (MEAN + STD)[:, None]))).max() < 1e-6
    scripted = torch.jit.load(str(export_torchscript(ref, tmp_path / "ensemble.ts")))
    np.testing.assert_allclose(scripted(torch.from_numpy(x)).detach().numpy(), expected, atol=TOL)
    got = onnx_session(export_onnx(ref, tmp_path / "e.onnx", fused=True), num_threads=1).run(None, {INPUT_NAME: x})[0]
    np.testing.assert_allclose(got, expected, atol=TOL)
