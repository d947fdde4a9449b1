"""The scripted controllers (rl/controllers.py): speed from the height patch's roughness ahead, or per true class."""

from __future__ import annotations

import math

import numpy as np
import pytest

from stability_nav.envs.nav_env import HEAD_SIZE, observation_size
from stability_nav.errors import ConfigError
from stability_nav.rl.controllers import (
    LAST_ACTION_INDEX,
    ClassSpeedSeeker,
    GoalSeeker,
    RoughnessWindow,
    TerrainAwareSeeker,
    patch_roughness_m,
)
from stability_nav.rl.evaluation import evaluate_controller

P = 8


def _obs(heights: np.ndarray, last_speed: float = 1.0, classes: float = 0.0) -> np.ndarray:
    """A raw observation facing the goal with the (P, P) patch ``heights`` (m) and a previous forward command."""
    obs = np.zeros(observation_size(P), np.float32)
    obs[0] = 1.0  # goal straight ahead
    obs[LAST_ACTION_INDEX] = last_speed
    obs[HEAD_SIZE : HEAD_SIZE + P * P] = heights.ravel()
    obs[HEAD_SIZE + P * P :] = classes
    return obs


def _bumps(amplitude_m: float) -> np.ndarray:
    """A chequerboard of +-amplitude (m): every second difference along either axis is 4 x amplitude."""
    i, j = np.indices((P, P))
    return amplitude_m * np.where((i + j) % 2, 1.0, -1.0)


def test_a_plane_is_smooth_and_bumps_score_their_curvature():
    f, lft = np.meshgrid(np.arange(P), np.arange(P), indexing="ij")
    ramp = 0.1 * f - 0.05 * lft + 0.3  # any slope: a plane
    assert patch_roughness_m(_obs(ramp)) == pytest.approx(0.0, abs=1e-6)
    assert patch_roughness_m(_obs(_bumps(0.01))) == pytest.approx(0.08)  # 4 cm along + 4 cm across
    rows = np.zeros((P, P))
    rows[5:] = _bumps(0.05)[5:]  # bumps beyond the window's 4 nearest rows do not count
    assert patch_roughness_m(_obs(rows)) == pytest.approx(0.0, abs=1e-6)
    cols = np.zeros((P, P))
    cols[:, :2] = _bumps(0.05)[:, :2]  # nor outside its 4 central columns
    assert patch_roughness_m(_obs(cols)) == pytest.approx(0.0, abs=1e-6)
    batch = np.stack([_obs(ramp), _obs(_bumps(0.01))])
    np.testing.assert_allclose(patch_roughness_m(batch), [0.0, 0.08], atol=1e-6)


def test_speed_falls_linearly_from_smooth_to_rough_ground_and_ignores_the_class_ids():
    ctrl = TerrainAwareSeeker(max_speed=1.0, min_speed=0.25, smooth_m=0.04, rough_m=0.08)
    smooth, mid, rough = _obs(_bumps(0.0025)), _obs(_bumps(0.0075)), _obs(_bumps(0.02))  # 2, 6, 16 cm
    speeds = [float(ctrl.action(o)[0]) for o in (smooth, mid, rough)]
    assert speeds == pytest.approx([1.0, 0.625, 0.25])
    assert ctrl.action(_obs(_bumps(0.02), classes=2.0))[0] == pytest.approx(0.25)  # the class ids change nothing
    np.testing.assert_allclose(ctrl.action(smooth)[1], GoalSeeker().action(smooth)[1])  # GoalSeeker's steering


def test_the_command_rises_at_most_rise_per_step_and_falls_at_once():
    ctrl = TerrainAwareSeeker(rise_per_step=0.05)
    flat = np.zeros((P, P))
    assert ctrl.action(_obs(flat, last_speed=1 / 3))[0] == pytest.approx(1 / 3 + 0.05)
    assert ctrl.action(_obs(flat, last_speed=0.0))[0] == pytest.approx(0.05)  # from standstill
    assert ctrl.action(_obs(_bumps(0.05), last_speed=1.0))[0] == pytest.approx(1 / 3)  # brakes at once


def test_bad_settings_are_config_errors():
    for bad in (
        {"min_speed": 0.0},
        {"min_speed": 0.9, "max_speed": 0.5},
        {"smooth_m": 0.08, "rough_m": 0.05},
        {"rough_m": math.inf},
        {"rise_per_step": 0.0},
    ):
        with pytest.raises(ConfigError):
            TerrainAwareSeeker(**bad)
    with pytest.raises(ConfigError, match="rows and cols"):
        RoughnessWindow(rows=2)


def test_on_the_sensed_patch_only_known_points_count_and_unknown_ground_is_rough():
    bumps = _bumps(0.01)
    full = _obs(bumps, classes=1.0)  # the second block is the known mask: all sensed
    assert patch_roughness_m(full, terrain_obs="sensed") == pytest.approx(patch_roughness_m(full))
    known = np.ones((P, P))
    known[1, 3] = 0.0  # one unknown point of the window, its height the fill value 0
    flat = np.zeros((P, P))
    flat[1, 3] = 0.3  # even a 30 cm value there is not read
    masked = _obs(flat)
    masked[HEAD_SIZE + P * P :] = known.ravel()
    assert patch_roughness_m(masked, terrain_obs="sensed") == pytest.approx(0.0, abs=1e-9)
    assert patch_roughness_m(masked) > 0.1  # read as an oracle patch, the point would count
    unknown = _obs(np.zeros((P, P)), classes=0.0)  # nothing sensed
    assert np.isnan(patch_roughness_m(unknown, terrain_obs="sensed"))
    ctrl = TerrainAwareSeeker(terrain_obs="sensed")
    assert ctrl.action(unknown)[0] == pytest.approx(ctrl.min_speed)  # unknown ground: driven as rough
    assert ctrl.action(_obs(np.zeros((P, P)), classes=1.0))[0] == pytest.approx(1.0)  # sensed and flat: full speed
    assert ctrl.params()["terrain_obs"] == "sensed"
    with pytest.raises(ConfigError, match="terrain_obs"):
        TerrainAwareSeeker(terrain_obs="camera")


@pytest.mark.parametrize("terrain_obs", ["oracle", "sensed"])
def test_terrain_aware_seeker_reaches_the_goal_of_a_generated_map(terrain_obs):
    env_kwargs = {"map_size_m": 10.0, "max_episode_seconds": 20.0, "estimator": None, "terrain_obs": terrain_obs}
    res = evaluate_controller(TerrainAwareSeeker(terrain_obs=terrain_obs), env_kwargs, map_seeds=(1000,))
    fast = evaluate_controller(GoalSeeker(), env_kwargs, map_seeds=(1000,))
    assert res["episodes"][0]["end"] == "goal"
    assert res["summary"]["time_to_goal_s"] >= fast["summary"]["time_to_goal_s"]  # never faster than full speed


def _class_obs(ids: np.ndarray, last_speed: float = 1.0) -> np.ndarray:
    """An oracle observation with the (P, P) class ids ``ids`` and a flat patch."""
    obs = _obs(np.zeros((P, P)), last_speed)
    obs[HEAD_SIZE + P * P : HEAD_SIZE + 2 * P * P] = ids.ravel()
    return obs


def test_class_speed_seeker_slows_for_the_slowest_class_in_its_window_only():
    ctrl = ClassSpeedSeeker((1.0, 0.9, 0.25, 0.5))
    ids = np.zeros((P, P))
    assert ctrl.action(_class_obs(ids))[0] == pytest.approx(1.0)
    rim = ids.copy()
    rim[3, 3] = 3  # inside the window (rows 0-3, central columns 2-5)
    assert ctrl.action(_class_obs(rim))[0] == pytest.approx(0.5)
    far = ids.copy()
    far[5, 3], far[0, 0] = 2, 2  # a row beyond the window, a column beside it
    assert ctrl.action(_class_obs(far))[0] == pytest.approx(1.0)
    outside = np.full((P, P), -1.0)  # off the map: the fastest class speed
    assert ctrl.speed_fraction(_class_obs(outside)) == pytest.approx(1.0)
    # the command rises at most rise_per_step above the previous one, as TerrainAwareSeeker's
    assert ctrl.action(_class_obs(ids, last_speed=0.25))[0] == pytest.approx(0.3)
    batch = np.stack([_class_obs(ids), _class_obs(rim)])
    np.testing.assert_allclose(ctrl.speed_fraction(batch), [1.0, 0.5])


def test_class_speed_seeker_refuses_bad_tables_and_unknown_class_ids():
    with pytest.raises(ConfigError, match="empty"):
        ClassSpeedSeeker(())
    with pytest.raises(ConfigError, match="fraction"):
        ClassSpeedSeeker((1.0, 0.0))
    with pytest.raises(ConfigError, match="class id 3"):
        ClassSpeedSeeker((1.0, 0.5)).action(_class_obs(np.full((P, P), 3.0)))
    assert ClassSpeedSeeker((1.0, 0.5)).params()["speeds"] == [1.0, 0.5]
