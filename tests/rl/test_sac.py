"""SAC on RoughTerrainNav-v0 (TrainConfig(algo="sac"), rl/training.py and rl/warm_start.py), tiny budgets."""

from __future__ import annotations

import hashlib
import json
import zipfile

import numpy as np
import pytest

from stability_nav.errors import ConfigError
from stability_nav.rl.evaluation import NavPolicy, evaluate_policy, load_run
from stability_nav.rl.training import TrainConfig, train_policy


def _tiny_sac(**kw) -> TrainConfig:
    """A few hundred SAC steps with small networks on 10 m maps without the estimator."""
    base = {
        "algo": "sac",
        "timesteps": 300,
        "map_seeds": (0, 1),
        "map_size_m": 10.0,
        "max_episode_seconds": 3.0,
        "sac_learning_starts": 100,
        "sac_batch_size": 64,
        "sac_net_arch": (32, 32),
        "env_kwargs": {"estimator": None},
    }
    return TrainConfig(**{**base, **kw})


def _sha(run) -> str:
    with zipfile.ZipFile(run / "policy.zip") as z:
        return hashlib.sha256(z.read("policy.pth")).hexdigest()


def test_sac_trains_and_evaluates_like_a_ppo_run(tmp_path):
    from stable_baselines3 import SAC

    train_policy(_tiny_sac(cost_weight=1.0), tmp_path / "run")
    meta = json.loads((tmp_path / "run" / "config.json").read_text())
    assert meta["algo"] == "sac" and meta["sac_net_arch"] == [32, 32] and "obs_norm" in meta
    rows = (tmp_path / "run" / "curves.csv").read_text().splitlines()
    assert len(rows) > 2  # 30-step episodes finished
    with open(tmp_path / "run" / "logs" / "progress.csv") as fh:
        header = fh.readline()
    assert "train/ent_coef" in header and "train/critic_loss" in header  # SAC updated after 100 random steps
    policy, cfg = load_run(tmp_path / "run")
    assert isinstance(policy.model, SAC) and cfg["algo"] == "sac"
    assert isinstance(NavPolicy.load(tmp_path / "run" / "policy.zip", cfg).model, SAC)
    res = evaluate_policy(tmp_path / "run", map_seeds=(1000,))
    assert res["episodes"][0]["end"] in ("goal", "rollover", "out_of_arena", "time_limit")
    # a SAC zip is not read as PPO's: the configuration's algo decides the class
    (tmp_path / "run" / "config.json").write_text(json.dumps({**meta, "algo": "ppo"}))
    from stability_nav.errors import ModelError

    with pytest.raises(ModelError, match="not a readable SB3 PPO policy"):
        load_run(tmp_path / "run")
    (tmp_path / "run" / "config.json").write_text(json.dumps({**meta, "algo": "td3"}))
    with pytest.raises(ConfigError, match=r"algo = 'td3' is not one of \['ppo', 'sac'\]"):
        load_run(tmp_path / "run")


def test_sac_the_same_seed_trains_the_same_policy_another_seed_another(tmp_path):
    train_policy(_tiny_sac(timesteps=200, seed=4), tmp_path / "a")
    train_policy(_tiny_sac(timesteps=200, seed=4), tmp_path / "b")
    train_policy(_tiny_sac(timesteps=200, seed=5), tmp_path / "c")
    assert _sha(tmp_path / "a") == _sha(tmp_path / "b") != _sha(tmp_path / "c")
    curves = [(tmp_path / n / "curves.csv").read_text().splitlines() for n in ("a", "b")]
    assert [r.rsplit(",", 1)[0] for r in curves[0]] == [r.rsplit(",", 1)[0] for r in curves[1]]  # but wall_s


def test_sac_warm_start_clones_the_teacher_and_fills_the_buffer(tmp_path):
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    from stability_nav.envs import NAV_ENV_IMPORT_ID
    from stability_nav.envs.nav_env import RoughTerrainNavEnv
    from stability_nav.rl.controllers import GoalSeeker
    from stability_nav.rl.training import make_model
    from stability_nav.rl.warm_start import collect_demonstrations, warm_start_sac

    cfg = _tiny_sac(cost_weight=2.0, warm_start=True, demo_episodes=2)
    env = RoughTerrainNavEnv(**cfg.env_config())
    demos = collect_demonstrations(env, GoalSeeker(), 2, np.random.default_rng(0))
    env.close()
    assert demos.executed.shape == demos.actions.shape and demos.next_obs.shape == demos.obs.shape
    np.testing.assert_array_equal(demos.next_obs[:-1][~demos.episode_end[:-1]], demos.obs[1:][~demos.episode_end[:-1]])
    venv = VecNormalize(
        make_vec_env(NAV_ENV_IMPORT_ID, n_envs=1, seed=0, env_kwargs=cfg.env_config()), norm_reward=False
    )
    model = make_model(cfg, venv)
    assert model.learning_starts == 0  # the demonstrations stand in for the random warm-up
    fit = warm_start_sac(model, demos, cfg.cost_weight, cfg.gamma, vec_normalize=venv, epochs=60, log_std=-1.0)
    assert fit["buffer_transitions"] == len(demos) == model.replay_buffer.size()
    assert fit["actor_mse"] < 0.05 and fit["log_std_mse"] < 0.05 and fit["critic_mse"] < 0.5 * fit["return_std"] ** 2
    np.testing.assert_allclose(
        model.replay_buffer.rewards[: len(demos), 0], demos.base_reward - 2.0 * demos.cost, atol=1e-5
    )
    np.testing.assert_allclose(venv.obs_rms.mean, demos.obs.mean(axis=0), rtol=1e-5, atol=1e-6)
    action, _ = model.predict(venv.normalize_obs(demos.obs[:50]), deterministic=True)
    assert np.abs(action - demos.actions[:50]).mean() < 0.2
    venv.close()
    train_policy(cfg, tmp_path / "run")  # end to end
    meta = json.loads((tmp_path / "run" / "config.json").read_text())
    assert meta["demo_steps"] > 0 and meta["warm_start_fit"]["buffer_transitions"] == meta["demo_steps"]


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"algo": "td3"}, r"algo must be one of \('ppo', 'sac'\)"),
        ({"sac_buffer_size": 0}, "sac_buffer_size must be a whole number >= 1"),
        ({"sac_learning_starts": -1}, "sac_learning_starts must be a whole number >= 0"),
        ({"sac_batch_size": 2.5}, "sac_batch_size must be a whole number"),
        ({"sac_tau": 0.0}, r"sac_tau must be in \(0, 1\]"),
        ({"sac_ent_coef": "auto_-1"}, "sac_ent_coef must be 'auto', 'auto_X' or a number"),
        ({"sac_ent_coef": "fixed"}, "sac_ent_coef must be"),
        ({"sac_ent_coef": float("nan")}, "sac_ent_coef must be"),
        ({"sac_net_arch": ()}, "sac_net_arch must be a non-empty tuple"),
        ({"sac_net_arch": (64, 0)}, "sac_net_arch must be"),
    ],
)
def test_bad_sac_settings_are_refused(kw, match):
    with pytest.raises(ConfigError, match=match):
        TrainConfig(algo="sac", **kw) if "algo" not in kw else TrainConfig(**kw)


def test_a_cost_limit_with_sac_is_refused():
    from stability_nav.rl.lagrangian import LagrangianConfig

    with pytest.raises(ConfigError, match=r"trains PPO-Lagrangian.*algo 'ppo' for the limit"):
        TrainConfig(algo="sac", lagrangian=LagrangianConfig(cost_limit=10.0))
    for ok in ("auto", "auto_0.1", 0.2):
        assert TrainConfig(algo="sac", sac_ent_coef=ok).sac_ent_coef == ok
