from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest

from stability_nav.envs.sim import MemorySink
from stability_nav.envs.trial import TrialConfig, run_trial
from stability_nav.errors import ConfigError
from stability_nav.marker import MarkerSpec
from stability_nav.terrain import TERRAIN_CLASSES


@pytest.fixture(scope="module")
def pavement_physics():
    cfg = TrialConfig(terrain=TERRAIN_CLASSES["pavement"], speed_mps=1.0, render=False)
    sink = MemorySink()
    return cfg, run_trial(cfg, sink), sink.arrays()


def test_holds_commanded_speed_and_drives_straight(pavement_physics):
    cfg, summary, a = pavement_physics
    t = (a["odom_t"] - a["odom_t"][0]) / 1e9
    steady = (t > summary.drive_start_s + 1.5) & (t < summary.drive_end_s)
    v = a["odom_lin"][steady, 0]
    assert abs(v.mean() - cfg.speed_mps) < 0.05 * cfg.speed_mps
    assert summary.reached_stop and abs(summary.final_lateral_offset_m) < 0.1 and abs(summary.final_yaw_deg) < 2


def test_imu_is_exactly_200hz_and_reads_gravity_at_rest(pavement_physics):
    cfg, summary, a = pavement_physics
    assert np.all(np.diff(a["imu_t"]) == 5_000_000)
    rest = (a["imu_t"] - a["imu_t"][0]) / 1e9 < summary.drive_start_s - 0.1
    assert abs(a["imu_accel"][rest, 2].mean() - 9.81) < 0.05
    assert np.all(np.abs(a["imu_accel"][rest, :2].mean(axis=0)) < 0.05)
    assert np.all(np.diff(a["gps_t"]) == 100_000_000) and np.all(np.diff(a["odom_t"]) == 20_000_000)


def test_same_seed_gives_identical_imu_and_other_seed_differs():
    cfg = TrialConfig(
        terrain=TERRAIN_CLASSES["dirt_rocks"], speed_mps=1.5, render=False, marker=MarkerSpec(distance_m=5.0)
    )
    runs = []
    for c in (cfg, cfg, replace(cfg, seed=1)):
        sink = MemorySink()
        run_trial(c, sink)
        runs.append(sink.arrays())
    assert np.array_equal(runs[0]["imu_accel"], runs[1]["imu_accel"])
    assert np.array_equal(runs[0]["imu_gyro"], runs[1]["imu_gyro"])
    assert not np.array_equal(runs[0]["imu_accel"][:500], runs[2]["imu_accel"][:500])


def test_vibration_rises_with_roughness_from_physics_alone():
    stds = []
    for name in ("pavement", "grass", "dirt", "dirt_rocks"):
        cfg = TrialConfig(terrain=TERRAIN_CLASSES[name], speed_mps=1.5, render=False)
        sink = MemorySink()
        summary = run_trial(cfg, sink)
        a = sink.arrays()
        t = (a["imu_t"] - a["imu_t"][0]) / 1e9
        stds.append(a["imu_accel"][(t > summary.drive_start_s + 1) & (t < summary.drive_end_s), 2].std())
    assert stds == sorted(stds), stds


@pytest.mark.slow  # renders and detects every camera frame of a trial: about 30 s
def test_marker_detected_in_95_percent_of_frames_on_pavement():
    cfg = TrialConfig(terrain=TERRAIN_CLASSES["pavement"], speed_mps=1.5)
    sink = MemorySink()
    run_trial(cfg, sink)
    detector = cv2.aruco.ArucoDetector(
        cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_6X6_250), cv2.aruco.DetectorParameters()
    )
    hits = 0
    for jpeg in sink.images:
        grey = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_GRAYSCALE)
        _, ids, _ = detector.detectMarkers(grey)
        hits += ids is not None and cfg.marker.marker_id in ids.ravel()
    assert len(sink.images) > 400 and np.all(np.abs(np.diff(sink.image_t) - 1e9 / 60) <= 1)
    assert hits / len(sink.images) >= 0.95


def test_speed_beyond_limit_is_refused():
    with pytest.raises(ConfigError, match="beyond|outside the robot's range"):
        TrialConfig(terrain=TERRAIN_CLASSES["dirt"], speed_mps=2.0)
