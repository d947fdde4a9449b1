"""Tests of stability_nav.estimator.labels.dataset and .build: assembly, normalisation, balancing, the file."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from stability_nav.errors import ConfigError, DatasetError, LabelError
from stability_nav.estimator.labels.build import DatasetConfig, build_dataset, default_label_fn, windows_from_recording
from stability_nav.estimator.labels.dataset import (
    SCHEMA_VERSION,
    Dataset,
    balance_speeds,
    leave_one_terrain_out,
    load_dataset,
    save_dataset,
    stratified_split,
)
from stability_nav.estimator.labels.outliers import OutlierConfig
from stability_nav.spec import WINDOW_SPEC, WindowSpec
from tests.support.window_synth import T0_NS, straight_line


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(11)


def label_by_time(recording, t_start_ns, t_end_ns):
    """C3 = seconds since start times metadata["gain"]; coverage 0 for windows starting in [8, 9) s."""
    t = (t_start_ns - T0_NS) * 1e-9
    cov = np.where((t >= 8.0) & (t < 9.0), 0.0, 1.0)
    return t * recording.metadata.get("gain", 1.0), cov


def make_ds(terrain, speed, y, c3_max: float = 2.0) -> Dataset:
    """A small dataset with the given per-window terrain, speed and y (X encodes the window index)."""
    n = len(y)
    X = np.broadcast_to(np.arange(n, dtype=np.float32)[:, None, None], (n, 8, 200)).copy()
    y = np.asarray(y, np.float32)
    return Dataset(
        X=X,
        y=y,
        c3=y.astype(np.float64) * c3_max,
        coverage=np.ones(n),
        terrain=np.asarray(terrain, str),
        speed=np.asarray(speed, float),
        run_id=np.asarray([f"r{i // 4}" for i in range(n)]),
        t_start_ns=np.arange(n, dtype=np.int64) * 10**9,
        t_end_ns=np.arange(n, dtype=np.int64) * 10**9 + 995 * 10**6,
        pose=np.zeros((n, 3)),
        c3_max=c3_max,
    )


# ---------------------------------------------------------------- assembly


def test_windows_from_recording_uses_metadata_and_reports_drops(rng):
    rec = straight_line(
        rng,
        duration_s=20.0,
        metadata={"terrain": {"name": "dirt"}, "speed_mps": 1.5, "trial_id": "dirt_1.5_r000"},
    )
    part, rep = windows_from_recording(rec, label_by_time, DatasetConfig(outliers=OutlierConfig(boot_s=3.0)))
    assert rep.terrain == "dirt" and rep.speed_mps == 1.5 and rep.run_id == "dirt_1.5_r000"
    assert rep.outliers["boot"] == 6  # starts 0, 0.5, ..., 2.5 s
    assert rep.n_unlabeled == 2  # starts 8.0 and 8.5 s
    assert rep.n_windows == len(part) == rep.n_candidates - rep.dropped["no_velocity"] - 6 - 2
    t = (part.t_start_ns - T0_NS) * 1e-9
    assert t.min() >= 3.0 and not np.any((t >= 8.0) & (t < 9.0))
    np.testing.assert_allclose(part.c3, t)
    assert set(part.terrain) == {"dirt"} and set(part.run_id) == {"dirt_1.5_r000"} and np.isnan(part.c3_max)
    assert "dirt_1.5_r000 [dirt 1.5 m/s]" in rep.summary()


def test_terrain_and_speed_fall_back_to_arguments_then_measurement(rng):
    rec = straight_line(rng, speed_mps=0.9, metadata={})
    _, rep = windows_from_recording(rec, label_by_time, terrain="grass", speed_mps=1.0, run_id="a")
    assert (rep.terrain, rep.speed_mps) == ("grass", 1.0)
    _, rep = windows_from_recording(rec, label_by_time, terrain="grass")
    assert rep.speed_mps == 1.0  # measured 0.9 m/s rounded to the 0.5 m/s grid
    with pytest.raises(DatasetError, match="no metadata\\['terrain'\\]\\['name'\\]; pass terrain="):
        windows_from_recording(rec, label_by_time)


def test_build_dataset_normalises_by_the_max_over_all_terrains(rng):
    recs = [
        straight_line(rng, metadata={"terrain": {"name": "pavement"}, "speed_mps": 0.5, "gain": 1.0}, source="a"),
        straight_line(rng, metadata={"terrain": {"name": "dirt"}, "speed_mps": 1.0, "gain": 3.0}, source="b"),
    ]
    data, rep = build_dataset(recs, label_by_time)
    assert data.c3_max == pytest.approx(data.c3.max()) == rep.c3_max
    assert data.y.dtype == np.float32 and data.y.max() == pytest.approx(1.0) and data.y.min() >= 0
    np.testing.assert_allclose(data.y, data.c3 / data.c3_max, rtol=1e-6)
    assert data.terrains == ["dirt", "pavement"] and rep.n_windows == len(data)
    assert data.c3[data.terrain == "dirt"].max() == data.c3_max
    assert [r["run_id"] for r in data.metadata["build"]] == ["a", "b"]
    fixed, _ = build_dataset(recs, label_by_time, c3_max=100.0)
    np.testing.assert_allclose(fixed.y, fixed.c3 / 100.0, rtol=1e-6)
    with pytest.raises(DatasetError, match="c3_max 1.0 is below the largest C3"):
        build_dataset(recs, label_by_time, c3_max=1.0)


def test_build_dataset_names_the_mujoco_versions_and_notes_a_mix(rng):
    def rec(version, source):
        meta = {"terrain": {"name": "dirt"}, "speed_mps": 1.0, "mujoco_version": version}
        return straight_line(rng, metadata=meta, source=source)

    lines = []
    data, rep = build_dataset([rec("4.1.0", "a"), rec("4.1.0", "b")], label_by_time, log=lines.append)
    assert data.metadata["mujoco_versions"] == ["4.1.0"] and lines == [] and rep.notes == []
    data, rep = build_dataset([rec("4.1.0", "a"), rec("4.2.0", "b")], label_by_time, log=lines.append)
    assert data.metadata["mujoco_versions"] == ["4.1.0", "4.2.0"] and len(data) > 0
    assert lines == [f"note: {rep.notes[0]}"] and "2 MuJoCo versions (4.1.0, 4.2.0)" in lines[0]
    real = straight_line(rng, metadata={"terrain": {"name": "dirt"}, "speed_mps": 1.0}, source="c")
    data, _ = build_dataset([real], label_by_time)
    assert data.metadata["mujoco_versions"] == []  # a real robot's run has no simulator


def test_all_outliers_and_unlabeled_are_errors_with_counts(rng):
    rec = straight_line(rng, speed_mps=0.1, metadata={"terrain": {"name": "grass"}, "speed_mps": 0.5})
    with pytest.raises(DatasetError, match=r"All 38 windows .* are outliers .*stationary 38"):
        windows_from_recording(rec, label_by_time)
    rec = straight_line(rng, metadata={"terrain": {"name": "grass"}, "speed_mps": 0.5})
    with pytest.raises(DatasetError, match="No window .* has label coverage >= 0.8"):
        windows_from_recording(rec, lambda r, a, b: (np.zeros(len(a)), np.full(len(a), 0.5)))
    data, rep = build_dataset(
        [rec, straight_line(rng, speed_mps=0.1, metadata={"terrain": {"name": "grass"}})],
        label_by_time,
        DatasetConfig(skip_empty=True),
    )
    assert len(data) == rep.recordings[0].n_windows and "are outliers" in rep.recordings[1].error


def test_default_labeller_is_the_c3_module(rng):
    from stability_nav.estimator.labels.c3 import C3Labeller

    fn = default_label_fn(0.6)
    assert isinstance(fn, C3Labeller) and fn.coverage_min == 0.6
    rec = straight_line(rng, metadata={"terrain": {"name": "grass"}, "speed_mps": 0.5})
    with pytest.raises(LabelError, match="no camera images"):
        windows_from_recording(rec)  # the default labeller needs camera frames
    with pytest.raises(DatasetError, match="No windows from any recording: .*no camera images"):
        build_dataset([rec], cfg=DatasetConfig(skip_empty=True))


def test_bad_labeller_output_is_rejected(rng):
    rec = straight_line(rng, metadata={"terrain": {"name": "grass"}, "speed_mps": 0.5})
    with pytest.raises(DatasetError, match="NaN or negative C3 values"):
        windows_from_recording(rec, lambda r, a, b: (np.full(len(a), np.nan), np.ones(len(a))))
    with pytest.raises(DatasetError, match="label_fn returned shapes"):
        windows_from_recording(rec, lambda r, a, b: (np.zeros(3), np.ones(3)))


def test_concat_checks_c3_max_and_nan_inputs():
    a, b = (
        make_ds(["dirt"] * 4, [1.0] * 4, [0.1] * 4),
        make_ds(["grass"] * 3, [1.0] * 3, [0.2] * 3, c3_max=5.0),
    )
    with pytest.raises(DatasetError, match=r"different c3_max \[2.0, 5.0\]"):
        Dataset.concat([a, b])
    merged = Dataset.concat([a.with_c3_max(5.0), b])
    assert len(merged) == 7 and merged.c3_max == 5.0
    np.testing.assert_allclose(merged.y[:4], 0.2 / 5.0, rtol=1e-6)
    X = a.X.copy()
    X[0, 3, 7] = np.nan
    with pytest.raises(DatasetError, match="X holds 1 NaN/inf"):
        Dataset(**{**a.__dict__, "X": X})
    with pytest.raises(DatasetError, match=r"y = C3 / C3_max must lie in \[0, 1\]"):
        Dataset(**{**a.__dict__, "y": a.y + 2.0})


# ---------------------------------------------------------------- balancing and splits


def test_balance_gives_equal_counts_per_speed_within_each_terrain():
    terrain = ["dirt"] * 10 + ["dirt"] * 4 + ["dirt"] * 7 + ["grass"] * 5 + ["grass"] * 9
    speed = [0.5] * 10 + [1.0] * 4 + [1.5] * 7 + [0.5] * 5 + [1.0] * 9
    data = make_ds(terrain, speed, np.linspace(0, 1, len(speed)))
    out, rep = balance_speeds(data, np.random.default_rng(0))
    assert rep.before == {
        ("dirt", 0.5): 10,
        ("dirt", 1.0): 4,
        ("dirt", 1.5): 7,
        ("grass", 0.5): 5,
        ("grass", 1.0): 9,
    }
    assert rep.after == {
        ("dirt", 0.5): 4,
        ("dirt", 1.0): 4,
        ("dirt", 1.5): 4,
        ("grass", 0.5): 5,
        ("grass", 1.0): 5,
    }
    assert len(out) == 22 and np.all(np.diff(out.X[:, 0, 0]) > 0)  # kept windows stay in order
    again, _ = balance_speeds(data, np.random.default_rng(0))
    np.testing.assert_array_equal(again.X, out.X)
    assert "dirt_0.5: 10 -> 4" in rep.summary()


def test_stratified_split_keeps_per_bin_fractions():
    rng = np.random.default_rng(3)
    y = np.concatenate([np.zeros(400), rng.uniform(0.0, 1.0, 300), np.ones(100)])
    train, val = stratified_split(y, 0.15, 10, rng=np.random.default_rng(1))
    assert np.intersect1d(train, val).size == 0 and np.union1d(train, val).size == y.size
    bins = np.minimum((y * 10).astype(int), 9)
    for b in range(10):
        n_b = (bins == b).sum()
        assert (bins[val] == b).sum() == round(0.15 * n_b)
    assert abs(val.size / y.size - 0.15) < 0.01
    with pytest.raises(ConfigError, match="val_fraction must lie in"):
        stratified_split(y, 1.5, rng=rng)


def test_leave_one_terrain_out():
    data = make_ds(["dirt", "grass", "dirt", "pavement", "grass"], [0.5] * 5, [0.1, 0.2, 0.3, 0.4, 0.5])
    train, test = leave_one_terrain_out(data, "grass")
    assert train.terrains == ["dirt", "pavement"] and test.terrains == ["grass"]
    assert len(train) == 3 and len(test) == 2 and test.c3_max == data.c3_max
    with pytest.raises(DatasetError, match="'snow' is not in the dataset; terrains present: dirt, grass, pavement"):
        leave_one_terrain_out(data, "snow")


# ---------------------------------------------------------------- file


def test_save_load_round_trip(tmp_path: Path):
    data = make_ds(["dirt", "grass_long_name", "dirt"], [0.5, 1.0, 1.5], [0.0, 0.5, 1.0])
    data = Dataset(**{**data.__dict__, "metadata": {"note": "x", "n": np.int64(3)}})
    path = save_dataset(data, tmp_path / "sub" / "ds.npz")
    assert [p.name for p in path.parent.iterdir()] == ["ds.npz"]  # no temp file left behind
    back = load_dataset(path)
    for name in ("X", "y", "c3", "coverage", "terrain", "speed", "run_id", "t_start_ns", "t_end_ns", "pose"):
        np.testing.assert_array_equal(getattr(back, name), getattr(data, name), err_msg=name)
        assert getattr(back, name).dtype == getattr(data, name).dtype, name
    assert back.c3_max == data.c3_max and back.spec == WINDOW_SPEC and back.metadata == {"note": "x", "n": 3}
    with np.load(path, allow_pickle=False) as npz:
        assert npz["terrain"].dtype.kind == "U" and int(npz["schema_version"]) == SCHEMA_VERSION
        assert list(npz["channels"]) == list(WINDOW_SPEC.channels)
        assert json.loads(str(npz["window_spec"]))["length"] == 200


def test_load_rejects_bad_files(tmp_path: Path):
    data = make_ds(["dirt"] * 2, [0.5] * 2, [0.0, 1.0])
    path = save_dataset(data, tmp_path / "ds.npz")
    with np.load(path) as npz:
        arrays = {k: npz[k] for k in npz.files}
    np.savez_compressed(tmp_path / "old.npz", **{**arrays, "schema_version": np.int64(99)})
    with pytest.raises(DatasetError, match="schema version 99, expected 1"):
        load_dataset(tmp_path / "old.npz")
    (tmp_path / "bad.npz").write_bytes(b"not a zip file at all")
    with pytest.raises(DatasetError, match="corrupt"):
        load_dataset(tmp_path / "bad.npz")
    with pytest.raises(DatasetError, match="does not exist"):
        load_dataset(tmp_path / "missing.npz")
    spec = json.dumps(WindowSpec(length=100).to_dict())
    np.savez_compressed(tmp_path / "spec.npz", **{**arrays, "window_spec": np.asarray(spec)})
    with pytest.raises(DatasetError, match="window spec .* expected"):
        load_dataset(tmp_path / "spec.npz")


# ---------------------------------------------------------------- end to end on a simulated trial


def test_simulated_trial_to_dataset_file(sim_bag, tmp_path):
    from stability_nav.estimator.labels.stats import table1
    from stability_nav.io.readers import read_recording

    rec = read_recording(sim_bag)
    data, rep = build_dataset([rec])  # default labeller: ArUco detection on the trial's camera frames
    r = rep.recordings[0]
    assert (r.terrain, r.speed_mps, r.run_id) == ("dirt_rocks", 1.5, "dirt_rocks_1.5_r000")
    assert r.n_windows == len(data) >= 3 and data.y.max() == pytest.approx(1.0)
    gps_vx = data.X[:, 6].mean(axis=1)  # GPS-derived body vx per window
    odom_vx = np.array(
        [
            rec.odom.linear[(rec.odom.t_ns >= a) & (rec.odom.t_ns <= b), 0].mean()
            for a, b in zip(data.t_start_ns, data.t_end_ns, strict=True)
        ]
    )  # ground truth
    assert np.median(np.abs(gps_vx - odom_vx)) < 0.1 and gps_vx.max() == pytest.approx(1.5, rel=0.1)
    assert np.abs(data.X[:, 7].mean(axis=1)).max() < 0.15
    back = load_dataset(save_dataset(data, tmp_path / "sim.npz"))
    np.testing.assert_array_equal(back.X, data.X)
    assert table1(back)[0].name == "dirt_rocks_1.5" and table1(back)[0].n == len(data)


def test_content_digest_ignores_metadata_and_file_but_not_labels(tmp_path):
    from dataclasses import replace

    data = make_ds(["grass", "dirt", "dirt", "grass"], [0.5, 1.0, 1.5, 1.0], [0.1, 0.2, 0.3, 0.4])
    back = load_dataset(save_dataset(replace(data, metadata={"config": {"inputs": ["a"]}}), tmp_path / "a.npz"))
    assert back.content_digest() == data.content_digest()
    assert replace(data, terrain=data.terrain.astype(object)).content_digest() == data.content_digest()
    y = data.y.copy()
    y[2] = 0.31
    assert replace(data, y=y).content_digest() != data.content_digest()
    assert data.with_c3_max(4.0).content_digest() != data.content_digest()
    assert data.subset(np.array([0, 1, 2])).content_digest() != data.content_digest()
