from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from stability_nav.app.cli import main
from stability_nav.envs import trial_bags as record
from stability_nav.envs.trial import TrialConfig
from stability_nav.envs.trial_bags import record_trial
from stability_nav.io.bag_writer import TYPESTORE
from stability_nav.marker import MarkerSpec
from stability_nav.terrain import TERRAIN_CLASSES
from stability_nav.topics import DEFAULT_TOPICS

RATES = {
    DEFAULT_TOPICS.imu: 200.0,
    DEFAULT_TOPICS.gps: 10.0,
    DEFAULT_TOPICS.odom: 50.0,
    DEFAULT_TOPICS.image: 60.0,
    DEFAULT_TOPICS.camera_info: 60.0,
}


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    out = tmp_path_factory.mktemp("bags")
    cfg = TrialConfig(terrain=TERRAIN_CLASSES["grass"], speed_mps=1.5, marker=MarkerSpec(distance_m=6.0))
    path, summary = record_trial(cfg, out)
    return path, summary


def test_bag_reads_back_with_every_topic_at_its_rate(bag):
    path, summary = bag
    assert (path / f"{path.name}.mcap").is_file() and (path / "trial.json").is_file()
    stamps: dict[str, list[int]] = {t: [] for t in RATES}
    with AnyReader([path], default_typestore=TYPESTORE) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        for conn, _, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            stamps[conn.topic].append(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)
    assert types == {
        DEFAULT_TOPICS.imu: "sensor_msgs/msg/Imu",
        DEFAULT_TOPICS.gps: "sensor_msgs/msg/NavSatFix",
        DEFAULT_TOPICS.odom: "nav_msgs/msg/Odometry",
        DEFAULT_TOPICS.image: "sensor_msgs/msg/CompressedImage",
        DEFAULT_TOPICS.camera_info: "sensor_msgs/msg/CameraInfo",
    }
    for topic, rate in RATES.items():
        dt = np.diff(stamps[topic]) / 1e9
        assert np.allclose(dt, 1 / rate, atol=1e-6), topic
    assert len(stamps[DEFAULT_TOPICS.imu]) == summary.n_imu


def test_trial_metadata_is_machine_readable(bag):
    path, _ = bag
    meta = json.loads((path / "trial.json").read_text())
    assert meta["terrain"]["name"] == "grass" and meta["speed_mps"] == 1.5 and meta["seed"] == 0
    assert meta["marker"] == {
        "position_m": [6.0, 0.0, 0.7],
        "normal": [-1.0, 0.0, 0.0],
        "size_m": 1.0,
        "dictionary": "DICT_6X6_250",
        "id": 23,
    }
    assert meta["robot"]["wheelbase_m"] == 0.498 and meta["package_version"]


def test_failed_trial_leaves_no_partial_bag(tmp_path, monkeypatch):
    def explode(cfg, sink, **kw):
        sink.imu(1, np.zeros(3), np.zeros(3), np.array([0, 0, 0, 1.0]))
        raise RuntimeError("boom")

    monkeypatch.setattr(record, "run_trial", explode)
    with pytest.raises(RuntimeError):
        record_trial(TrialConfig(terrain=TERRAIN_CLASSES["dirt"], render=False), tmp_path)
    assert list(tmp_path.iterdir()) == []


def _cli(args: list[str]) -> int:
    return main(args)


def test_cli_errors_are_one_line_and_nonzero(tmp_path, capsys):
    assert _cli(["simulate", "--terrain", "mud", "--out", str(tmp_path / "a")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("ERROR: Unknown terrain 'mud'")
    assert _cli(["simulate", "--speed", "1.8", "--out", str(tmp_path / "a")]) == 2
    assert "beyond the robot's limit" in capsys.readouterr().err
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: [unclosed\n")
    assert _cli(["simulate", "--terrain", str(bad), "--out", str(tmp_path / "a")]) == 2
    assert "malformed" in capsys.readouterr().err
    assert not (tmp_path / "a").exists()


def test_cli_refuses_folder_with_bags_unless_overwrite(tmp_path, capsys):
    out = tmp_path / "out"
    (out / "old").mkdir(parents=True)
    (out / "old" / "metadata.yaml").write_text("rosbag2_bagfile_information: {}\n")
    assert _cli(["simulate", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "would replace 1 earlier result in" in err and "'old'" in err and "--overwrite" in err
    assert (out / "old").exists()


def test_cli_simulate_writes_bags(tmp_path, capsys):
    out = tmp_path / "out"
    args = [
        "simulate",
        "--terrain",
        "pavement",
        "--speed",
        "1.5",
        "--out",
        str(out),
        "--marker-distance",
        "4",
        "--resolution",
        "424x240",
    ]
    assert _cli(args) == 0
    assert "pavement_1.5_r000" in capsys.readouterr().out
    meta = json.loads(Path(out / "pavement_1.5_r000" / "trial.json").read_text())
    assert meta["camera"]["width"] == 424
    stamp = (out / "pavement_1.5_r000" / "trial.json").stat().st_mtime_ns
    assert _cli(args + ["--resume"]) == 0  # the same trial: kept, nothing recorded
    assert "pavement_1.5_r000" in capsys.readouterr().out
    assert (out / "pavement_1.5_r000" / "trial.json").stat().st_mtime_ns == stamp
    assert _cli(args + ["--resume", "--overwrite"]) == 2
    assert "exclude each other" in capsys.readouterr().err
    assert _cli(args + ["--overwrite"]) == 0
    assert (out / "pavement_1.5_r000" / "trial.json").stat().st_mtime_ns != stamp


def _imu_accel(bag: Path) -> np.ndarray:
    with AnyReader([bag], default_typestore=TYPESTORE) as reader:
        conns = [c for c in reader.connections if c.topic == DEFAULT_TOPICS.imu]
        msgs = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages(connections=conns)]
    return np.array([[m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z] for m in msgs])


@pytest.mark.slow  # four rendered trials: 40-60 s; the runner itself is covered by tests/test_parallel.py
def test_parallel_grid_equals_serial_grid(tmp_path, capsys):
    args = [
        "simulate",
        "--terrain",
        "grass,dirt_rocks",
        "--speed",
        "1.5",
        "--marker-distance",
        "4",
        "--resolution",
        "424x240",
        "--seed",
        "3",
    ]
    assert _cli([*args, "--out", str(tmp_path / "serial")]) == 0
    assert _cli([*args, "--out", str(tmp_path / "parallel"), "--jobs", "2"]) == 0
    capsys.readouterr()
    for trial in ("grass_1.5_r000", "dirt_rocks_1.5_r000"):
        np.testing.assert_array_equal(
            _imu_accel(tmp_path / "serial" / trial), _imu_accel(tmp_path / "parallel" / trial)
        )
    assert not list((tmp_path / "parallel").glob(".partial-*"))


def test_grid_grows_by_first_run_with_the_same_trials():
    from stability_nav.envs.trial import PAPER_SPEEDS_MPS
    from stability_nav.envs.trial_bags import GridSpec
    from stability_nav.errors import ConfigError
    from stability_nav.terrain import TERRAIN_CLASSES

    terrains = [TERRAIN_CLASSES["grass"], TERRAIN_CLASSES["dirt"]]
    whole = GridSpec(terrains=terrains, speeds_mps=PAPER_SPEEDS_MPS, runs=4, seed=3).trials()
    grown = GridSpec(terrains=terrains, speeds_mps=PAPER_SPEEDS_MPS, runs=4, seed=3, first_run=2).trials()
    assert grown == [t for t in whole if t.run >= 2] and len(grown) == 12
    with pytest.raises(ConfigError, match="first_run = 4 must lie in"):
        GridSpec(terrains=terrains, speeds_mps=PAPER_SPEEDS_MPS, runs=4, first_run=4)


def test_grid_resume_records_only_the_missing_or_changed_trials(tmp_path):
    from dataclasses import replace

    from stability_nav.envs.sensors import ImuNoise
    from stability_nav.envs.trial import TrialConfig
    from stability_nav.envs.trial_bags import GridSpec, recorded_summary, simulate_grid
    from stability_nav.marker import MarkerSpec
    from stability_nav.terrain import TERRAIN_CLASSES

    base = TrialConfig(terrain=TERRAIN_CLASSES["dirt"], marker=MarkerSpec(distance_m=3.0), render=False)
    one = GridSpec(terrains=[TERRAIN_CLASSES["dirt"]], speeds_mps=[1.5], runs=1, base=base)
    first = simulate_grid(one, tmp_path)
    stamp = (tmp_path / "dirt_1.5_r000" / "trial.json").stat().st_mtime_ns
    recorded = []
    grown = simulate_grid(replace(one, runs=2), tmp_path, resume=True, progress=recorded.append)
    assert [t.trial_id for t in recorded] == ["dirt_1.5_r001"]  # run 0 kept, run 1 recorded
    assert [p.name for p, _ in grown] == ["dirt_1.5_r000", "dirt_1.5_r001"] and grown[0] == first[0]
    assert (tmp_path / "dirt_1.5_r000" / "trial.json").stat().st_mtime_ns == stamp
    noisier = replace(base, imu_noise=ImuNoise(gyro_std_radps=0.01))
    assert recorded_summary(replace(one, base=noisier).trials()[0], tmp_path) is None  # other noise: stale
    assert recorded_summary(one.trials()[0], tmp_path) == first[0][1]
    recorded.clear()
    simulate_grid(replace(one, runs=2, base=noisier), tmp_path, resume=True, progress=recorded.append)
    assert [t.trial_id for t in recorded] == ["dirt_1.5_r000", "dirt_1.5_r001"]
