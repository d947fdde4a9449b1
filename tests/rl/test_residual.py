"""A residual speed policy over a base controller (rl/residual.py): the wrapper, its policy, training and evaluation."""

from __future__ import annotations

import json

import numpy as np
import pytest

from stability_nav.envs.nav_env import RoughTerrainNavEnv
from stability_nav.errors import ConfigError
from stability_nav.rl.controllers import GoalSeeker
from stability_nav.rl.evaluation import evaluate_policy, load_run, run_observation_parts
from stability_nav.rl.lagrangian import LagrangianConfig
from stability_nav.rl.residual import (
    MIN_FRACTION,
    FullSpeed,
    ResidualSpeed,
    ResidualSpeedPolicy,
    compose,
    speed_fraction,
)
from stability_nav.rl.training import BASE_TEACHER, TrainConfig, train_policy


class CountingBase:
    """GoalSeeker's command, counting the calls."""

    def __init__(self, env) -> None:
        self.env, self.calls, self.inner = env, 0, GoalSeeker()

    def action(self, obs):
        self.calls += 1
        return self.inner.action(obs)


def _env(**kw) -> RoughTerrainNavEnv:
    return RoughTerrainNavEnv(**{"map_seed": 0, "map_size_m": 10.0, "estimator": None, **kw})


def test_the_action_maps_linearly_onto_the_speed_fraction_and_scales_both_commands():
    assert speed_fraction(np.array([1.0])) == pytest.approx(1.0)
    assert speed_fraction(np.array([-1.0])) == pytest.approx(MIN_FRACTION)
    assert speed_fraction(np.array([0.0]), 0.5) == pytest.approx(0.75)
    assert speed_fraction(np.array([7.0])) == pytest.approx(1.0)  # clipped to the action space
    np.testing.assert_allclose(compose(np.array([0.8, -0.4]), 0.5), [0.4, -0.2])  # the same curvature


def test_the_wrapper_drives_the_base_command_times_the_fraction_and_observes_it():
    env = ResidualSpeed(_env(), CountingBase, min_fraction=0.25)
    assert env.base.env is env.unwrapped  # the base is built on the plain env
    assert env.action_space.shape == (1,)
    inner_n = env.unwrapped.observation_space.shape[0]
    assert env.observation_space.shape == (inner_n + 2,)
    obs, _ = env.reset(seed=0)
    base = obs[-2:].copy()
    np.testing.assert_allclose(base, GoalSeeker().action(obs[:-2]))
    obs, _, _, _, info = env.step(np.array([-1.0], np.float32))
    assert info["speed_fraction"] == pytest.approx(0.25)
    np.testing.assert_allclose(info["base_action"], base)
    np.testing.assert_allclose(env.unwrapped._last_action, 0.25 * base, rtol=1e-6)  # what the env executed
    assert env.observation_space.contains(obs)
    env.close()


def test_the_base_is_not_asked_after_the_last_step():
    env = ResidualSpeed(_env(max_episode_seconds=0.3), CountingBase)
    obs, _ = env.reset(seed=0)
    done, steps = False, 0
    while not done:
        obs, _, term, trunc, _ = env.step(np.array([1.0], np.float32))
        done, steps = term or trunc, steps + 1
    assert env.base.calls == steps  # the reset's call and one per step but the last
    np.testing.assert_array_equal(obs[-2:], 0.0)
    env.close()


def test_the_policy_composes_as_the_wrapper_does():
    class Half:
        def predict(self, obs, deterministic=True):
            self.seen = obs
            return np.array([0.0], np.float32), None

    inner, env = Half(), _env()
    obs, _ = env.reset(seed=0)
    action, _ = ResidualSpeedPolicy(inner, GoalSeeker(), 0.5).predict(obs)
    np.testing.assert_allclose(action, 0.75 * GoalSeeker().action(obs), rtol=1e-6)
    assert inner.seen.shape == (obs.shape[0] + 2,)
    np.testing.assert_array_equal(FullSpeed().action(obs), [1.0])
    env.close()


def test_bad_residual_settings_are_refused():
    with pytest.raises(ConfigError, match="trains with algo 'ppo'"):
        TrainConfig(base="goal", teacher=BASE_TEACHER, algo="sac")
    with pytest.raises(ConfigError, match="warm-starts from its base"):
        TrainConfig(base="goal")
    with pytest.raises(ConfigError, match="name the base"):
        TrainConfig(teacher=BASE_TEACHER)
    with pytest.raises(ConfigError, match="min_fraction"):
        TrainConfig(base="goal", teacher=BASE_TEACHER, min_fraction=1.0)
    with pytest.raises(ConfigError, match="min_fraction"):
        ResidualSpeed(_env(), CountingBase, min_fraction=0.0)
    with pytest.raises(ConfigError, match="needs a base_factory"):
        train_policy(TrainConfig(base="goal", teacher=BASE_TEACHER), "unused")
    with pytest.raises(ConfigError, match="base is None"):
        train_policy(TrainConfig(), "unused", base_factory=CountingBase)


def _tiny_residual(**kw) -> TrainConfig:
    """A residual run over :class:`CountingBase` small enough for a test (64 PPO steps, one demonstration)."""
    return TrainConfig(
        base="goal",
        teacher=BASE_TEACHER,
        timesteps=64,
        n_steps=32,
        batch_size=32,
        n_epochs=1,
        map_seeds=(0, 1),
        map_size_m=10.0,
        max_episode_seconds=1.5,
        warm_start=True,
        demo_episodes=1,
        env_kwargs={"estimator": None},
        **kw,
    )


def test_a_tiny_residual_run_trains_warm_started_and_evaluates_only_with_its_base(tmp_path):
    train_policy(_tiny_residual(), tmp_path / "run", base_factory=CountingBase)
    meta = json.loads((tmp_path / "run" / "config.json").read_text())
    assert meta["base"] == "goal" and meta["teacher"] == BASE_TEACHER
    assert meta["warm_start_fit"]["actor_mse"] < 0.05  # the clone of fraction 1 (action +1)
    _, loaded = load_run(tmp_path / "run")  # the layout check counts the base's command
    assert run_observation_parts(loaded)[-1][0] == "base_action"
    with pytest.raises(ConfigError, match="residual speed policy on the base 'goal'"):
        evaluate_policy(tmp_path / "run", map_seeds=(1000,))
    res = evaluate_policy(tmp_path / "run", map_seeds=(1000,), base_factory=CountingBase)
    assert res["episodes"][0]["end"] in ("goal", "rollover", "out_of_arena", "time_limit")


def test_state_dependent_exploration_keeps_the_clone_and_its_noise_scale(tmp_path):
    """gSDE (``sde_sample_freq``) with the warm start: the clone is as good, the action's std over the
    demonstrations is ``exp(warm_start_log_std)`` though the noise scales with the hidden layer, and the noise
    weights hold for ``sde_sample_freq`` steps."""
    import torch
    from stable_baselines3 import PPO

    cfg = _tiny_residual(sde_sample_freq=8, lagrangian=LagrangianConfig(cost_limit=0.05, constraint="step_mean"))
    train_policy(cfg, tmp_path / "run", base_factory=CountingBase)
    meta = json.loads((tmp_path / "run" / "config.json").read_text())
    assert meta["sde_sample_freq"] == 8 and meta["warm_start_fit"]["actor_mse"] < 0.05
    assert meta["train_wall_s"] > 0 and meta["peak_rss_mb"] > 100  # the training's own record
    model = PPO.load(tmp_path / "run" / "policy.zip", device="cpu")
    assert model.use_sde and model.sde_sample_freq == 8 and model.policy.log_std.shape == (64, 1)
    obs = torch.as_tensor(
        np.random.default_rng(0).normal(size=(16, model.observation_space.shape[0])), dtype=torch.float32
    )
    model.policy.reset_noise(1)
    a = [model.policy._predict(obs[:1], deterministic=False) for _ in range(2)]
    torch.testing.assert_close(a[0], a[1])  # the same noise weights until they are drawn again
    with pytest.raises(ConfigError, match="sde_sample_freq"):
        TrainConfig(sde_sample_freq=0)
    with pytest.raises(ConfigError, match="sde_sample_freq"):
        TrainConfig(algo="sac", sde_sample_freq=4)
