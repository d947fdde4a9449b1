"""Curved field trials: the commanded profile of each path kind, the board kept in view, straight unchanged."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from stability_nav.envs.paths import PATH_KINDS, PathSpec, place_board, plan
from stability_nav.envs.sim import MemorySink
from stability_nav.envs.trial import TrialConfig, run_trial
from stability_nav.envs.trial_bags import trial_metadata
from stability_nav.envs.world import CameraSpec
from stability_nav.errors import ConfigError
from stability_nav.marker import MarkerSpec
from stability_nav.robot import SCOUT2
from stability_nav.terrain import TERRAIN_CLASSES

VMAX = SCOUT2.max_linear_speed_mps


def test_each_kind_gives_its_commanded_profile():
    t = np.arange(0.0, 30.0, 0.01)
    arc = PathSpec("arc", yaw_rate_radps=-0.4, duration_s=3.0)
    assert np.all(arc.yaw_target(t[t < 3.0]) == -0.4) and np.all(arc.yaw_target(t[t >= 3.0]) == 0.0)
    assert np.all(arc.speed_target(t[t < 3.0], 1.0, VMAX) == 1.0) and arc.speed_target(np.array([3.0]), 1, VMAX) == 0
    s = PathSpec("s_curve", yaw_rate_radps=0.3, duration_s=6.0)
    w = s.yaw_target(t)
    assert np.all(w[t < 3.0] == 0.3) and np.all(w[(t >= 3.0) & (t < 6.0)] == -0.3) and np.all(w[t >= 6.0] == 0)
    slalom = PathSpec("slalom", yaw_rate_radps=0.5, period_s=8.0)
    w = slalom.yaw_target(t)
    inside = t < slalom.drive_s()
    np.testing.assert_allclose(w[inside], 0.5 * np.sin(2 * np.pi * t[inside] / 8.0))
    steps = PathSpec("speed_steps", speed_factors=(0.5, 1.0, 2.0), step_s=2.0)
    v = steps.speed_target(t, 1.0, VMAX)
    assert steps.drive_s() == 6.0 and np.all(steps.yaw_target(t) == 0)
    assert set(np.unique(v[t < 2])) == {0.5} and set(np.unique(v[(t >= 4) & (t < 6)])) == {VMAX}  # clamped
    straight = PathSpec()
    assert not straight.curved and np.all(straight.yaw_target(t) == 0)
    assert set(PATH_KINDS) == {"straight", "arc", "s_curve", "slalom", "speed_steps"}


def test_plan_ramps_the_yaw_rate_and_turns_as_commanded():
    p = plan(PathSpec("arc", yaw_rate_radps=0.5, duration_s=4.0, yaw_accel_radps2=0.5), 1.0, VMAX, 1.0)
    assert np.abs(np.diff(p["w"])).max() <= 0.5 * 0.05 + 1e-12
    assert 0.5 * 4.0 - 0.5 < p["yaw"][-1] < 0.5 * 4.0  # 2 rad less the ramps


def test_board_stays_in_view_on_every_planned_pose():
    p = plan(PathSpec("arc", yaw_rate_radps=0.5), 1.0, VMAX, 1.0)
    b = place_board(p, camera_forward_m=0.42, half_fov_rad=np.radians(45), board_m=1.3, min_distance_m=2.0)
    cam = np.column_stack([p["x"], p["y"]]) + 0.42 * np.column_stack([np.cos(p["yaw"]), np.sin(p["yaw"])])
    bearing = np.angle(np.exp(1j * (np.arctan2(b.y_m - cam[:, 1], b.x_m - cam[:, 0]) - p["yaw"])))
    assert np.degrees(np.abs(bearing)).max() < 45 - 8 and b.distance_range_m[0] >= 2.0 and b.margin_deg >= 8
    with pytest.raises(ConfigError, match="in view"):
        long = plan(PathSpec("arc", yaw_rate_radps=0.5, duration_s=8.0), 1.0, VMAX, 1.0)
        place_board(long, camera_forward_m=0.42, half_fov_rad=np.radians(45), board_m=1.3, min_distance_m=2.0)


def test_yaw_rate_beyond_the_robot_is_refused():
    with pytest.raises(ConfigError, match="--yaw-rate"):
        TrialConfig(TERRAIN_CLASSES["dirt"], path=PathSpec("arc", yaw_rate_radps=0.9))
    with pytest.raises(ConfigError, match="not known"):
        PathSpec("circle")


def test_straight_stays_the_paper_trial():
    base = TrialConfig(TERRAIN_CLASSES["dirt"], speed_mps=1.0, seed=4, marker=MarkerSpec(distance_m=5.0), render=False)
    explicit = TrialConfig(
        TERRAIN_CLASSES["dirt"],
        speed_mps=1.0,
        seed=4,
        marker=MarkerSpec(distance_m=5.0),
        render=False,
        path=PathSpec("straight"),
    )
    assert explicit == base and explicit.trial_id == "dirt_1.0_r000" and explicit.world() == base.world()
    a, b = MemorySink(), MemorySink()
    sa, sb = run_trial(base, a), run_trial(explicit, b)
    assert sa == sb and sa.reached_stop
    for k, v in a.arrays().items():
        np.testing.assert_array_equal(v, b.arrays()[k])
    meta = trial_metadata(base, sa).to_dict()
    assert "path" not in meta and "board" not in meta and meta["marker"]["position_m"] == [5.0, 0.0, 0.7]


def test_short_arc_trial_keeps_the_marker_in_view():
    cfg = TrialConfig(
        TERRAIN_CLASSES["pavement"],
        speed_mps=1.0,
        camera=CameraSpec(width=424, height=240),
        path=PathSpec("arc", yaw_rate_radps=0.5),
        idle_s=0.3,
        stop_s=0.3,
    )
    sink = MemorySink()
    summary = run_trial(cfg, sink)
    assert cfg.trial_id == "pavement_1.0_arc0.50_r000" and summary.final_yaw_deg > 25
    detector = cv2.aruco.ArucoDetector(
        cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_6X6_250), cv2.aruco.DetectorParameters()
    )
    hits = 0
    for jpeg in sink.images:
        _, ids, _ = detector.detectMarkers(cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_GRAYSCALE))
        hits += ids is not None and cfg.marker.marker_id in ids.ravel()
    assert len(sink.images) > 100 and hits / len(sink.images) >= 0.9
    meta = trial_metadata(cfg, summary).to_dict()
    b = cfg.board()
    assert meta["path"]["kind"] == "arc" and meta["marker"]["position_m"] == [b.x_m, b.y_m, 0.7]


def test_simulate_refuses_a_path_the_board_cannot_follow(tmp_path, capsys):
    from stability_nav.app.cli import main

    rc = main(["simulate", "--out", str(tmp_path / "o"), "--path", "arc", "--yaw-rate", "0.5", "--duration", "9"])
    err = capsys.readouterr().err
    assert rc != 0 and "keeps the marker in view" in err and err.count("ERROR") == 1
    assert not list((tmp_path / "o").glob("*/metadata.yaml"))


def test_the_curved_grid_keeps_every_board_in_view_at_every_paper_speed():
    from dataclasses import replace

    from stability_nav.envs.paths import CURVED_GRID
    from stability_nav.envs.trial import PAPER_SPEEDS_MPS

    base = TrialConfig(terrain=TERRAIN_CLASSES["dirt"])
    assert len({p.tag for p in CURVED_GRID}) == len(CURVED_GRID)  # trial ids stay unique in one folder
    assert max(abs(p.yaw_rate_radps) for p in CURVED_GRID if p.kind == "arc") <= SCOUT2.max_angular_speed_radps
    for p in CURVED_GRID:
        for v in PAPER_SPEEDS_MPS:
            assert replace(base, path=p, speed_mps=v).board().margin_deg > 0


def test_a_grid_of_paths_records_each_path_per_cell_and_run():
    from stability_nav.envs.paths import CURVED_GRID
    from stability_nav.envs.trial_bags import GridSpec

    grid = GridSpec(terrains=[TERRAIN_CLASSES["grass"]], speeds_mps=[0.5, 1.0], runs=2, paths=CURVED_GRID)
    trials = grid.trials()
    assert len(trials) == 2 * 2 * len(CURVED_GRID) and len({t.trial_id for t in trials}) == len(trials)
    assert {t.path for t in trials} == set(CURVED_GRID)
    plain = GridSpec(terrains=[TERRAIN_CLASSES["grass"]], speeds_mps=[0.5], runs=1).trials()
    assert [t.trial_id for t in plain] == ["grass_0.5_r000"] and not plain[0].path.curved


def test_a_trial_id_says_whether_its_path_is_curved_for_every_class_and_path():
    from stability_nav.envs.paths import CURVED_GRID
    from stability_nav.envs.trial import is_curved_trial_id
    from stability_nav.envs.trial_bags import GridSpec

    grid = GridSpec(
        terrains=list(TERRAIN_CLASSES.values()), speeds_mps=[0.5, 1.5], runs=1, paths=(PathSpec(), *CURVED_GRID)
    )
    trials = grid.trials()
    assert any("_" in t.terrain.name for t in trials) and any("_" in t.path.tag for t in trials if t.path.curved)
    assert [is_curved_trial_id(t.trial_id) for t in trials] == [t.path.curved for t in trials]
    assert is_curved_trial_id("dirt_rocks_0.5_speed_steps_r000") and not is_curved_trial_id("dirt_rocks_1.5_r027")


def test_simulate_path_curved_is_the_whole_curved_grid():
    from stability_nav.app.cli.simulate import parse_path, parse_terrains
    from stability_nav.envs.paths import CURVED_GRID

    assert parse_path("curved", 0.25, None, 8.0) == list(CURVED_GRID)
    assert parse_path("arc", 0.3, None, 8.0) == [PathSpec("arc", 0.3)]
    from pathlib import Path

    gravel = Path(__file__).resolve().parents[2] / "experiments" / "terrains" / "gravel.yaml"
    names = [t.name for t in parse_terrains(["all", str(gravel)])]
    assert names == [*TERRAIN_CLASSES, "gravel"]
