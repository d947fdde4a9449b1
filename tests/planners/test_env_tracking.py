"""The planner as a controller of RoughTerrainNav-v0 (planners/env_tracking.py): it plans each episode's map (or,
sensed, replans on the near-to-far map of what the range sensor saw) and tracks the plan to the goal."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from stability_nav.envs.nav_env import RoughTerrainNavEnv
from stability_nav.errors import ConfigError, PlanningError
from stability_nav.estimator.near2far.model import load_near2far
from stability_nav.planners.env_tracking import PlannedPathController, SensedPlanController
from stability_nav.rl.evaluation import run_episode

#: The near-to-far model the RL experiment's room study plans with (tracked beside it, with its card).
NEAR2FAR = Path(__file__).resolve().parents[2] / "experiments" / "rl" / "near2far" / "near2far.pt"


def test_it_plans_every_episodes_map_and_reaches_its_goal():
    env = RoughTerrainNavEnv(map_seed=(1000, 1001), map_size_m=10.0, max_episode_seconds=20.0, estimator=None)
    ctrl = PlannedPathController(env, threshold=0.3)
    plans = []
    for seed in (0, 1, 2):
        ep = run_episode(env, ctrl, seed=seed)
        assert ep["end"] == "goal"
        plans.append((env.terrain_map.seed, ctrl.plan))
    env.close()
    # a new episode plans again, on the map it drew
    assert len({id(p) for _, p in plans}) == 3
    for map_seed, p in plans:
        assert p.solved and p.waypoints[0][:2] == pytest.approx(
            RoughTerrainNavEnv(map_seed=map_seed, map_size_m=10.0, estimator=None).terrain_map.start[:2], abs=1e-6
        )


def test_an_unplannable_map_is_a_planning_error():
    env = RoughTerrainNavEnv(map_seed=1000, map_size_m=10.0, estimator=None)
    env.reset(seed=0)
    ctrl = PlannedPathController(env, threshold=1e-6)  # no speed level is allowed anywhere
    with pytest.raises(PlanningError, match="untraversable"):
        ctrl.action(None)
    env.close()


# ----------------------------------------------------------------------------- sensed


@pytest.fixture(scope="module")
def near2far():
    return load_near2far(NEAR2FAR)


def sensed_env(**kw) -> RoughTerrainNavEnv:
    return RoughTerrainNavEnv(
        map_seed=1000, map_size_m=10.0, max_episode_seconds=20.0, estimator=None, terrain_obs="sensed", **kw
    )


def test_the_sensed_planner_replans_as_it_senses_and_reaches_the_goal(near2far):
    env = sensed_env()
    ctrl = SensedPlanController(env, near2far, threshold=0.1, replan_period_s=1.0)
    assert ctrl.prior == near2far.training_data["label_level_means"]
    ep = run_episode(env, ctrl, seed=0)
    assert ep["end"] == "goal"
    # one plan at the start, then one a second
    assert ctrl.plans == pytest.approx(np.ceil(ep["episode_s"]), abs=1)
    np.testing.assert_allclose(ctrl.path[-1], env.terrain_map.goal[:2], atol=1e-9)
    first = ctrl.plans
    run_episode(env, ctrl, seed=1)  # a new episode counts its own plans
    assert 0 < ctrl.plans <= first + 2
    env.close()


def test_a_switch_margin_keeps_the_current_path_unless_a_replan_beats_it_by_the_margin(near2far, monkeypatch):
    from stability_nav.planners import reference

    env = sensed_env()
    env.reset(seed=0)
    ctrl = SensedPlanController(env, near2far, threshold=0.2, switch_margin=0.05)
    for _ in range(11):  # the first plan, then a replan at 1 s that finds no path 5 % cheaper
        env.step(ctrl.action(None))
    assert ctrl.plans == 2 and ctrl.switches == 1
    kept = ctrl.path
    np.testing.assert_allclose(kept[0], env.sim.position_m[:2], atol=0.3)  # the rest, from where the robot was
    found = reference.grid_optimal_path

    def cheaper(cf, start, goal, *args):  # a straight path whose objective is a tenth of any other
        path = found(cf, start, goal, *args)
        return dataclasses.replace(path, cost=path.cost / 10.0, xy=np.vstack([path.xy[0], path.xy[-1]]))

    monkeypatch.setattr(reference, "grid_optimal_path", cheaper)
    ctrl._next_plan_s = -1.0  # due
    ctrl.action(None)
    assert ctrl.plans == 3 and ctrl.switches == 2 and len(ctrl.path) == 2  # it took the new path
    with pytest.raises(ConfigError, match="switch_margin"):
        SensedPlanController(env, near2far, switch_margin=-0.1)
    env.close()


def test_the_sensed_cost_map_is_the_prediction_over_the_sensed_ground_and_the_prior_elsewhere(near2far):
    from stability_nav.planners.run import predicted_costmap

    env = sensed_env()
    env.reset(seed=0)
    ctrl = SensedPlanController(env, near2far, prior=(0.01, 0.02, 0.03), threshold=0.1)
    for _ in range(15):
        env.step(ctrl.action(None))
    elevation = env.sensed_elevation()
    assert np.isfinite(elevation.layers["elevation"]).mean() > 0.02  # it has seen ground ahead
    predicted = predicted_costmap(near2far, elevation).instability
    cm = ctrl.costmap()
    known = np.isfinite(predicted)
    assert known.any() and (~known).any()
    np.testing.assert_allclose(cm.instability[1:][known[1:]], predicted[1:][known[1:]], rtol=1e-6)
    for k, v in enumerate((0.01, 0.02, 0.03)):
        np.testing.assert_allclose(cm.instability[k][~known[k]], v)
    # the lowest level never exceeds the threshold: no cell is untraversable, also under the robot
    assert cm.instability[0].max() <= 0.1 + 1e-7
    env.close()


def test_the_sensed_planner_refuses_what_it_cannot_plan_with(near2far):
    with pytest.raises(ConfigError, match="terrain_obs='sensed'"):
        SensedPlanController(RoughTerrainNavEnv(map_seed=1000, map_size_m=10.0, estimator=None), near2far)
    env = sensed_env()
    with pytest.raises(ConfigError, match="one instability in \\[0, 1\\] per speed level"):
        SensedPlanController(env, near2far, prior=(0.1, 0.2))
    with pytest.raises(ConfigError, match="one instability in \\[0, 1\\] per speed level"):
        SensedPlanController(env, near2far, prior=(0.1, 0.2, 1.5))
    with pytest.raises(ConfigError, match="replan_period_s"):
        SensedPlanController(env, near2far, replan_period_s=0.0)
    with pytest.raises(ConfigError, match="weight"):
        SensedPlanController(env, near2far, weight=-1.0)
    older = dataclasses.replace(
        near2far, training_data={k: v for k, v in near2far.training_data.items() if k != "label_level_means"}
    )
    with pytest.raises(ConfigError, match="label_level_means"):
        SensedPlanController(env, older)
    env.close()


def test_the_oracle_env_has_no_sensed_elevation():
    env = RoughTerrainNavEnv(map_seed=1000, map_size_m=10.0, estimator=None)
    env.reset(seed=0)
    assert env.terrain_obs == "oracle" and env.sensed_elevation() is None
    env.close()


def test_a_robot_off_the_map_is_a_planning_error(near2far):
    import mujoco

    env = sensed_env()
    env.reset(seed=0)
    ctrl = SensedPlanController(env, near2far)
    ctrl.action(None)  # plans from the start
    env.sim.data.qpos[:2] = (-50.0, -50.0)
    mujoco.mj_forward(env.sim.model, env.sim.data)
    ctrl._next_plan_s = -1.0  # due
    with pytest.raises(PlanningError, match="off the map"):
        ctrl.action(None)
    env.close()
