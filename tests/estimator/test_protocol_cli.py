from __future__ import annotations

import json

import numpy as np
import pytest

from stability_nav.app.cli import main
from stability_nav.estimator import protocol
from stability_nav.estimator.labels.dataset import Dataset, save_dataset
from stability_nav.estimator.runtime import StabilityEstimator


def synthetic_dataset(n_per_cell: int = 12, seed: int = 0) -> Dataset:
    """Windows whose label is a function of their vibration (accel_z std) and speed, for 4 terrains x 3 speeds."""
    rng = np.random.default_rng(seed)
    rough = {"pavement": 0.05, "grass": 0.3, "dirt": 0.6, "dirt_rocks": 1.0}
    X, c3, terrain, speed = [], [], [], []
    for t, r in rough.items():
        for v in (0.5, 1.0, 1.5):
            amp = r * v * rng.uniform(0.7, 1.3, n_per_cell)
            x = rng.normal(0, 0.02, (n_per_cell, 8, 200)).astype(np.float32)
            x[:, 5] += 9.81 + amp[:, None] * rng.normal(0, 1, (n_per_cell, 200))
            x[:, 6] += v
            X.append(x)
            c3.append(amp * 10)
            terrain += [t] * n_per_cell
            speed += [v] * n_per_cell
    c3 = np.concatenate(c3)
    n = len(c3)
    return Dataset(
        X=np.concatenate(X),
        y=(c3 / c3.max()).astype(np.float32),
        c3=c3,
        coverage=np.ones(n),
        terrain=np.array(terrain),
        speed=np.array(speed),
        run_id=np.array([f"r{i % 3}" for i in range(n)]),
        t_start_ns=np.arange(n, dtype=np.int64),
        t_end_ns=np.arange(n, dtype=np.int64) + 995_000_000,
        pose=np.zeros((n, 3)),
        c3_max=float(c3.max()),
    )


def test_split_holds_out_terrain_balances_and_stratifies():
    data = synthetic_dataset()
    parts = protocol.split(data, protocol.ProtocolConfig(test_terrain="grass"))
    assert set(parts.test.terrain) == {"grass"} and "grass" not in set(parts.train.terrain) | set(parts.val.terrain)
    assert len(parts.test) == 36 and len(parts.train) + len(parts.val) == 108
    assert 0.1 < len(parts.val) / 108 < 0.2


def test_split_given_test_trains_on_every_terrain_and_tests_on_the_given_set():
    data = synthetic_dataset()
    other = synthetic_dataset(n_per_cell=4, seed=1)
    cfg = protocol.ProtocolConfig(seed=3)
    parts = protocol.split_given_test(data, other, cfg)
    assert parts.test is other and set(parts.train.terrain) == set(data.terrain)
    assert len(parts.train) + len(parts.val) == len(data)  # balanced already: equal windows per speed
    again = protocol.split_given_test(data, other, cfg)
    np.testing.assert_array_equal(parts.val.t_start_ns, again.val.t_start_ns)  # seeded


def test_no_velocity_ablation_zeroes_only_vx_vy():
    X = np.ones((2, 8, 200), np.float32)
    Z = protocol.without_velocity(X)
    assert np.all(Z[:, 6:] == 0) and np.all(Z[:, :6] == 1) and np.all(X == 1)


def test_evaluate_reports_overall_and_per_cell():
    data = synthetic_dataset()
    parts = protocol.split(data, protocol.ProtocolConfig(test_terrain="grass"))
    preds = {k: m.predict(parts.test.X) for k, m in protocol.fit_baselines(parts).items()}
    ev = protocol.evaluate(preds, parts.test)
    assert ev["n_test"] == 36 and set(ev["metrics"]) == {"constant", "bandpower", "features"}
    assert len(ev["per_group"]["features"]) == 4  # 3 speeds + "all"
    # the features baseline sees the vibration that drives the label: it must beat the constant
    assert ev["metrics"]["features"]["mse"] < ev["metrics"]["constant"]["mse"]


def test_train_and_evaluate_commands(tmp_path, capsys):
    path = save_dataset(synthetic_dataset(n_per_cell=6), tmp_path / "d.npz")
    ckpt = tmp_path / "m.pt"
    assert (
        main(
            [
                "train",
                str(path),
                "--out",
                str(ckpt),
                "--init",
                "none",
                "--epochs",
                "1",
                "--threads",
                "1",
                "--arch",
                "imunet2022",
            ]
        )
        == 0
    )
    est = StabilityEstimator.from_checkpoint(ckpt)
    assert est.checkpoint.arch == "imunet2022"
    assert est.checkpoint.training_data["test_terrain"] == "grass" and est.c3_max == pytest.approx(
        float(synthetic_dataset(n_per_cell=6).c3_max)
    )
    out = tmp_path / "eval"
    assert main(["evaluate", str(ckpt), str(path), "--terrain", "grass", "--out", str(out)]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["n_test"] == 18 and {"model", "constant", "bandpower", "features"} <= set(metrics["metrics"])
    assert (out / "prediction_errors.png").stat().st_size > 0 and (out / "predictions.png").is_file()
    capsys.readouterr()


def test_train_refuses_missing_terrain_and_bad_init(tmp_path, capsys):
    path = save_dataset(synthetic_dataset(n_per_cell=4), tmp_path / "d.npz")
    assert main(["train", str(path), "--out", str(tmp_path / "m.pt"), "--test-terrain", "sand"]) == 2
    assert "sand" in capsys.readouterr().err
    assert main(["train", str(path), "--out", str(tmp_path / "m.pt"), "--init", "nope.pt"]) == 2
    assert "--init 'nope.pt'" in capsys.readouterr().err
    assert main(["train", str(path), "--out", str(tmp_path / "m.pt"), "--init", "none", "--arch", "lstm"]) == 2
    assert "Unknown --arch 'lstm'" in capsys.readouterr().err
    assert not (tmp_path / "m.pt").exists()


def test_evaluate_refuses_data_beyond_the_models_c3_max(tmp_path, capsys):
    small = synthetic_dataset(n_per_cell=4)
    path = save_dataset(small, tmp_path / "d.npz")
    ckpt = tmp_path / "m.pt"
    assert main(["train", str(path), "--out", str(ckpt), "--init", "none", "--epochs", "1", "--threads", "1"]) == 0
    bigger = synthetic_dataset(n_per_cell=4, seed=1)
    bigger = bigger.with_c3_max(float(bigger.c3.max()))
    from dataclasses import replace

    hot = replace(bigger, c3=bigger.c3 * 3, c3_max=float(bigger.c3.max() * 3))
    path2 = save_dataset(hot, tmp_path / "hot.npz")
    assert main(["evaluate", str(ckpt), str(path2), "--out", str(tmp_path / "e")]) == 2
    assert "above the model's C3_max" in capsys.readouterr().err


def test_train_cli_augmentations_are_recorded_in_the_checkpoint(tmp_path):
    from stability_nav.estimator.checkpoint import load_checkpoint

    path = save_dataset(synthetic_dataset(n_per_cell=4), tmp_path / "d.npz")
    base = ["train", str(path), "--init", "none", "--epochs", "1", "--threads", "1"]
    assert main([*base, "--out", str(tmp_path / "plain.pt")]) == 0
    assert main([*base, "--out", str(tmp_path / "aug.pt"), "--mirror", "--time-shift"]) == 0
    plain, aug = (load_checkpoint(tmp_path / f"{n}.pt") for n in ("plain", "aug"))
    assert plain.training_data["augmentation"] == [] and aug.training_data["augmentation"] == ["mirror", "time_shift"]
    assert aug.training_data["n_train"] == plain.training_data["n_train"]
    assert aug.metrics["train_losses"] != plain.metrics["train_losses"]
    three = ["--out", str(tmp_path / "three.pt"), "--mirror", "--time-shift", "--time-shift-copies", "3"]
    assert main([*base, *three]) == 0
    assert load_checkpoint(tmp_path / "three.pt").training_data["time_shift_copies"] == 3
    assert main([*base, "--out", str(tmp_path / "bad.pt"), "--time-shift-copies", "0"]) == 2
    assert not (tmp_path / "bad.pt").exists()
    swa = ["--out", str(tmp_path / "swa.pt"), "--epochs", "2", "--average-from-epoch", "1"]
    assert main([*base[:-4], "--threads", "1", *swa, "--output-activation", "identity"]) == 0
    ckpt = load_checkpoint(tmp_path / "swa.pt")
    assert ckpt.training_data["average_from_epoch"] == 1 and ckpt.arch_kwargs["output_activation"] == "identity"
    late = ["--out", str(tmp_path / "late.pt"), "--epochs", "1", "--average-from-epoch", "2"]
    assert main([*base[:-4], *late]) == 2 and not (tmp_path / "late.pt").exists()
    assert main([*base, "--out", str(tmp_path / "relu.pt"), "--output-activation", "relu"]) == 2
    assert main([*base, "--out", str(tmp_path / "clip.pt"), "--input-clip", "99.9"]) == 0
    clip = load_checkpoint(tmp_path / "clip.pt")
    assert clip.input_transform.clips and clip.training_data["input_clip_percentile"] == 99.9
    assert not plain.input_transform.clips and "input_clip_percentile" not in plain.training_data
    assert (
        main([*base, "--out", str(tmp_path / "c.pt"), "--input-clip", "10"]) == 2 and not (tmp_path / "c.pt").exists()
    )
