"""Training: loss goes down on a learnable target, best-validation restore, determinism, normalisation."""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest
import torch

from stability_nav.errors import ConfigError, DatasetError
from stability_nav.estimator.checkpoint import load_checkpoint, save_checkpoint
from stability_nav.estimator.models import NormalizedModel, build_model
from stability_nav.estimator.train import (
    STAT_FEATURES,
    EpochLog,
    TrainConfig,
    channel_stats,
    evaluate_mse,
    finetune_c3,
    fit,
    imu_statistics,
    input_range,
    pretrain_velocity,
    random_split,
    training_summary,
)

FAST = TrainConfig(epochs=4, batch_size=16, lr=1e-3, seed=0, num_threads=1)


def _windows(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Synthetic (n, 8, 200) windows; the label is the (scaled) std of accel_z, so it is learnable."""
    rng = np.random.default_rng(seed)
    amp = rng.uniform(0.2, 1.2, n)
    x = rng.normal(0.0, 0.1, (n, 8, 200)).astype(np.float32)
    x[:, 5] = 9.81 + amp[:, None] * rng.normal(0.0, 2.0, (n, 200))
    x[:, 6] = rng.uniform(0.5, 1.5, (n, 1))  # vx: constant per window
    y = np.clip((x[:, 5].std(axis=1) - 0.4) / 2.0, 0.0, 1.0).astype(np.float32)
    return x, y


@pytest.fixture(scope="module")
def data() -> tuple[np.ndarray, ...]:
    x, y = _windows(64, 0)
    return x[:48], y[:48], x[48:], y[48:]


@pytest.fixture(scope="module")
def fast_result(data: tuple[np.ndarray, ...]):
    return finetune_c3(None, *data[:2], FAST, X_val=data[2], y_val=data[3], arch="imunet2022")


def _val_mse(result, X: np.ndarray, y: np.ndarray) -> float:
    net = NormalizedModel(result.model, result.mean, result.std)
    return evaluate_mse(net, torch.from_numpy(X), torch.from_numpy(y[:, None]))


def test_training_reduces_loss(fast_result) -> None:
    assert len(fast_result.train_losses) == FAST.epochs == len(fast_result.val_losses)
    assert fast_result.train_losses[-1] < 0.5 * fast_result.train_losses[0]


def test_best_validation_epoch_is_restored(data) -> None:
    x_tr, y_tr, x_val, y_val = data
    anti = 1.0 - y_val  # validation labels contradict the training relation: learning makes val worse
    r = fit(build_model("imunet2022"), x_tr, y_tr, x_val, anti, FAST)
    assert r.best_epoch == int(np.argmin(r.val_losses))
    assert r.best_val_loss == min(r.val_losses)
    assert r.val_losses[-1] > r.best_val_loss * 1.05  # precondition: the last epoch is not the best
    assert _val_mse(r, x_val, anti) == pytest.approx(r.best_val_loss, rel=1e-5)
    assert _val_mse(r, x_val, anti) < r.val_losses[-1]
    assert not r.model.training


def test_fit_is_deterministic_and_seed_matters(data) -> None:
    cfg = dataclasses.replace(FAST, epochs=2)
    runs = [
        finetune_c3(None, *data[:2], dataclasses.replace(cfg, seed=s), X_val=data[2], y_val=data[3], arch="imunet2022")
        for s in (5, 5, 6)
    ]
    assert runs[0].train_losses == runs[1].train_losses and runs[0].val_losses == runs[1].val_losses
    for k, v in runs[0].model.state_dict().items():
        torch.testing.assert_close(v, runs[1].model.state_dict()[k], rtol=0, atol=0)
    assert runs[0].train_losses != runs[2].train_losses


def test_fit_leaves_global_rng_and_threads_alone(data) -> None:
    threads = torch.get_num_threads()
    state = torch.get_rng_state()
    finetune_c3(
        None,
        *data[:2],
        dataclasses.replace(FAST, epochs=1, num_threads=1),
        X_val=data[2],
        y_val=data[3],
        arch="imunet2022",
    )
    assert torch.equal(torch.get_rng_state(), state)
    assert torch.get_num_threads() == threads


def test_normalisation_comes_from_training_set_only(data) -> None:
    x_tr, y_tr, x_val, y_val = data
    shifted = x_val + 100.0  # would move the mean a lot if validation leaked into the statistics
    r = fit(build_model("imunet2022"), x_tr, y_tr, shifted, y_val, dataclasses.replace(FAST, epochs=1))
    mean, std = channel_stats(x_tr)
    np.testing.assert_allclose(r.mean, mean)
    np.testing.assert_allclose(r.std, std)
    np.testing.assert_allclose(r.mean[5], x_tr[:, 5].mean(), rtol=1e-5)


def test_channel_stats_constant_channel_gets_unit_std() -> None:
    x = np.random.default_rng(0).normal(size=(4, 8, 200)).astype(np.float32)
    x[:, 7] = 0.25
    mean, std = channel_stats(x)
    assert mean.shape == std.shape == (8,) and mean.dtype == np.float32
    assert std[7] == 1.0 and mean[7] == pytest.approx(0.25)


def test_progress_callback_gets_every_epoch(data) -> None:
    logs: list[EpochLog] = []
    r = fit(build_model("imunet2022"), *data, dataclasses.replace(FAST, epochs=2), progress=logs.append)
    assert [log.epoch for log in logs] == [0, 1]
    assert [log.val_loss for log in logs] == r.val_losses
    assert logs[r.best_epoch].is_best


def test_pretrain_then_finetune_starts_from_pretrained_weights(data) -> None:
    x_tr, y_tr, x_val, y_val = data
    v = np.stack([x_tr[:, 6].mean(axis=1), np.zeros(len(x_tr))], axis=1)
    cfg = dataclasses.replace(FAST, epochs=1)
    pre = pretrain_velocity(x_tr[:, :6], v, cfg, arch="imunet")
    assert (pre.model.in_channels, pre.model.n_outputs, pre.model.output_activation) == (6, 2, "identity")
    assert pre.n_val == round(len(x_tr) * cfg.val_fraction)  # fallback split when no val set given
    stem6 = pre.model.stem[0].weight.detach().clone()
    tuned = finetune_c3(pre, x_tr, y_tr, dataclasses.replace(cfg, lr=1e-12), X_val=x_val, y_val=y_val)
    m = tuned.model
    assert (m.in_channels, m.n_outputs, m.output_activation) == (8, 1, "sigmoid")
    torch.testing.assert_close(m.stem[0].weight.detach()[:, :6], stem6, rtol=0, atol=1e-8)
    assert pre.model.in_channels == 6  # the pretrained model itself is not modified


def test_finetune_from_checkpoint_file(tmp_path, data) -> None:
    x_tr, y_tr, x_val, y_val = data
    v = np.stack([x_tr[:, 6].mean(axis=1), np.zeros(len(x_tr))], axis=1)
    cfg = dataclasses.replace(FAST, epochs=1)
    pre = pretrain_velocity(x_tr[:, :6], v, cfg, arch="imunet2022")
    path = save_checkpoint(tmp_path / "pre.pt", pre.to_checkpoint(task="velocity"))
    tuned = finetune_c3(path, x_tr, y_tr, cfg, X_val=x_val, y_val=y_val)
    ckpt = load_checkpoint(save_checkpoint(tmp_path / "c3.pt", tuned.to_checkpoint(c3_max=42.0)))
    assert ckpt.arch == "imunet2022" and ckpt.c3_max == 42.0
    assert ckpt.training_data["n_train"] == len(x_tr)
    assert ckpt.metrics["best_val_mse"] == pytest.approx(tuned.best_val_loss)


def test_imu_statistics_are_log_energy_per_channel_and_band() -> None:
    rng = np.random.default_rng(3)
    x = np.zeros((2, 6, 200), np.float32)
    x[0, 5] = rng.normal(0.0, 1.0, 200)
    x[1, 5] = 10.0 * x[0, 5]  # ten times the amplitude: log std + log(10), log power + log(100)
    s = imu_statistics(x).reshape(2, 6, len(STAT_FEATURES))
    assert np.isfinite(s).all()  # constant channels: log(eps), not -inf
    np.testing.assert_allclose(s[1, 5, 0] - s[0, 5, 0], np.log(10.0), atol=1e-5)
    np.testing.assert_allclose(s[1, 5, 1:] - s[0, 5, 1:], np.log(100.0), atol=1e-3)
    assert s[0, 5, 0] == pytest.approx(np.log(x[0, 5].std() + 1e-8), abs=1e-6)


def test_statistics_pretraining_learns_the_statistics_and_fine_tunes(tmp_path, data) -> None:
    x_tr, y_tr, x_val, y_val = data
    v = np.stack([x_tr[:, 6].mean(axis=1), np.zeros(len(x_tr))], axis=1)
    cfg = dataclasses.replace(FAST, epochs=6)
    pre = pretrain_velocity(x_tr[:, :6], v, cfg, arch="imunet2022", statistics=True)
    assert pre.model.n_outputs == 2 + 6 * len(STAT_FEATURES)
    assert pre.train_losses[-1] < pre.train_losses[0]  # the statistics are learnable from the window itself
    path = save_checkpoint(tmp_path / "pre.pt", pre.to_checkpoint(task="velocity_stats"))
    assert load_checkpoint(path, expected_spec=None).task == "velocity_stats"
    tuned = finetune_c3(path, x_tr, y_tr, dataclasses.replace(FAST, epochs=1), X_val=x_val, y_val=y_val)
    assert (tuned.model.in_channels, tuned.model.n_outputs, tuned.model.output_activation) == (8, 1, "sigmoid")
    with pytest.raises(DatasetError, match=r"X6 must have shape \(N, 6, 200\)"):
        pretrain_velocity(x_tr, v, cfg, statistics=True)


def test_input_errors(data) -> None:
    x_tr, y_tr, x_val, y_val = data
    with pytest.raises(DatasetError, match=r"y must lie in \[0, 1\]"):
        finetune_c3(None, x_tr, y_tr * 5, FAST, X_val=x_val, y_val=y_val)
    with pytest.raises(DatasetError, match=r"X_train must have shape \(N, 6, 200\).*found \(48, 8, 200\)"):
        pretrain_velocity(x_tr, np.zeros((48, 2)), FAST, X_val=x_val[:, :6], v_val=np.zeros((16, 2)))
    with pytest.raises(DatasetError, match=r"y_train must have shape \(48, 1\) or \(48,\)"):
        fit(build_model("imunet2022"), x_tr, y_tr[:10], x_val, y_val, FAST)
    with pytest.raises(ConfigError, match="Pass both X_val and y_val"):
        finetune_c3(None, x_tr, y_tr, FAST, X_val=x_val)
    with pytest.raises(ConfigError, match=r"TrainConfig.lr = -1.0"):
        fit(build_model("imunet2022"), *data, dataclasses.replace(FAST, lr=-1.0))


def test_input_range_is_the_per_channel_percentile_range() -> None:
    rng = np.random.default_rng(5)
    x = (rng.normal(size=(30, 8, 200)) * np.arange(1, 9)[None, :, None]).astype(np.float32)
    low, high = input_range(x, 100.0)
    np.testing.assert_array_equal(low, x.min(axis=(0, 2)))
    np.testing.assert_array_equal(high, x.max(axis=(0, 2)))
    low, high = input_range(x, 99.0)
    inside = ((x >= low[None, :, None]) & (x <= high[None, :, None])).mean(axis=(0, 2))
    assert low.shape == high.shape == (8,) and low.dtype == np.float32 and np.all(np.abs(inside - 0.98) < 0.002)
    with pytest.raises(ConfigError, match=r"percentile = 20.0 .*\[50, 100\] %"):
        input_range(x, 20.0)
    with pytest.raises(ConfigError, match=r"TrainConfig.input_clip_percentile = 120"):
        TrainConfig(input_clip_percentile=120).validate()
    assert TrainConfig().input_clip_percentile is None  # the paper's recipe clamps nothing


def test_random_split_is_seeded_and_disjoint() -> None:
    tr, va = random_split(20, 0.15, seed=1)
    assert len(va) == 3 and len(tr) == 17 and not set(tr) & set(va)
    np.testing.assert_array_equal(random_split(20, 0.15, seed=1)[1], va)
    with pytest.raises(DatasetError, match="at least 2 windows"):
        random_split(1, 0.15, 0)


def test_paper_defaults() -> None:
    cfg = TrainConfig()
    assert (cfg.epochs, cfg.batch_size, cfg.lr, cfg.val_fraction, cfg.device) == (100, 32, 1e-4, 0.15, "cpu")


def test_finetune_default_split_is_the_datasets_stratified_split(data) -> None:
    from stability_nav.estimator.labels.dataset import stratified_split

    x_tr, y_tr = data[:2]
    cfg = dataclasses.replace(FAST, epochs=1, seed=3)
    r = finetune_c3(None, x_tr, y_tr, cfg, arch="imunet2022")
    tr, va = stratified_split(y_tr, cfg.val_fraction, rng=np.random.default_rng(3))
    assert (r.n_train, r.n_val) == (len(tr), len(va))
    np.testing.assert_allclose(r.mean, channel_stats(x_tr[tr])[0])


def test_training_summary_is_plain_and_counts_groups() -> None:
    terrain = np.array(["dirt", "dirt", "rocks", "dirt"])
    speed = np.array([0.5, 1.0, 1.0, 0.5])
    s = training_summary(
        terrain,
        speed,
        y=np.array([0.1, 0.2, 0.9, 0.3]),
        run_id=np.array(["a", "a", "b", "c"]),
        dataset="train.npz",
    )
    assert s["counts"] == {"dirt@0.5": 2, "dirt@1.0": 1, "rocks@1.0": 1}
    assert s["n_windows"] == 4 and s["n_runs"] == 3 and s["terrains"] == ["dirt", "rocks"]
    assert s["speeds_mps"] == [0.5, 1.0] and s["y"]["max"] == pytest.approx(0.9) and s["dataset"] == "train.npz"


def test_mirror_windows_reflects_the_body_frame_left_right() -> None:
    from stability_nav.estimator.train import mirror_windows
    from stability_nav.spec import CHANNELS, MIRROR_CHANNELS

    x = np.arange(2 * 8 * 3, dtype=np.float32).reshape(2, 8, 3) + 1
    m = mirror_windows(x)
    for i, c in enumerate(CHANNELS):
        np.testing.assert_array_equal(m[:, i], -x[:, i] if c in MIRROR_CHANNELS else x[:, i])
    np.testing.assert_array_equal(mirror_windows(m), x)  # an involution, and the input is left alone
    assert set(MIRROR_CHANNELS) == {"gyro_x", "gyro_z", "accel_y", "vy"}


def test_finetune_with_mirror_trains_on_both_images_with_the_real_windows_statistics(data) -> None:
    x_tr, y_tr, x_va, y_va = data
    cfg = dataclasses.replace(FAST, epochs=1, mirror=True)
    r = finetune_c3(None, x_tr, y_tr, cfg, X_val=x_va, y_val=y_va, arch="imunet2022")
    plain = finetune_c3(
        None, x_tr, y_tr, dataclasses.replace(cfg, mirror=False), X_val=x_va, y_val=y_va, arch="imunet2022"
    )
    np.testing.assert_allclose(r.mean, channel_stats(x_tr)[0])  # not the doubled set's (gyro_x mean etc. -> 0)
    assert r.n_train == len(x_tr) and r.train_losses != plain.train_losses


def test_time_shift_windows_rolls_every_channel_of_a_window_together_within_the_range() -> None:
    from stability_nav.estimator.train import time_shift_windows

    x = np.random.default_rng(0).normal(size=(64, 8, 200)).astype(np.float32)
    s = time_shift_windows(x, np.random.default_rng(3))
    shifts = []
    for i in range(len(x)):
        k = next(k for k in range(200) if np.array_equal(np.roll(x[i], k, axis=-1), s[i]))
        shifts.append(k)
    assert min(shifts) >= 50 and max(shifts) <= 150 and len(set(shifts)) > 20
    np.testing.assert_array_equal(time_shift_windows(x, np.random.default_rng(3)), s)  # seeded
    assert not np.array_equal(time_shift_windows(x, np.random.default_rng(4)), s)


def test_finetune_with_time_shift_adds_shifted_copies_after_the_mirror_images(data) -> None:
    from stability_nav.estimator.train import augmented, mirror_windows, time_shift_windows

    x_tr, y_tr, x_va, y_va = data
    cfg = dataclasses.replace(FAST, epochs=1, mirror=True, time_shift=True)
    Xa, ya = augmented(x_tr, y_tr, cfg)
    both = np.concatenate([x_tr, mirror_windows(x_tr)])
    np.testing.assert_array_equal(Xa, np.concatenate([both, time_shift_windows(both, np.random.default_rng(cfg.seed))]))
    np.testing.assert_array_equal(ya, np.tile(y_tr, 4))
    r = finetune_c3(None, x_tr, y_tr, cfg, X_val=x_va, y_val=y_va, arch="imunet2022")
    mirrored = finetune_c3(
        None, x_tr, y_tr, dataclasses.replace(cfg, time_shift=False), X_val=x_va, y_val=y_va, arch="imunet2022"
    )
    np.testing.assert_allclose(r.mean, channel_stats(x_tr)[0])
    assert r.n_train == len(x_tr) and r.train_losses != mirrored.train_losses


def test_time_shift_copies_add_independently_shifted_copies_from_one_generator(data) -> None:
    from stability_nav.estimator.train import augmented, time_shift_windows

    x_tr, y_tr, _, _ = data
    cfg = dataclasses.replace(FAST, time_shift=True, time_shift_copies=3)
    Xa, ya = augmented(x_tr, y_tr, cfg)
    rng = np.random.default_rng(cfg.seed)
    expected = [x_tr, *(time_shift_windows(x_tr, rng) for _ in range(3))]
    np.testing.assert_array_equal(Xa, np.concatenate(expected))
    np.testing.assert_array_equal(ya, np.tile(y_tr, 4))
    assert not np.array_equal(expected[1], expected[2])  # each copy draws its own shifts
    one, _ = augmented(x_tr, y_tr, dataclasses.replace(cfg, time_shift_copies=1))
    np.testing.assert_array_equal(one, np.concatenate(expected[:2]))  # 1 copy: the shipped recipe, bit for bit
    with pytest.raises(ConfigError, match="time_shift_copies"):
        dataclasses.replace(cfg, time_shift_copies=0).validate()


def test_identity_output_head_trains_unbounded_and_the_runtime_clips(data, tmp_path) -> None:
    from stability_nav.estimator.runtime import StabilityEstimator

    x_tr, y_tr, x_va, y_va = data
    cfg = dataclasses.replace(FAST, epochs=2, output_activation="identity")
    res = finetune_c3(None, x_tr, y_tr, cfg, X_val=x_va, y_val=y_va, arch="imunet2022")
    assert res.model.output_activation == "identity" and isinstance(res.model.out_act, torch.nn.Identity)
    path = save_checkpoint(tmp_path / "linear.pt", res.to_checkpoint(c3_max=1.0))
    assert load_checkpoint(path).arch_kwargs["output_activation"] == "identity"
    with torch.no_grad():  # a big bias pushes the raw output above 1: the runtime clips the score
        res.model.head.bias += 5.0
    raw = NormalizedModel(res.model, res.mean, res.std)(torch.as_tensor(x_va)).detach().numpy()[:, 0]
    assert raw.min() > 1.0
    for backend in ("torch", "onnx"):
        est = StabilityEstimator(res.model, res.mean, res.std, backend=backend)
        np.testing.assert_array_equal(est.predict(x_va), 1.0)
    with pytest.raises(ConfigError, match="output_activation = 'relu'"):
        finetune_c3(None, x_tr, y_tr, dataclasses.replace(cfg, output_activation="relu"), arch="imunet2022")


def test_weight_averaging_returns_the_mean_of_the_last_epochs_weights(data) -> None:
    x_tr, y_tr, x_va, y_va = data
    model = build_model("imunet2022", 8, 1)
    start = copy.deepcopy(model)
    seen: list[dict[str, torch.Tensor]] = []

    def keep(log: EpochLog) -> None:  # the weights at the end of every epoch
        seen.append({k: v.detach().clone() for k, v in model.named_parameters()})

    cfg = dataclasses.replace(FAST, average_from_epoch=2)
    res = fit(model, x_tr, y_tr, x_va, y_va, cfg, progress=keep)
    assert len(seen) == 4 and res.best_epoch == 3
    for name, p in res.model.named_parameters():
        torch.testing.assert_close(p, torch.stack([s[name] for s in seen[1:]]).mean(0), rtol=1e-5, atol=1e-6)
    bn = next(m for m in res.model.modules() if isinstance(m, torch.nn.BatchNorm1d))
    assert bn.running_var.abs().sum() > 0  # statistics recomputed for the averaged weights
    assert res.best_val_loss == pytest.approx(evaluate_mse(res.model, *_normalised(x_va, y_va, res)), rel=1e-5)
    plain = fit(start, x_tr, y_tr, x_va, y_va, FAST)
    assert plain.train_losses == res.train_losses  # averaging only reads the trajectory
    with pytest.raises(ConfigError, match="average_from_epoch = 5 is after the last epoch"):
        dataclasses.replace(FAST, average_from_epoch=5).validate()


def _normalised(x: np.ndarray, y: np.ndarray, res) -> tuple[torch.Tensor, torch.Tensor]:
    z = (x - res.mean[None, :, None]) / res.std[None, :, None]
    return torch.as_tensor(z, dtype=torch.float32), torch.as_tensor(y, dtype=torch.float32).reshape(-1, 1)
