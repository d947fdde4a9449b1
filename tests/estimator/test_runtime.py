"""Checkpoints (round trip, validation) and the runtime estimator (batch and streaming prediction)."""

from __future__ import annotations

import copy
import dataclasses
import functools
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from stability_nav import __version__
from stability_nav.errors import ModelError
from stability_nav.estimator import runtime
from stability_nav.estimator.checkpoint import (
    CHECKPOINT_SCHEMA,
    PRETRAIN_SPEC,
    checkpoint_from_model,
    load_checkpoint,
    save_checkpoint,
)
from stability_nav.estimator.models import build_model
from stability_nav.estimator.runtime import StabilityEstimator, load_default
from stability_nav.estimator.transform import NO_VELOCITY, InputTransform
from stability_nav.spec import CHANNELS, WINDOW_SPEC
from stability_nav.terrain import TERRAIN_NAMES

MEAN = np.array([0.0, 0.0, 0.0, 0.1, 0.0, 9.81, 1.0, 0.0], np.float32)
STD = np.array([0.2, 0.2, 0.1, 1.0, 1.0, 2.0, 0.4, 0.1], np.float32)


def _model(arch: str = "imunet2022", seed: int = 0, in_channels: int = 8, n_outputs: int = 1) -> nn.Module:
    return copy.deepcopy(_cached_model(arch, seed, in_channels, n_outputs))


@functools.lru_cache(maxsize=4)
def _cached_model(arch: str, seed: int, in_channels: int, n_outputs: int) -> nn.Module:
    torch.manual_seed(seed)
    model = build_model(arch, in_channels, n_outputs)
    with torch.no_grad():  # a few train-mode passes give the BatchNorms non-trivial running statistics
        for _ in range(3):
            model(torch.randn(16, in_channels, 200) * 2)
    return model.eval()


def _raw(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return (rng.normal(size=(n, 8, 200)) * STD[None, :, None] * 3 + MEAN[None, :, None]).astype(np.float32)


@pytest.fixture(scope="module")
def ckpt_path(tmp_path_factory):
    ckpt = checkpoint_from_model(
        _model(),
        MEAN,
        STD,
        c3_max=37.5,
        training_data={"n": np.int64(64)},
        metrics={"test_mse": np.float32(0.01)},
    )
    return save_checkpoint(tmp_path_factory.mktemp("ckpt") / "model.pt", ckpt)


# ----------------------------------------------------------------------------------------- checkpoints


def test_checkpoint_round_trip(ckpt_path) -> None:
    raw = torch.load(ckpt_path, weights_only=True)  # plain types only
    assert raw["schema_version"] == CHECKPOINT_SCHEMA and raw["package_version"] == __version__
    assert raw["window_spec"] == WINDOW_SPEC.to_dict()
    ckpt = load_checkpoint(ckpt_path)
    assert ckpt.arch == "imunet2022" and ckpt.spec == WINDOW_SPEC and ckpt.c3_max == 37.5
    np.testing.assert_allclose(ckpt.mean, MEAN)
    np.testing.assert_allclose(ckpt.std, STD)
    assert ckpt.training_data == {"n": 64} and ckpt.metrics["test_mse"] == pytest.approx(0.01)
    x = torch.from_numpy(_raw(2))
    with torch.no_grad():
        torch.testing.assert_close(ckpt.build_model()(x), _model()(x))
    assert [p.name for p in ckpt_path.parent.iterdir()] == ["model.pt"]  # no temp file left behind


def _resave(path, tmp_path, **changes):
    raw = torch.load(path, weights_only=True)
    raw.update(changes)
    out = tmp_path / "changed.pt"
    torch.save(raw, out)
    return out


def test_checkpoint_mismatches_are_model_errors(ckpt_path, tmp_path) -> None:
    with pytest.raises(ModelError, match=r"trained on channels \[.*'vy'\], expected \['gyro_x'"):
        load_checkpoint(ckpt_path, expected_spec=PRETRAIN_SPEC)
    other_rate = dataclasses.replace(WINDOW_SPEC, rate_hz=100.0)
    with pytest.raises(ModelError, match="expects windows of 200 samples at 200.0 Hz, expected 200 at 100.0 Hz"):
        load_checkpoint(ckpt_path, expected_spec=other_rate)
    with pytest.raises(ModelError, match="holds architecture 'imunet2022', expected 'imunet'"):
        load_checkpoint(ckpt_path, expected_arch="imunet")
    with pytest.raises(ModelError, match=r"has schema 99, expected one of \[1, 2, 3, 4\]"):
        load_checkpoint(_resave(ckpt_path, tmp_path, schema_version=99))
    with pytest.raises(ModelError, match="architecture 'transformer'"):
        load_checkpoint(_resave(ckpt_path, tmp_path, architecture={"name": "transformer", "kwargs": {}}))
    swapped = {**WINDOW_SPEC.to_dict(), "channels": list(reversed(CHANNELS))}
    with pytest.raises(ModelError, match="trained on channels"):
        load_checkpoint(_resave(ckpt_path, tmp_path, window_spec=swapped))


def test_checkpoint_weights_that_do_not_fit(ckpt_path, tmp_path) -> None:
    raw = torch.load(ckpt_path, weights_only=True)
    raw["state_dict"].pop("head.weight")
    path = tmp_path / "bad_state.pt"
    torch.save(raw, path)
    with pytest.raises(ModelError, match="weights do not fit architecture 'imunet2022'"):
        load_checkpoint(path).build_model()


def test_corrupt_and_foreign_files(tmp_path) -> None:
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"\x00not a torch file at all")
    with pytest.raises(ModelError, match="is not a readable stability-nav checkpoint"):
        load_checkpoint(garbage)
    foreign = tmp_path / "foreign.pt"
    torch.save({"state_dict": {}}, foreign)
    with pytest.raises(ModelError, match="is not a stability-nav checkpoint"):
        load_checkpoint(foreign)
    with pytest.raises(ModelError, match="does not exist"):
        load_checkpoint(tmp_path / "missing.pt")


def test_save_rejects_inconsistent_normalisation(tmp_path) -> None:
    with pytest.raises(ModelError, match=r"normalisation mean has shape \(6,\), expected \(8,\)"):
        save_checkpoint(tmp_path / "x.pt", checkpoint_from_model(_model(), MEAN[:6], STD, spec=WINDOW_SPEC))
    with pytest.raises(ModelError, match="must be finite and > 0"):
        save_checkpoint(tmp_path / "x.pt", checkpoint_from_model(_model(), MEAN, STD * 0))
    assert not list(tmp_path.iterdir())


def test_pretrain_checkpoint_uses_imu_spec(tmp_path) -> None:
    ckpt = checkpoint_from_model(_model(in_channels=6, n_outputs=2), MEAN[:6], STD[:6], task="velocity")
    assert ckpt.spec == PRETRAIN_SPEC
    path = save_checkpoint(tmp_path / "pre.pt", ckpt)
    assert load_checkpoint(path, expected_spec=PRETRAIN_SPEC).task == "velocity"
    with pytest.raises(ModelError, match="trained for task 'velocity', expected 'stability'"):
        StabilityEstimator.from_checkpoint(path)


# ----------------------------------------------------------------------------------------- estimator


@pytest.fixture(scope="module")
def est(ckpt_path) -> StabilityEstimator:
    return StabilityEstimator.from_checkpoint(ckpt_path)


def test_predict_matches_manual_normalisation(est) -> None:
    x = _raw(5)
    scores = est.predict(x)
    assert scores.shape == (5,) and scores.dtype == np.float32
    assert float(scores.min()) >= 0.0 and float(scores.max()) <= 1.0
    norm = (x - MEAN[None, :, None]) / STD[None, :, None]
    with torch.no_grad():
        expected = _model()(torch.from_numpy(norm))[:, 0].numpy()
    np.testing.assert_allclose(scores, expected, atol=1e-6)
    assert est.predict_one(x[2]) == pytest.approx(float(scores[2]), abs=1e-6)
    assert est.c3_max == 37.5


def test_predict_is_independent_of_batching(ckpt_path) -> None:
    x = _raw(7, seed=3)
    small = StabilityEstimator.from_checkpoint(ckpt_path, batch_size=3).predict(x)
    np.testing.assert_allclose(small, StabilityEstimator.from_checkpoint(ckpt_path).predict(x), atol=1e-6)


def test_predict_input_errors(est) -> None:
    with pytest.raises(ModelError, match=r"shape \(N, 8, 200\).*found \(4, 6, 200\)"):
        est.predict(np.zeros((4, 6, 200)))
    with pytest.raises(ModelError, match=r"found \(4, 200, 8\)"):
        est.predict(np.zeros((4, 200, 8)))
    bad = _raw(3)
    bad[0, 6, 10] = np.inf
    with pytest.raises(ModelError, match="NaN/inf"):
        est.predict(bad)
    with pytest.raises(ModelError, match=r"window must have shape \(8, 200\)"):
        est.predict_one(np.zeros((1, 8, 200)))


def test_streaming_predicts_every_hop_on_the_latest_window(est) -> None:
    samples = _raw(3, seed=5).transpose(0, 2, 1).reshape(-1, 8)  # (600, 8) in time order
    stream = est.stream(hop=50)
    out = [stream.push(s) for s in samples[:260]]
    assert all(v is None for v in out[:199]) and out[199] is not None
    assert out[199] == pytest.approx(float(est.predict(samples[None, :200].transpose(0, 2, 1))[0]), abs=1e-6)
    assert out[200] == out[248] == out[199]  # held until the next hop
    assert out[249] == pytest.approx(float(est.predict(samples[None, 50:250].transpose(0, 2, 1))[0]), abs=1e-6)
    assert stream.n_samples == 260


@pytest.mark.parametrize("chunk", [1, 7, 200, 333])
def test_push_batch_equals_repeated_push(est, chunk: int) -> None:
    samples = _raw(3, seed=6).transpose(0, 2, 1).reshape(-1, 8)
    single = est.stream(hop=25)
    batched = est.stream(hop=25)
    for i in range(0, len(samples), chunk):
        for s in samples[i : i + chunk]:
            expected = single.push(s)
        got = batched.push_batch(samples[i : i + chunk])
        assert got == expected or got == pytest.approx(expected, abs=1e-6)
    assert batched.latest == pytest.approx(float(est.predict(samples[None, -200:].transpose(0, 2, 1))[0]), abs=1e-6)


def test_streaming_errors_and_reset(est) -> None:
    stream = est.stream(hop=10)
    with pytest.raises(ModelError, match=r"sample must have shape \(8,\).*found \(6,\)"):
        stream.push(np.zeros(6))
    with pytest.raises(ModelError, match=r"samples must have shape \(k, 8\)"):
        stream.push_batch(np.zeros((5, 7)))
    with pytest.raises(ModelError, match="NaN/inf"):
        stream.push_batch(np.full((2, 8), np.nan))
    stream.push_batch(np.zeros((250, 8)))
    assert stream.latest is not None
    stream.reset()
    assert stream.latest is None and stream.n_samples == 0 and stream.push(np.zeros(8)) is None


def test_estimator_needs_one_output() -> None:
    with pytest.raises(ModelError, match="needs a 1-output model, got n_outputs=2"):
        StabilityEstimator(build_model("imunet2022", 8, 2), MEAN, STD)


def test_set_num_threads(ckpt_path) -> None:
    before = torch.get_num_threads()
    try:
        StabilityEstimator.from_checkpoint(ckpt_path, num_threads=1)
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(before)


def test_load_default_without_weights(monkeypatch) -> None:
    monkeypatch.setattr(runtime, "DEFAULT_WEIGHTS", "weights/not_trained_yet.pt")
    with pytest.raises(ModelError, match="No default weights .*not_trained_yet.pt.*have not been trained yet"):
        load_default()


def test_checkpoint_metadata_must_be_plain_types(tmp_path) -> None:
    ckpt = checkpoint_from_model(_model(), MEAN, STD, training_data={"when": object()})
    with pytest.raises(ModelError, match="not a plain type .*type object is not JSON serialisable"):
        save_checkpoint(tmp_path / "m.pt", ckpt)


def test_default_weights_path_is_the_shipped_file_every_lookup_uses() -> None:
    path = runtime.default_weights_path()
    assert path.is_file() and path == Path(runtime.__file__).parent / runtime.DEFAULT_WEIGHTS
    assert runtime.resolve_estimator("default").checkpoint.metrics == load_default().checkpoint.metrics


def test_shipped_default_estimator_loads_and_predicts() -> None:
    """The committed weights: the paper spec, a C3_max, scores in [0, 1] that rise with vibration."""
    est = load_default(num_threads=1)
    assert est.checkpoint.spec == WINDOW_SPEC and est.c3_max and est.c3_max > 0
    # shipped by experiments/generalisation/run.py --install-default: trained on every terrain class
    assert est.checkpoint.training_data.get("train_terrains") == sorted(TERRAIN_NAMES)
    rng = np.random.default_rng(0)
    calm = np.zeros((16, 8, 200), np.float32)
    calm[:, 5] = 9.81
    calm[:, 6] = 1.0
    rough = calm.copy()
    rough[:, 5] += rng.normal(0, 3.0, (16, 200)).astype(np.float32)  # m/s^2 of vertical shaking
    rough[:, :3] += rng.normal(0, 0.5, (16, 3, 200)).astype(np.float32)
    s_calm, s_rough = est.predict(calm), est.predict(rough)
    assert np.all((s_calm >= 0) & (s_calm <= 1)) and s_rough.mean() > s_calm.mean()


# ------------------------------------------------------------------------- the checkpoint's input transform


def _reference_scores(path, x: np.ndarray, transform: InputTransform) -> np.ndarray:
    """The checkpoint's network on ``transform``-ed, normalised windows (what training showed it)."""
    ckpt = load_checkpoint(path)
    z = (transform.apply(x) - ckpt.mean[None, :, None]) / ckpt.std[None, :, None]
    with torch.no_grad():
        return ckpt.build_model()(torch.from_numpy(z.astype(np.float32)))[:, 0].numpy()


@pytest.fixture(scope="module")
def no_velocity_path(tmp_path_factory):
    ckpt = checkpoint_from_model(_model(), MEAN, STD, input_transform=NO_VELOCITY, c3_max=2.0)
    return save_checkpoint(tmp_path_factory.mktemp("ablation") / "no_velocity.pt", ckpt)


def test_input_transform_round_trips_and_old_files_read_as_identity(no_velocity_path, ckpt_path, tmp_path) -> None:
    assert load_checkpoint(no_velocity_path).input_transform == NO_VELOCITY
    raw = torch.load(no_velocity_path, weights_only=True)
    assert raw["input_transform"] == {
        "zero_channels": ["vx", "vy"],
        "velocity_source": None,
        "clip_low": None,
        "clip_high": None,
    }
    del raw["input_transform"]
    raw["schema_version"] = 1  # a file written before the field existed
    old = tmp_path / "schema1.pt"
    torch.save(raw, old)
    assert load_checkpoint(old).input_transform == InputTransform() and InputTransform().is_identity
    bad = _resave(ckpt_path, tmp_path, input_transform={"zero_channels": ["speed"], "velocity_source": None})
    with pytest.raises(ModelError, match=r"zeroes channels \['speed'\] that the window spec lacks"):
        load_checkpoint(bad)


#: A clamp at the mean +- 2 std of each channel (the raw test windows reach +- 9 std).
CLAMP = InputTransform(clip_low=tuple((MEAN - 2 * STD).tolist()), clip_high=tuple((MEAN + 2 * STD).tolist()))


def test_clamped_checkpoint_scores_out_of_range_windows_at_the_bound(tmp_path) -> None:
    """A window beyond the training range scores as if it stopped at the range (the run-time clamp)."""
    path = save_checkpoint(
        tmp_path / "clamp.pt", checkpoint_from_model(_model("imunet"), MEAN, STD, input_transform=CLAMP)
    )
    assert load_checkpoint(path).input_transform == CLAMP and not CLAMP.is_identity and CLAMP.clips
    est = StabilityEstimator.from_checkpoint(path, backend="torch")
    x = _raw(6, seed=13)
    expected = _reference_scores(path, x, CLAMP)
    assert np.abs(expected - _reference_scores(path, x, InputTransform())).max() > 1e-3  # the clamp matters here
    np.testing.assert_allclose(est.predict(x), expected, atol=1e-6)
    low, high = CLAMP.clip_bounds()
    wild = x.copy()
    wild[:, 3:6] *= 10.0  # accelerations far beyond anything trained on
    np.testing.assert_allclose(est.predict(wild), est.predict(np.clip(wild, low[:, None], high[:, None])), atol=1e-6)
    raw = torch.load(path, weights_only=True)
    for key in ("clip_low", "clip_high"):
        del raw["input_transform"][key]
    raw["schema_version"] = 3  # a file written before the clamp existed
    torch.save(raw, tmp_path / "schema3.pt")
    assert not load_checkpoint(tmp_path / "schema3.pt").input_transform.clips


@pytest.mark.parametrize(
    ("low", "high", "match"),
    [
        (MEAN[:6].tolist(), (MEAN[:6] + 1).tolist(), "have 6 and 6 values for a window spec of 8 channels"),
        ((MEAN + 1).tolist(), MEAN.tolist(), "must be finite with low <= high"),
        ([float("nan")] * 8, MEAN.tolist(), "must be finite with low <= high"),
    ],
)
def test_inconsistent_clamp_bounds_are_model_errors(ckpt_path, tmp_path, low, high, match) -> None:
    transform = {"zero_channels": [], "velocity_source": None, "clip_low": low, "clip_high": high}
    with pytest.raises(ModelError, match=match):
        load_checkpoint(_resave(ckpt_path, tmp_path, input_transform=transform))


def test_no_velocity_checkpoint_scores_raw_windows_as_trained(no_velocity_path) -> None:
    """predict, predict_one and the stream apply the checkpoint's ablation themselves."""
    est = StabilityEstimator.from_checkpoint(no_velocity_path)
    x = _raw(6, seed=11)
    expected = _reference_scores(no_velocity_path, x, NO_VELOCITY)
    assert np.abs(expected - _reference_scores(no_velocity_path, x, InputTransform())).max() > 1e-3
    np.testing.assert_allclose(est.predict(x), expected, atol=1e-6)
    assert est.predict_one(x[4]) == pytest.approx(float(expected[4]), abs=1e-6)
    stream = est.stream(hop=200)
    assert stream.push_batch(x[1].T) == pytest.approx(float(expected[1]), abs=1e-6)
    assert est.input_transform == NO_VELOCITY


def test_training_with_zeroed_velocity_records_it_in_the_checkpoint(tmp_path) -> None:
    """The protocol's ablation lands in the checkpoint, so scoring raw windows needs no re-application."""
    from stability_nav.estimator import protocol
    from stability_nav.estimator.labels.dataset import Dataset
    from stability_nav.estimator.train import TrainConfig

    n = 16
    x = _raw(n, seed=12)
    ds = Dataset(
        X=x,
        y=np.linspace(0.1, 0.9, n, dtype=np.float32),
        c3=np.linspace(0.1, 0.9, n),
        coverage=np.ones(n),
        terrain=np.array(["dirt"] * n),
        speed=np.ones(n),
        run_id=np.array(["r0"] * n),
        t_start_ns=np.arange(n, dtype=np.int64),
        t_end_ns=np.arange(n, dtype=np.int64) + 1,
        pose=np.zeros((n, 3)),
        c3_max=1.0,
        metadata={"velocity_source": "odom"},
    )
    parts = protocol.Split(train=ds, val=ds, test=ds, balance_summary="")
    cfg = protocol.ProtocolConfig(train=TrainConfig(epochs=1, batch_size=8, num_threads=1))
    res = protocol.train_estimator(parts, cfg, None, zero_velocity=True, arch="imunet2022")
    path = save_checkpoint(tmp_path / "abl.pt", res.to_checkpoint(c3_max=1.0))
    assert load_checkpoint(path).input_transform == InputTransform(("vx", "vy"), "odom")
    est = StabilityEstimator.from_checkpoint(path)
    np.testing.assert_allclose(est.predict(x), est.predict(protocol.without_velocity(x)), atol=1e-6)
    np.testing.assert_allclose(est.predict(x), _reference_scores(path, x, NO_VELOCITY), atol=1e-6)
    plain = protocol.train_estimator(parts, cfg, None, arch="imunet2022").to_checkpoint()
    assert plain.input_transform == InputTransform(velocity_source="odom")
    clip_cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, input_clip_percentile=100.0))
    clamped = protocol.train_estimator(parts, clip_cfg, None, zero_velocity=True, arch="imunet2022").input_transform
    low, high = clamped.clip_bounds()  # the training windows' range, after zeroing vx, vy
    np.testing.assert_allclose(low, np.r_[x[:, :6].min(axis=(0, 2)), 0, 0], rtol=1e-6)
    np.testing.assert_allclose(high, np.r_[x[:, :6].max(axis=(0, 2)), 0, 0], rtol=1e-6)
    assert clamped.zero_channels == ("vx", "vy")


# ----------------------------------------------------------------------------------------- package API


def test_package_names_its_public_api_lazily() -> None:
    import subprocess
    import sys

    import stability_nav.estimator as pkg

    assert pkg.load_default is load_default and pkg.StabilityEstimator is StabilityEstimator
    assert {"Checkpoint", "InputTransform", "StreamingEstimator", "export_onnx"} <= set(pkg.__all__)
    with pytest.raises(AttributeError, match="has no attribute 'nope'"):
        pkg.nope  # noqa: B018
    code = "import sys, stability_nav.estimator; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"  # the package import itself stays light (the CLI relies on it)


# ----------------------------------------------------------------------------------------- back ends


@pytest.mark.parametrize(
    ("arch", "transform"),
    [
        ("imunet", NO_VELOCITY),
        ("imunet", None),
        ("imunet2022", None),
        ("imunet", CLAMP),
        ("imunet", dataclasses.replace(CLAMP, zero_channels=("vx", "vy"))),
    ],
)
def test_onnx_backend_gives_the_torch_scores(arch: str, transform, tmp_path) -> None:
    ckpt = checkpoint_from_model(_model(arch), MEAN, STD, input_transform=transform or InputTransform())
    path = save_checkpoint(tmp_path / "m.pt", ckpt)
    x = _raw(9, seed=21)
    ref = StabilityEstimator.from_checkpoint(path, backend="torch")
    fast = StabilityEstimator.from_checkpoint(path, backend="onnx", num_threads=1)
    assert ref.backend == "torch" and fast.backend == "onnx"
    for batch in (x[:1], x[:8], x):
        np.testing.assert_allclose(fast.predict(batch), ref.predict(batch), atol=1e-5, rtol=0)
    assert fast.stream(hop=200).push_batch(x[3].T) == pytest.approx(float(ref.predict(x[3:4])[0]), abs=1e-5)


def test_onnx_export_is_cached_per_checkpoint_file(ckpt_path) -> None:
    runtime._cached_onnx.cache_clear()
    for _ in range(2):
        StabilityEstimator.from_checkpoint(ckpt_path, backend="onnx").predict(_raw(1))
    info = runtime._cached_onnx.cache_info()
    assert (info.misses, info.hits) == (1, 1)


def test_int8_backend_stores_int8_weights_and_stays_close_to_the_float_scores() -> None:
    from stability_nav.estimator import export

    fp32 = load_default(backend="onnx", num_threads=1)
    int8 = load_default(backend="onnx-int8", num_threads=1)
    assert int8.backend == "onnx-int8"
    from stability_nav.envs.drives import DriveConfig, run_drive
    from stability_nav.estimator.labels.windows import make_windows
    from stability_nav.terrain import TERRAIN_CLASSES

    drive = DriveConfig.constant(TERRAIN_CLASSES["dirt_rocks"], 1.5, 0.25, 5.0, seed=0)
    x = make_windows(run_drive(drive).recording(), velocity_source="odom").X  # real windows of a rough drive
    a, b = fp32.predict(x), int8.predict(x)
    assert b.shape == (len(x),) and len(x) >= 5 and np.all((b >= 0) & (b <= 1))
    assert np.max(np.abs(a - b)) < 0.05
    assert not np.allclose(a, b, atol=1e-6, rtol=0)  # a different graph, not the float one
    data = export.onnx_bytes(fp32.module, fused=True)
    assert len(export.quantized_onnx_bytes(data)) < 0.4 * len(data)


def test_a_batch_is_one_forward_pass(est, monkeypatch) -> None:
    calls = []
    forward = est._forward
    monkeypatch.setattr(est, "_forward", lambda x: calls.append(x.shape) or forward(x))
    assert est.predict(_raw(8)).shape == (8,)
    assert calls == [(8, 8, 200)]


def test_unknown_or_missing_backend(ckpt_path, monkeypatch) -> None:
    from stability_nav.errors import ConfigError

    with pytest.raises(ConfigError, match="Unknown backend 'tvm'; use one of"):
        StabilityEstimator.from_checkpoint(ckpt_path, backend="tvm")
    monkeypatch.setattr(runtime.importlib.util, "find_spec", lambda name: None)
    with pytest.raises(ConfigError, match="backend='onnx' needs onnxruntime: pip install onnxruntime"):
        StabilityEstimator.from_checkpoint(ckpt_path, backend="onnx")
    assert StabilityEstimator.from_checkpoint(ckpt_path).backend == "torch"  # auto falls back


def test_estimator_pickles_without_its_session(ckpt_path) -> None:
    import pickle

    est = StabilityEstimator.from_checkpoint(ckpt_path, backend="onnx")
    x = _raw(2)
    before = est.predict(x)
    np.testing.assert_allclose(pickle.loads(pickle.dumps(est)).predict(x), before, atol=1e-7)


# ------------------------------------------------------------------------------------------- ensembles


@pytest.fixture(scope="module")
def ensemble_path(ckpt_path, no_velocity_path, tmp_path_factory):
    from stability_nav.estimator.checkpoint import ensemble_checkpoint

    second = dataclasses.replace(load_checkpoint(no_velocity_path), c3_max=37.5)  # another input transform too
    second = dataclasses.replace(second, state_dict=checkpoint_from_model(_model(seed=1), MEAN, STD).state_dict)
    ens = ensemble_checkpoint([load_checkpoint(ckpt_path), second], training_data={"note": "two seeds"})
    return save_checkpoint(tmp_path_factory.mktemp("ensemble") / "ensemble.pt", ens)


@pytest.mark.parametrize("backend", ["torch", "onnx"])
def test_ensemble_scores_the_mean_of_its_members(ensemble_path, ckpt_path, backend) -> None:
    ens = load_checkpoint(ensemble_path)
    assert ens.is_ensemble and len(ens.members) == 2 and ens.c3_max == 37.5
    assert ens.training_data["ensemble_of"] == 2 and ens.training_data["note"] == "two seeds"
    assert ens.members[1].input_transform == NO_VELOCITY and ens.state_dict == {}
    x = _raw(40, seed=5)
    expected = np.mean(
        [
            np.clip(_reference_scores(ckpt_path, x, InputTransform()), 0, 1),
            np.clip(_reference_scores_of(ens.members[1], x), 0, 1),
        ],
        axis=0,
    )
    est = StabilityEstimator.from_checkpoint(ensemble_path, backend=backend)
    np.testing.assert_allclose(est.predict(x), expected, atol=1e-5)
    assert est.predict_one(x[3]) == pytest.approx(float(expected[3]), abs=1e-5)
    member = StabilityEstimator.from_checkpoint(ckpt_path, backend=backend).predict(x)
    assert np.abs(member - expected).max() > 1e-3  # the second member matters


def _reference_scores_of(ckpt, x: np.ndarray) -> np.ndarray:
    model = ckpt.build_model()
    z = (ckpt.input_transform.apply(x) - ckpt.mean[None, :, None]) / ckpt.std[None, :, None]
    with torch.no_grad():
        return model(torch.from_numpy(z.astype(np.float32)))[:, 0].numpy()


def test_ensemble_members_must_agree(ckpt_path, ensemble_path, tmp_path) -> None:
    from stability_nav.estimator.checkpoint import ensemble_checkpoint

    one = load_checkpoint(ckpt_path)
    with pytest.raises(ModelError, match="at least 2 member"):
        ensemble_checkpoint([one])
    with pytest.raises(ModelError, match="member 1 has c3_max 2.0 but member 0 has 37.5"):
        ensemble_checkpoint([one, dataclasses.replace(one, c3_max=2.0)])
    with pytest.raises(ModelError, match="member 1 has architecture 'imunet'"):
        other = checkpoint_from_model(build_model("imunet", 8, 1), MEAN, STD, c3_max=37.5)
        ensemble_checkpoint([one, other])
    with pytest.raises(ModelError, match="member 0 is an ensemble itself"):
        ensemble_checkpoint([load_checkpoint(ensemble_path), one])
    with pytest.raises(ModelError, match="The ensemble has c3_max 9.0 but its members 37.5"):
        save_checkpoint(tmp_path / "scale.pt", dataclasses.replace(load_checkpoint(ensemble_path), c3_max=9.0))
    assert not (tmp_path / "scale.pt").exists()
    raw = torch.load(ensemble_path, weights_only=True)
    raw["normalization"]["std"] = [2.0] * 8  # an ensemble's own normalisation must be the identity
    torch.save(raw, tmp_path / "bad.pt")
    with pytest.raises(ModelError, match="own normalisation and input transform must be the identity"):
        load_checkpoint(tmp_path / "bad.pt")


def test_finetuning_an_ensemble_starts_from_its_first_member(ensemble_path, ckpt_path) -> None:
    from stability_nav.estimator.train import _start_model

    model = _start_model(load_checkpoint(ensemble_path), "imunet2022", None, seed=0)
    first = load_checkpoint(ckpt_path).build_model()
    for (name, a), b in zip(model.state_dict().items(), first.state_dict().values(), strict=True):
        assert torch.equal(a, b), name


def test_ensemble_cli(ckpt_path, ensemble_path, tmp_path, capsys) -> None:
    from stability_nav.app.cli import main

    second = tmp_path / "second.pt"
    save_checkpoint(second, load_checkpoint(ensemble_path).members[1])
    out = tmp_path / "e.pt"
    assert main(["ensemble", str(ckpt_path), str(second), "--out", str(out)]) == 0
    assert "ensemble of 2 imunet2022 networks" in capsys.readouterr().out
    assert load_checkpoint(out).training_data["members"] == [str(ckpt_path), str(second)]
    assert main(["ensemble", str(ckpt_path), str(second), "--out", str(out)]) == 2  # exists, no --overwrite
    assert "--overwrite" in capsys.readouterr().err
    assert main(["ensemble", str(ckpt_path), "--out", str(tmp_path / "one.pt")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("ERROR:") and "at least 2 member" in err and err.count("\n") == 1
    assert not (tmp_path / "one.pt").exists()
