"""Why an episode ended and the policy rollout (rl/evaluation.py), on synthetic infos and a scripted stand-in env."""

from __future__ import annotations

import numpy as np
import pytest

from stability_nav.rl.evaluation import END_WORDS, describe_end, episode_end, rollout


def _info(**kw) -> dict:
    base = {"is_success": False, "reward_rollover": 0.0, "reward_out_of_arena": 0.0, "physics_error": ""}
    return {**base, **kw}


@pytest.mark.parametrize(
    ("info", "terminated", "end", "words"),
    [
        (_info(is_success=True), True, "goal", "reached the goal"),
        (_info(reward_rollover=-10.0), True, "rollover", "rolled over"),
        (_info(reward_out_of_arena=-10.0), True, "out_of_arena", "left the arena"),
        (_info(physics_error="mjWARN_BADQACC"), False, "physics_error", "physics error (mjWARN_BADQACC)"),
        (_info(), False, "time_limit", "time limit"),
        (_info(), True, "terminated", "terminated"),
    ],
)
def test_episode_end_gives_one_reason_and_its_words(info, terminated, end, words):
    assert episode_end(info, terminated) == end
    assert end in END_WORDS
    assert describe_end(info, terminated) == words


class _LineEnv:
    """Stand-in for RoughTerrainNav-v0: x advances by the action; the goal is at x = 1; costs valid from step 2."""

    def reset(self, *, seed=None):
        self.x, self.n, self.seed = 0.0, 0, seed
        return np.array([self.x]), {}

    def step(self, action):
        self.x += float(action[0])
        self.n += 1
        reached = self.x >= 1.0 - 1e-9
        info = _info(is_success=reached, cost=0.1 * self.n, cost_valid=self.n >= 2, x_position=self.x)
        return np.array([self.x]), 0.0, reached, False, info


class _Step:
    def predict(self, obs, deterministic=True):
        assert deterministic
        return np.array([0.25]), None


def test_rollout_steps_to_the_end_collects_valid_costs_and_calls_back_each_step():
    env, seen = _LineEnv(), []
    ro = rollout(env, _Step(), seed=7, on_step=lambda info: seen.append(info["x_position"]))
    assert env.seed == 7 and ro.steps == 4 and ro.terminated and ro.end == "goal"
    np.testing.assert_allclose(seen, [0.25, 0.5, 0.75, 1.0])
    np.testing.assert_allclose(ro.costs, [0.2, 0.3, 0.4])
    assert ro.info["is_success"]


def _shipped(tmp_path, **env_kwargs):
    """The shipped policy in a run folder of its own, its configuration's env_kwargs updated."""
    import json
    import shutil
    from pathlib import Path

    import stability_nav.rl

    base = Path(stability_nav.rl.__file__).parent / "policies"
    run = tmp_path / f"run{len(list(tmp_path.iterdir()))}"
    run.mkdir()
    shutil.copy(base / "ppo_rough_terrain_nav.zip", run / "policy.zip")
    cfg = json.loads((base / "ppo_rough_terrain_nav.json").read_text())
    cfg["env_kwargs"] = {**cfg.get("env_kwargs", {}), **env_kwargs}
    (run / "config.json").write_text(json.dumps(cfg))
    return run


def test_the_shipped_policy_keeps_its_oracle_observation_and_other_layouts_are_refused(tmp_path):
    from stability_nav.envs.nav_env import RoughTerrainNavEnv
    from stability_nav.errors import ConfigError, ModelError
    from stability_nav.rl.evaluation import load_run, run_env_kwargs

    policy, cfg = load_run(_shipped(tmp_path))
    assert cfg["env_kwargs"].get("terrain_obs", "oracle") == "oracle"  # trained on the map's true terrain ahead
    env = RoughTerrainNavEnv(**{**run_env_kwargs(cfg), "map_size_m": 10.0, "estimator": None})
    obs, _ = env.reset(seed=0)
    space = env.observation_space
    env.close()
    assert policy.model.observation_space == space
    action, _ = policy.predict(obs)
    assert action.shape == (2,) and np.all(np.isfinite(action))
    layout = r"another observation layout .* \(sensed_known\) lie in \[0, 1\] for the env, in \[-1, 3\]"
    with pytest.raises(ModelError, match=layout):
        load_run(_shipped(tmp_path, terrain_obs="sensed"))
    with pytest.raises(ModelError, match="observations of 150 values .* gives 214"):
        load_run(_shipped(tmp_path, terrain_obs="sensed", near2far="n2f.pt"))
    with pytest.raises(ConfigError, match="env_kwargs: terrain_obs must be one of"):
        load_run(_shipped(tmp_path, terrain_obs="lidar"))


def test_a_policy_can_be_built_on_each_maps_env_and_exactly_one_way_is_asked_for():
    from stability_nav.errors import ConfigError
    from stability_nav.rl.controllers import GoalSeeker
    from stability_nav.rl.evaluation import evaluate_controller

    kw = {"map_size_m": 10.0, "max_episode_seconds": 2.0, "estimator": None}
    built = []

    def make(env):
        built.append(env.terrain_map.seed)
        return GoalSeeker()

    res = evaluate_controller(None, kw, (1000, 1001), policy_for_env=make)
    assert built == [1000, 1001] and [e["map_seed"] for e in res["episodes"]] == [1000, 1001]
    same = evaluate_controller(GoalSeeker(), kw, (1000, 1001))
    assert [e["episode_s"] for e in res["episodes"]] == [e["episode_s"] for e in same["episodes"]]
    for policy, factory in ((None, None), (GoalSeeker(), make)):
        with pytest.raises(ConfigError, match="either a policy or a policy_for_env"):
            evaluate_controller(policy, kw, (1000,), policy_for_env=factory)
