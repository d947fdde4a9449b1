"""The planner as a controller of RoughTerrainNav-v0 (planners/env_tracking.py): it plans each episode's map and
tracks the plan to the goal."""

from __future__ import annotations

import pytest

from stability_nav.envs.nav_env import RoughTerrainNavEnv
from stability_nav.errors import PlanningError
from stability_nav.planners.env_tracking import PlannedPathController
from stability_nav.rl.evaluation import run_episode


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
