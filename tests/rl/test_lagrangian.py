"""PPO-Lagrangian (rl/lagrangian.py) on a small constrained choice task, against unconstrained PPO."""

from __future__ import annotations

import math
from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.policies import ActorCriticPolicy

from stability_nav.errors import ConfigError
from stability_nav.rl.lagrangian import LagrangeMultiplier, LagrangianConfig, PPOLagrangian, gae

HORIZON = 10
SAFE_REWARD = 0.4
#: The binding limit: the unconstrained optimum (the risky action every step) costs HORIZON = 10 per episode.
LIMIT = 3.0


class RiskyChoice(gym.Env):
    """Ten steps; action 1 pays reward 1 and cost 1, action 0 pays SAFE_REWARD and no cost.

    Unconstrained, the best policy takes action 1 every step (return 10, episode cost 10); under an episode-cost
    limit d < 10 the best policy takes it d times in expectation.
    """

    def __init__(self, truncate: bool = False) -> None:
        self.observation_space = spaces.Box(0.0, 1.0, (1,), np.float32)
        self.action_space = spaces.Discrete(2)
        self.truncate = truncate

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(1, np.float32), {}

    def step(self, action):
        self.t += 1
        risky = int(action) == 1
        end = self.t >= HORIZON
        obs = np.array([self.t / HORIZON], np.float32)
        return (
            obs,
            1.0 if risky else SAFE_REWARD,
            end and not self.truncate,
            end and self.truncate,
            {"cost": float(risky)},
        )


def _train(cls, steps: int = 4096, seed: int = 0, **kw):
    venv = make_vec_env(RiskyChoice, n_envs=4, seed=seed)
    model = cls("MlpPolicy", venv, n_steps=64, batch_size=64, n_epochs=4, seed=seed, device="cpu", **kw)
    return model.learn(steps)


def _episode_cost(model, episodes: int = 40) -> float:
    """Mean episode cost of the stochastic policy (the one the constraint is on)."""
    env, total = RiskyChoice(), 0.0
    for ep in range(episodes):
        obs, _ = env.reset(seed=ep)
        done = False
        while not done:
            action, _ = model.predict(obs, deterministic=False)
            obs, _, term, trunc, info = env.step(action)
            total += info["cost"]
            done = term or trunc
    return total / episodes


@pytest.fixture(scope="module")
def trained():
    """Unconstrained PPO, PPO-Lagrangian with the binding limit and with a loose one (limit above any cost; trained
    longer, so that its critics have converged)."""
    return {
        "ppo": _train(PPO),
        "binding": _train(PPOLagrangian, lagrangian=LagrangianConfig(cost_limit=LIMIT, lambda_lr=0.2)),
        "loose": _train(PPOLagrangian, 8192, lagrangian=LagrangianConfig(cost_limit=2 * HORIZON, lambda_lr=0.2)),
    }


def test_the_constraint_holds_where_unconstrained_ppo_violates_it(trained):
    assert _episode_cost(trained["ppo"]) > LIMIT + 3.0  # PPO goes for the reward: about 8 of 10 risky steps
    assert _episode_cost(trained["binding"]) <= LIMIT + 0.5
    last = [h["ep_cost"] for h in trained["binding"].lagrangian_history[-3:]]
    assert np.mean(last) <= LIMIT + 0.5  # the training episodes' cost too, not only the evaluation's


def test_lambda_rises_while_the_limit_binds_and_stays_zero_when_it_is_loose(trained):
    binding = [h["lambda"] for h in trained["binding"].lagrangian_history]
    assert binding[0] > 0.001 and max(binding) > 1.0  # rose from lambda_init while the cost was above the limit
    first = trained["binding"].lagrangian_history[0]
    assert first["ep_cost"] > LIMIT and first["episodes"] == 4 * (64 // HORIZON)  # 4 envs x 64 steps
    loose = [h["lambda"] for h in trained["loose"].lagrangian_history]
    assert max(loose) <= 0.001 and loose[-1] == 0.0
    assert _episode_cost(trained["loose"]) > LIMIT + 3.0  # lambda 0: it learns what PPO learns


def test_save_and_load_round_trip_the_multiplier_history_and_cost_critic(trained, tmp_path):
    model = trained["binding"]
    model.save(tmp_path / "lag.zip")
    back = PPOLagrangian.load(tmp_path / "lag.zip", device="cpu")
    assert back.lagrange == model.lagrange and back.lagrangian_multiplier == model.lagrangian_multiplier > 0
    assert back.lagrangian == model.lagrangian
    assert back.lagrangian_history == model.lagrangian_history
    obs = torch.linspace(0, 1, 11).reshape(-1, 1)
    with torch.no_grad():
        torch.testing.assert_close(back.policy.predict_costs(obs), model.policy.predict_costs(obs))
    plain = PPO.load(tmp_path / "lag.zip", device="cpu")  # what rl.evaluation loads: prediction works
    x = obs.numpy()
    np.testing.assert_array_equal(plain.predict(x, deterministic=True)[0], model.predict(x, deterministic=True)[0])


def test_the_cost_critic_learns_the_expected_cost_to_go(trained):
    """V_c(s_t) against sum_k gamma^(k-t) p_k, p_k the policy's probability of the risky action at step k."""
    model = trained["loose"]  # lambda 0, so the policy stays risky and the cost to go is large early on
    obs = (torch.arange(HORIZON, dtype=torch.float32) / HORIZON).reshape(-1, 1)
    with torch.no_grad():
        p = model.policy.get_distribution(obs).distribution.probs[:, 1].numpy()
        values = model.policy.predict_costs(obs).numpy().ravel()
    to_go = np.array([sum(model.gamma ** (k - t) * p[k] for k in range(t, HORIZON)) for t in range(HORIZON)])
    assert to_go[0] > 5.0
    np.testing.assert_allclose(values, to_go, atol=0.5)


def test_the_same_seed_gives_the_same_run():
    cfg = LagrangianConfig(cost_limit=LIMIT, lambda_lr=0.2)
    a, b = (_train(PPOLagrangian, steps=512, seed=3, lagrangian=cfg) for _ in range(2))
    assert a.lagrangian_history == b.lagrangian_history
    for pa, pb in zip(a.policy.state_dict().values(), b.policy.state_dict().values(), strict=True):
        torch.testing.assert_close(pa, pb, rtol=0, atol=0)


def test_time_limit_ends_are_bootstrapped_with_the_cost_value():
    venv = make_vec_env(RiskyChoice, n_envs=1, seed=0, env_kwargs={"truncate": True})
    model = PPOLagrangian("MlpPolicy", venv, n_steps=HORIZON, batch_size=HORIZON, n_epochs=1, seed=0, device="cpu")
    model.learn(HORIZON)
    hist = model.lagrangian_history
    assert len(hist) == 1 and hist[0]["episodes"] == 1 and 0.0 <= hist[0]["ep_cost"] <= HORIZON


class Trip(gym.Env):
    """Cover TRIP_UNITS of distance: action 1 covers 2 per step at cost 1, action 0 covers 1 at no cost; reward is
    the distance covered minus STEP_PENALTY per step, so the unconstrained optimum always hurries (5 steps, mean
    cost 1 per step). The episode's length depends on the policy, as a slower drive's does."""

    def __init__(self) -> None:
        self.observation_space = spaces.Box(0.0, 1.0, (1,), np.float32)
        self.action_space = spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.left = TRIP_UNITS
        return np.ones(1, np.float32), {}

    def step(self, action):
        fast = int(action) == 1
        covered = min(self.left, 2.0 if fast else 1.0)
        self.left -= covered
        obs = np.array([self.left / TRIP_UNITS], np.float32)
        return obs, covered - STEP_PENALTY, self.left <= 0.0, False, {"cost": float(fast)}


TRIP_UNITS = 10.0
STEP_PENALTY = 0.5
#: The per-step limit: at most a quarter of the steps fast (a random policy takes half).
STEP_LIMIT = 0.25


def test_a_per_step_mean_limit_binds_on_the_mean_cost_per_step():
    """Unconstrained PPO hurries (mean cost per step near 1); under the per-step limit the training episodes' mean
    cost per step falls to about the limit: averaged over the second half of training (the multiplier oscillates
    around it, as a Lagrangian does) it is within 0.1 of it."""

    def train(cls, **kw):
        venv = make_vec_env(Trip, n_envs=4, seed=0)
        return cls("MlpPolicy", venv, n_steps=64, batch_size=64, n_epochs=4, seed=0, device="cpu", **kw).learn(8192)

    cfg = LagrangianConfig(cost_limit=STEP_LIMIT, constraint="step_mean", lambda_lr=0.1)
    assert cfg.cost_offset == STEP_LIMIT and replace(cfg, constraint="episode_sum").cost_offset == 0.0
    free, model = train(PPOLagrangian, lagrangian=replace(cfg, cost_limit=1.0)), train(PPOLagrangian, lagrangian=cfg)
    free_costs = [h["ep_cost"] for h in free.lagrangian_history if h["episodes"]]
    costs = [h["ep_cost"] for h in model.lagrangian_history if h["episodes"]]
    assert all(0.0 <= c <= 1.0 for c in costs)  # J_c is the mean per step here, not the episode's sum
    assert np.mean(free_costs[len(free_costs) // 2 :]) > 0.8  # a limit of 1 never binds: it hurries
    assert costs[0] > STEP_LIMIT + 0.2 and max(h["lambda"] for h in model.lagrangian_history) > 0.5
    assert np.mean(costs[len(costs) // 2 :]) <= STEP_LIMIT + 0.1


def test_multiplier_adam_step_is_omnisafes_torch_adam_then_clip():
    cfg = LagrangianConfig(cost_limit=5.0, lambda_init=0.001, lambda_lr=0.035)
    param = torch.nn.Parameter(torch.tensor(cfg.lambda_init, dtype=torch.float64))
    opt = torch.optim.Adam([param], lr=cfg.lambda_lr)
    state = LagrangeMultiplier(value=cfg.lambda_init)
    for jc in [9.0, 8.0, 7.0, 2.0, 1.0, 0.0, 0.0, 0.0, 12.0]:  # rises, falls to the clip at 0, rises again
        opt.zero_grad()
        (-param * (jc - cfg.cost_limit)).backward()
        opt.step()
        param.data.clamp_(0.0)
        state = state.update(jc, cfg)
        assert state.value == pytest.approx(param.item(), rel=1e-9, abs=1e-12)
    sgd = LagrangianConfig(cost_limit=5.0, lambda_init=1.0, lambda_lr=0.1, lambda_optimizer="sgd", lambda_max=1.5)
    assert LagrangeMultiplier(1.0).update(7.0, sgd).value == pytest.approx(1.2)  # 1 + 0.1 (7 - 5)
    assert LagrangeMultiplier(1.0).update(20.0, sgd).value == 1.5  # the upper bound
    assert LagrangeMultiplier(1.0).update(-20.0, sgd).value == 0.0


def test_gae_is_sb3s():
    rng = np.random.default_rng(0)
    t, n = 7, 3
    rewards, values = rng.normal(size=(t, n)), rng.normal(size=(t, n)).astype(np.float32)
    starts = (rng.random((t, n)) < 0.3).astype(np.float32)
    last_values, last_dones = rng.normal(size=n).astype(np.float32), np.array([True, False, False])
    buf = RolloutBuffer(t, spaces.Box(-1, 1, (1,)), spaces.Discrete(2), "cpu", gae_lambda=0.9, gamma=0.97, n_envs=n)
    buf.rewards, buf.values, buf.episode_starts = rewards.astype(np.float32), values, starts
    buf.compute_returns_and_advantage(torch.as_tensor(last_values), last_dones)
    adv, ret = gae(rewards, values, starts, last_values, last_dones, 0.97, 0.9)
    np.testing.assert_allclose(adv, buf.advantages, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(ret, buf.returns, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"cost_limit": -1.0}, "cost_limit"),
        ({"cost_limit": math.inf}, "cost_limit"),
        ({"lambda_init": -0.1}, "lambda_init"),
        ({"lambda_lr": 0.0}, "lambda_lr"),
        ({"lambda_optimizer": "rmsprop"}, "lambda_optimizer"),
        ({"lambda_max": 0.0, "lambda_init": 0.5}, "lambda_max"),
        ({"cost_key": ""}, "cost_key"),
        ({"constraint": "per_step"}, "constraint"),
    ],
)
def test_bad_settings_are_config_errors(kw, match):
    with pytest.raises(ConfigError, match=match):
        LagrangianConfig(**kw)


def test_an_env_without_the_cost_is_one_clear_error():
    venv = make_vec_env(RiskyChoice, n_envs=1, seed=0)
    model = PPOLagrangian(
        "MlpPolicy", venv, lagrangian=LagrangianConfig(cost_key="risk"), n_steps=8, batch_size=8, device="cpu"
    )
    with pytest.raises(ConfigError, match=r"info\['risk'\]"):
        model.learn(8)
    with pytest.raises(ConfigError, match="CostActorCriticPolicy"):
        PPOLagrangian(ActorCriticPolicy, venv)
