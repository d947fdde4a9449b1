"""GoalSeeker, DART demonstrations and the behaviour-cloning warm start of PPO (rl/warm_start.py)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from stability_nav.envs.nav_env import RoughTerrainNavEnv
from stability_nav.errors import ConfigError
from stability_nav.rl.controllers import GoalSeeker
from stability_nav.rl.evaluation import evaluate_controller
from stability_nav.rl.training import TrainConfig, train_policy
from stability_nav.rl.warm_start import Demonstrations, collect_demonstrations, warm_start


def test_goal_seeker_turns_toward_the_goal_and_slows_when_it_is_behind():
    obs = np.zeros((4, 22), np.float32)
    bearings = np.array([0.0, 0.25, -1.0, math.pi])  # ahead, a little left, right, behind
    obs[:, 0], obs[:, 1] = np.cos(bearings), np.sin(bearings)
    a = GoalSeeker(speed=0.5, full_turn_rad=0.5).action(obs)
    np.testing.assert_allclose(a[:, 0], 0.5 * np.maximum(0.0, np.cos(bearings)), atol=1e-6)
    np.testing.assert_allclose(a[:, 1], [0.0, 0.5, -1.0, 1.0], atol=1e-6)
    assert GoalSeeker().predict(obs[0])[0].shape == (2,)
    for bad in ({"speed": 0.0}, {"speed": 1.5}, {"speed": math.nan}, {"full_turn_rad": 0.0}):
        with pytest.raises(ConfigError):
            GoalSeeker(**bad)


def test_goal_seeker_reaches_the_goal_of_a_generated_map():
    env_kwargs = {"map_size_m": 10.0, "max_episode_seconds": 15.0, "estimator": None}
    res = evaluate_controller(GoalSeeker(), env_kwargs, map_seeds=(1000,))
    assert res["episodes"][0]["end"] == "goal"
    # 10 m map: start and goal 2 m from the edges, 6 m apart; at most 1.5 m/s after a 1 m/s^2 ramp
    assert 3.5 < res["summary"]["time_to_goal_s"] < 8.0


def test_returns_discount_within_each_episode_only():
    demos = Demonstrations(
        obs=np.zeros((5, 3), np.float32),
        actions=np.zeros((5, 2), np.float32),
        base_reward=np.array([1.0, 1.0, 1.0, 2.0, 2.0]),
        cost=np.array([0.0, 0.5, 0.0, 0.0, 1.0]),
        episode_end=np.array([False, False, True, False, True]),
        terminal=np.array([False, False, True, False, False]),
    )
    g = demos.returns(cost_weight=2.0, gamma=0.5)
    # episode 1 rewards (1, 0, 1); episode 2 rewards (2, 0)
    np.testing.assert_allclose(g, [1 + 0.5 * 0 + 0.25 * 1, 0 + 0.5 * 1, 1, 2 + 0.5 * 0, 0])
    # a per-step limit's shifted cost: (0, 0.5, 0) - 0.25 and (0, 1) - 0.25
    shifted = demos.cost_returns(gamma=0.5, offset=0.25)
    np.testing.assert_allclose(
        shifted, [-0.25 + 0.5 * 0.25 + 0.25 * -0.25, 0.25 - 0.5 * 0.25, -0.25, -0.25 + 0.375, 0.75]
    )


def test_demonstrations_and_warm_start_clone_the_teacher():
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    from stability_nav.envs import NAV_ENV_IMPORT_ID

    kw = {"map_seed": 3, "map_size_m": 10.0, "max_episode_seconds": 3.0, "estimator": None}
    env = RoughTerrainNavEnv(**kw)
    demos = collect_demonstrations(env, GoalSeeker(), episodes=2, rng=np.random.default_rng(0), action_noise=0.3)
    again = collect_demonstrations(env, GoalSeeker(), episodes=2, rng=np.random.default_rng(0), action_noise=0.3)
    env.close()
    assert len(demos) == 60 and demos.episode_end.sum() == 2  # two 3 s episodes at 10 Hz (time limit)
    np.testing.assert_array_equal(demos.obs, again.obs)  # seeded: the same demonstrations
    np.testing.assert_allclose(demos.actions, GoalSeeker().action(demos.obs), atol=1e-6)  # clean labels
    venv = VecNormalize(make_vec_env(NAV_ENV_IMPORT_ID, n_envs=1, seed=0, env_kwargs=kw), norm_reward=False)
    model = PPO("MlpPolicy", venv, seed=0, device="cpu")
    fit = warm_start(model, demos, cost_weight=0.0, gamma=0.99, vec_normalize=venv, epochs=200, log_std=-1.5)
    venv.close()
    assert fit["actor_mse"] < 0.01
    np.testing.assert_allclose(venv.obs_rms.mean, demos.obs.mean(axis=0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(model.policy.log_std.detach().numpy(), -1.5)
    action, _ = model.predict(venv.normalize_obs(demos.obs[:10]), deterministic=True)
    np.testing.assert_allclose(action, demos.actions[:10], atol=0.2)
    # state-dependent exploration: the noise scales with the hidden layer, the clone's std over the demos does not
    sde = PPO("MlpPolicy", venv, seed=0, device="cpu", use_sde=True)
    warm_start(sde, demos, cost_weight=0.0, gamma=0.99, vec_normalize=venv, epochs=50, log_std=-1.5)
    import torch

    with torch.no_grad():
        obs = torch.as_tensor(venv.normalize_obs(demos.obs), dtype=torch.float32)
        std = sde.policy.get_distribution(obs).distribution.stddev
    assert float(std.pow(2).mean().sqrt()) == pytest.approx(np.exp(-1.5), rel=0.02)


def test_train_policy_with_warm_start_records_the_demonstrations(tmp_path):
    cfg = TrainConfig(
        timesteps=32,
        n_steps=32,
        batch_size=32,
        n_epochs=1,
        map_seeds=(0,),
        map_size_m=10.0,
        max_episode_seconds=1.0,
        warm_start=True,
        demo_episodes=2,
        env_kwargs={"estimator": None},
    )
    train_policy(cfg, tmp_path / "run")
    meta = json.loads((tmp_path / "run" / "config.json").read_text())
    assert meta["demo_steps"] == 20 and meta["warm_start"] is True
    assert {"actor_mse", "critic_mse"} <= set(meta["warm_start_fit"])
    with pytest.raises(ConfigError, match="demo_episodes"):
        TrainConfig(warm_start=True, demo_episodes=0)
    with pytest.raises(ConfigError, match="demo_action_noise"):
        TrainConfig(demo_action_noise=-1.0)
