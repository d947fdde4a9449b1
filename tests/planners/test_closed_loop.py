"""Closed-loop drives: the tracker follows straight and curved paths, metrics are finite, runs repeat exactly."""

from __future__ import annotations

import math

import numpy as np
import pytest

from stability_nav.errors import ConfigError, PlanningError
from stability_nav.estimator.path_labels.table import DriveLabeller
from stability_nav.maps import TerrainMap, generate_terrain_map
from stability_nav.planners.closed_loop import (
    PathTracker,
    TrackerConfig,
    drive_plan,
    realise_for_drive,
    straight_plan,
)
from stability_nav.planners.costmap import StabilityCostmap
from stability_nav.planners.plan import PlanResult
from stability_nav.planners.table import provisional_table


def _plan(xy: np.ndarray, limit: float) -> PlanResult:
    d = np.diff(xy, axis=0)
    yaw = np.append(np.arctan2(d[:, 1], d[:, 0]), np.arctan2(d[-1, 1], d[-1, 0]))
    wp = np.column_stack([xy, yaw, np.full(len(xy), limit)])
    length = float(np.hypot(*d.T).sum())
    return PlanResult(solved=True, planner="test", status="", waypoints=wp, time_s=length / limit, length_m=length)


@pytest.fixture(scope="module")
def pavement():
    """12 m x 12 m of pavement, start (2, 3) facing +x; realised once for all drives of the module."""
    tmap = TerrainMap(np.zeros((120, 120), np.int16), ("pavement",), 0.1, (2.0, 3.0, 0.0), (10.0, 3.0, 0.0), seed=5)
    return tmap, realise_for_drive(tmap)


@pytest.fixture(scope="module")
def rough():
    tmap = generate_terrain_map(3, 12.0, 0.1)
    return tmap, StabilityCostmap.from_terrain_map(tmap, provisional_table()), realise_for_drive(tmap)


def test_tracker_speed_law_respects_limits_and_brakes_to_rest():
    xy = np.column_stack([np.linspace(0, 10, 21), np.zeros(21)])
    wp = np.column_stack([xy, np.zeros(21), np.where(xy[:, 0] < 5, 1.5, 0.5)])
    tr = PathTracker(wp, TrackerConfig())
    a = 0.8 * TrackerConfig().robot.max_linear_accel_mps2
    assert tr.speed_ref(0.0) == pytest.approx(1.5)
    assert tr.speed_ref(5.2) <= 0.5 + 1e-9  # the slow part
    # the braking cap reaches 0.5 m/s where the slow part starts (x = 5 m)
    assert tr.speed_ref(4.6) == pytest.approx(math.sqrt(0.5**2 + 2 * a * 0.4))
    assert tr.speed_ref(2.0) == pytest.approx(1.5)
    assert tr.speed_ref(9.9) == pytest.approx(math.sqrt(2 * a * 0.1))
    assert tr.speed_ref(10.0) == 0.0


def test_tracker_refuses_degenerate_waypoints():
    with pytest.raises(PlanningError, match="one point"):
        PathTracker(np.array([[1.0, 1.0, 0.0, 1.0], [1.0, 1.0, 0.0, 1.0]]))
    with pytest.raises(PlanningError, match="speed limits"):
        PathTracker(np.array([[0.0, 0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]]))
    with pytest.raises(ConfigError, match="control_hz"):
        TrackerConfig(control_hz=0.0)


def test_straight_path_on_pavement_is_followed(pavement):
    tmap, world = pavement
    xy = np.column_stack([np.linspace(2, 8, 13), np.full(13, 3.0)])
    res = drive_plan(tmap, _plan(xy, 1.5), seed=0, world=world)
    s = res.summary()
    assert res.reached and res.status == "reached"
    assert s["xte_max_m"] < 0.1
    assert s["mean_speed_mps"] > 0.8
    assert math.hypot(res.samples["x"][-1] - 8.0, res.samples["y"][-1] - 3.0) < 0.8


def test_curved_path_on_pavement_is_followed(pavement):
    tmap, world = pavement
    th = np.linspace(-math.pi / 2, 0.0, 25)  # quarter circle of radius 3 m from (2, 3), heading +x, turning left
    xy = np.column_stack([2.0 + 3.0 * np.cos(th), 6.0 + 3.0 * np.sin(th)])
    xy = np.vstack([xy, [[5.0, 8.0]]])  # then 2 m straight up
    res = drive_plan(tmap, _plan(xy, 1.0), seed=0, world=world)
    s = res.summary()
    assert res.reached
    assert s["xte_max_m"] < 0.35, s["xte_max_m"]
    assert s["xte_mean_m"] < 0.15, s["xte_mean_m"]
    turned = np.unwrap(res.samples["yaw"])
    assert turned[-1] - turned[0] == pytest.approx(math.pi / 2, abs=0.35)


def test_drive_plan_metrics_are_finite_and_baseline_runs(rough):
    tmap, costmap, world = rough
    base = straight_plan(costmap, tmap.start, tmap.goal)
    assert base.waypoints[:, 3].max() == pytest.approx(1.5) and np.allclose(base.velocity_mps[[0, -1]], 0.0)
    assert base.instability_integral > 0
    res = drive_plan(tmap, base, seed=1, world=world, label_fn=DriveLabeller())
    s = res.summary()
    assert res.reached
    for k in ("time_to_goal_s", "predicted_mean", "predicted_max", "ssm_min_m", "fasm_mean_rad", "zmp_min_m"):
        assert math.isfinite(s[k]), k
    assert 0.0 <= s["predicted_mean"] <= s["predicted_max"] <= 1.0
    assert 0.0 <= s["ltr_abs_max"] <= 1.0 and s["windows"] == len(res.predicted) > 5
    assert s["c3_windows"] == 0 and s["c3_note"] == "camera off"


def test_same_seed_same_drive(rough):
    tmap, costmap, world = rough
    base = straight_plan(costmap, tmap.start, tmap.goal, speed_mps=1.0)
    cfg = TrackerConfig(max_time_s=4.0)  # a part of the drive is enough
    label_fn = DriveLabeller()
    a = drive_plan(tmap, base, seed=2, world=world, tracker=cfg, label_fn=label_fn)
    b = drive_plan(tmap, base, seed=2, world=world, tracker=cfg, label_fn=label_fn)
    assert a.status == b.status == "timeout"
    for k in a.samples:
        np.testing.assert_array_equal(a.samples[k], b.samples[k])
    np.testing.assert_array_equal(a.predicted, b.predicted)


def test_unsolved_plan_is_refused(rough):
    tmap, _, world = rough
    with pytest.raises(PlanningError, match="unsolved"):
        drive_plan(tmap, PlanResult(solved=False, planner="x", status="no path"), world=world)


def test_turning_windows_follow_the_yaw_rate():
    from stability_nav.planners.closed_loop import SAMPLE_KEYS, DriveResult

    t = np.arange(0.0, 10.0, 0.1)
    samples = {k: np.zeros_like(t) for k in SAMPLE_KEYS}
    samples["t_s"] = t
    samples["yaw"] = np.angle(np.exp(1j * np.where(t < 5, 0.0, 0.3 * (t - 5))))  # turns at 0.3 rad/s after 5 s
    wt = np.array([2.0, 3.0, 7.0, 8.0])
    res = DriveResult(
        True,
        9.0,
        10.0,
        "reached",
        9.0,
        10.0,
        samples,
        wt,
        np.array([0.1, 0.1, 0.5, 0.7]),
        np.full(4, np.nan),
        np.full(4, np.nan),
        None,
        "camera off",
        0,
        0,
    )
    np.testing.assert_allclose(res.window_yaw_rate(), [0.0, 0.0, 0.3, 0.3], atol=1e-9)
    s = res.summary()
    assert s["turning_windows"] == 2
    assert s["predicted_mean_straight"] == pytest.approx(0.1) and s["predicted_mean_turning"] == pytest.approx(0.6)


def test_a_drive_with_the_range_sensor_maps_the_ground_ahead_and_keeps_its_labels(rough):
    from stability_nav.envs.range_sensor import RangeSensorConfig

    tmap, costmap, world = rough
    base = straight_plan(costmap, tmap.start, tmap.goal, speed_mps=1.0)
    cfg = TrackerConfig(max_time_s=4.0)
    res = drive_plan(tmap, base, seed=3, world=world, tracker=cfg, label_fn=DriveLabeller(), sensor=RangeSensorConfig())
    assert len(res.hits) >= 35 and res.hits.n_hits > 1000  # 10 Hz scans over about 4 s
    imu_t = res.recording.imu.t_ns
    # on the recording's clock: the first scan at the instant the drive starts, one physics step before the first IMU
    assert 0 <= imu_t[0] - res.hits.scan_t_ns[0] <= 10_000_000 and res.hits.scan_t_ns[-1] <= imu_t[-1]
    g = res.elevation
    assert g.shape == tmap.shape and g.resolution_m == tmap.resolution_m and g.origin_m == tmap.origin_m
    (sx, sy, _), known = tmap.start, np.isfinite(g.layers["elevation"])
    rows, cols, _ = g.world_to_cell(np.array([sx + 3.0, sx - 1.5]), np.array([sy, sy]))
    assert known[rows[0], cols[0]] and not known[rows[1], cols[1]]  # ahead of the start sensed, behind it not
    assert len(res.labels) == len(res.predicted) and np.array_equal(res.labels.columns["instability"], res.predicted)
    plain = drive_plan(tmap, base, seed=3, world=world, tracker=cfg)
    assert plain.hits is None and plain.elevation is None and plain.labels is None
    np.testing.assert_array_equal(plain.samples["x"], res.samples["x"])  # sensing changes nothing of the drive


def test_a_camera_drive_says_how_its_camera_is_mounted_so_the_compensated_c3_counts():
    tmap = TerrainMap(np.zeros((80, 120), np.int16), ("pavement",), 0.1, (2.0, 4.0, 0.0), (10.0, 4.0, 0.0), seed=5)
    xy = np.column_stack([np.linspace(2, 10, 17), np.full(17, 4.0)])
    from stability_nav.robot import RobotParams

    cfg = TrackerConfig(max_time_s=2.6)
    label_fn = DriveLabeller(camera=True, c3="compensated")
    res = drive_plan(tmap, _plan(xy, 1.0), seed=0, camera=True, tracker=cfg, label_fn=label_fn)
    assert res.n_frames > 120 and res.c3_note == ""  # "" : counted, no "no C3 (camera mounting unknown)"
    assert res.recording.metadata["camera_mount"] == RobotParams().camera_mount_record()
    assert np.isfinite(res.c3).sum() >= 2 and np.all(res.c3[np.isfinite(res.c3)] >= 0)
    with pytest.raises(ConfigError, match="not known"):
        DriveLabeller(c3="median")
