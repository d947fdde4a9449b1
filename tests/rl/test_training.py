"""PPO training and evaluation on RoughTerrainNav-v0 (rl/training.py), tiny budgets."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from stability_nav.envs.nav_env import RoughTerrainNavEnv
from stability_nav.errors import ConfigError, MissingFileError
from stability_nav.rl.evaluation import NavPolicy, evaluate_policy, load_run
from stability_nav.rl.training import TrainConfig, train_policy


def _tiny(**kw) -> TrainConfig:
    """A few PPO updates of 32 steps on 10 m maps without the estimator."""
    base = {"n_steps": 32, "batch_size": 32, "n_epochs": 1, "map_size_m": 10.0, "env_kwargs": {"estimator": None}}
    return TrainConfig(**{**base, **kw})


def test_train_then_evaluate_a_tiny_policy(tmp_path):
    cfg = _tiny(timesteps=64, map_seeds=(0, 1), max_episode_seconds=1.5)
    path = train_policy(cfg, tmp_path / "run")
    assert path.is_file() and (tmp_path / "run" / "logs" / "progress.csv").is_file()
    rows = (tmp_path / "run" / "curves.csv").read_text().splitlines()
    assert rows[0].startswith("timesteps,episode_return") and len(rows) > 1  # 1.5 s episodes finished
    assert json.loads((tmp_path / "run" / "config.json").read_text())["timesteps"] == 64
    policy, meta = load_run(tmp_path / "run")
    norm = meta["obs_norm"]  # frozen VecNormalize statistics, applied by NavPolicy wherever the policy runs
    env = RoughTerrainNavEnv(map_seed=0, map_size_m=10.0, estimator=None)
    obs, _ = env.reset(seed=0)
    env.close()
    assert len(norm["mean"]) == len(norm["var"]) == obs.shape[0]
    want = np.clip((obs - np.array(norm["mean"])) / np.sqrt(np.array(norm["var"]) + norm["epsilon"]), -10, 10)
    np.testing.assert_allclose(policy.normalize(obs), want, rtol=1e-6, atol=1e-6)
    assert NavPolicy(policy.model, {}).normalize(obs) is obs  # a run trained without normalisation
    res = evaluate_policy(tmp_path / "run", map_seeds=(1000,))
    summary = res["summary"]
    assert res["episodes"][0]["end"] in ("goal", "rollover", "out_of_arena", "time_limit")
    assert summary["episode_s"] == pytest.approx(1.5) or res["episodes"][0]["end"] != "time_limit"
    assert {"success_rate", "time_to_goal_s", "mean_ssm_m", "mean_fasm_rad", "mean_zmp_margin_m"} <= set(summary)


def test_cost_warmup_raises_the_weight_linearly_per_rollout(tmp_path):
    import csv

    cfg = _tiny(cost_weight=0.4, cost_warmup=0.5, timesteps=128, map_seeds=(0,), max_episode_seconds=1.0)
    train_policy(cfg, tmp_path / "run")
    with open(tmp_path / "run" / "logs" / "progress.csv") as fh:
        weights = [float(r["train/cost_weight"]) for r in csv.DictReader(fh)]
    # rollouts start at 0, 32, 64, 96 steps; the warm-up ends at 64 steps
    assert weights == pytest.approx([0.0, 0.2, 0.4, 0.4])


def test_bad_training_settings_and_missing_runs(tmp_path):
    with pytest.raises(ConfigError, match="cost_weight"):
        TrainConfig(cost_weight=math.nan)
    with pytest.raises(ConfigError, match="cost_warmup"):
        TrainConfig(cost_weight=1.0, cost_warmup=1.5)
    with pytest.raises(MissingFileError, match="policy.zip"):
        load_run(tmp_path)
    # a teacher other than GoalSeeker is built by the caller: named without its factory, or a factory unnamed
    with pytest.raises(ConfigError, match="teacher_factory"):
        train_policy(_tiny(teacher="planner", warm_start=True), tmp_path / "a")
    with pytest.raises(ConfigError, match="name its teacher"):
        train_policy(_tiny(warm_start=True), tmp_path / "b", teacher_factory=lambda env: None)
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_a_teacher_factory_builds_the_warm_starts_teacher_on_the_demonstration_env(tmp_path):
    from stability_nav.rl.controllers import GoalSeeker

    built = []

    def factory(env):
        built.append(env)
        return GoalSeeker(speed=0.5)

    cfg = _tiny(timesteps=32, map_seeds=(0,), max_episode_seconds=2.0, warm_start=True, demo_episodes=1)
    train_policy(replace(cfg, teacher="half_speed"), tmp_path / "run", teacher_factory=factory)
    assert len(built) == 1 and isinstance(built[0], RoughTerrainNavEnv)
    meta = json.loads((tmp_path / "run" / "config.json").read_text())
    assert meta["teacher"] == "half_speed" and meta["demo_steps"] > 0


def test_the_same_seed_trains_the_same_policy_whatever_ran_before_in_the_process(tmp_path):
    """A reference evaluation before training once changed the trained policy (global RNG state at learn)."""
    import hashlib
    import zipfile

    from stability_nav.rl.controllers import GoalSeeker
    from stability_nav.rl.evaluation import evaluate_controller

    cfg = TrainConfig(  # with the shipped estimator as the cost: its first use in a process was part of the bug
        n_steps=64,
        batch_size=32,
        n_epochs=2,
        map_size_m=10.0,
        timesteps=128,
        map_seeds=(0, 1),
        max_episode_seconds=3.0,
        seed=3,
        warm_start=True,
        demo_episodes=2,
    )

    def weights(name: str) -> str:
        with zipfile.ZipFile(train_policy(cfg, tmp_path / name)) as z:
            return hashlib.sha256(z.read("policy.pth")).hexdigest()

    first = weights("first")
    evaluate_controller(GoalSeeker(), {"map_size_m": 10.0, "max_episode_seconds": 3.0}, (1000,))
    assert weights("second") == first


def _policy_sha(run) -> str:
    import hashlib
    import zipfile

    with zipfile.ZipFile(run / "policy.zip") as z:
        return hashlib.sha256(z.read("policy.pth")).hexdigest()


def test_a_cost_limit_trains_ppo_lagrangian_with_its_multiplier_history(tmp_path):
    import csv

    from stability_nav.rl.lagrangian import LagrangianConfig

    cfg = TrainConfig(  # the shipped estimator as the cost, so the episodes have one
        lagrangian=LagrangianConfig(cost_limit=0.0, lambda_lr=0.5, lambda_optimizer="sgd"),
        n_steps=32,
        batch_size=32,
        n_epochs=1,
        map_size_m=10.0,
        timesteps=64,
        map_seeds=(0,),
        max_episode_seconds=1.6,
        warm_start=True,
        demo_episodes=1,
    )
    train_policy(cfg, tmp_path / "run")
    meta = json.loads((tmp_path / "run" / "config.json").read_text())
    assert meta["lagrangian"]["cost_limit"] == 0.0 and meta["cost_weight"] == 0.0
    assert "cost_critic_mse" in meta["warm_start_fit"]
    with open(tmp_path / "run" / "lagrangian.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [int(r["timesteps"]) for r in rows] == [32, 64]
    assert int(rows[0]["episodes"]) == 2 and float(rows[0]["ep_cost"]) > 0  # 16-step episodes, costs from 1 s
    # limit 0: every episode's cost is above it, so lambda rises by 0.5 x the mean episode cost per rollout
    assert float(rows[0]["lambda"]) == pytest.approx(0.001 + 0.5 * float(rows[0]["ep_cost"]))
    assert meta["lagrangian_multiplier"] == pytest.approx(float(rows[-1]["lambda"])) and float(rows[-1]["lambda"]) > 0
    with open(tmp_path / "run" / "logs" / "progress.csv") as fh:
        logged = list(csv.DictReader(fh))
    assert float(logged[-1]["lagrangian/lambda"]) == pytest.approx(float(rows[-1]["lambda"]))
    res = evaluate_policy(tmp_path / "run", map_seeds=(1000,))  # loads as any run
    assert res["episodes"][0]["end"] in ("goal", "rollover", "out_of_arena", "time_limit")
    with pytest.raises(ConfigError, match="exclude each other"):
        TrainConfig(cost_weight=1.0, lagrangian=LagrangianConfig(cost_limit=5.0))
    with pytest.raises(ConfigError, match="vec_env"):
        TrainConfig(vec_env="ray")


def test_subprocess_envs_train_the_same_policy_as_one_process(tmp_path):
    kw = {"n_envs": 2, "timesteps": 64, "map_seeds": (0, 1), "max_episode_seconds": 1.0, "seed": 5}
    train_policy(_tiny(vec_env="dummy", **kw), tmp_path / "dummy")
    train_policy(_tiny(vec_env="subproc", **kw), tmp_path / "subproc")
    assert _policy_sha(tmp_path / "dummy") == _policy_sha(tmp_path / "subproc")
    curves = [(tmp_path / n / "curves.csv").read_text().splitlines() for n in ("dummy", "subproc")]
    assert [r.rsplit(",", 1)[0] for r in curves[0]] == [r.rsplit(",", 1)[0] for r in curves[1]]  # but wall_s


def test_a_policy_trained_on_the_sensed_observation_evaluates_with_it_and_is_refused_without(tmp_path):
    from stability_nav.errors import ModelError

    kw = {"estimator": None, "terrain_obs": "sensed"}
    cfg = _tiny(timesteps=32, map_seeds=(0,), max_episode_seconds=1.0, env_kwargs=kw)
    train_policy(cfg, tmp_path / "run")
    policy, meta = load_run(tmp_path / "run")
    assert meta["env_kwargs"]["terrain_obs"] == "sensed"
    assert policy.model.observation_space.low[-1] == 0.0  # the known mask, not a class id (-1)
    res = evaluate_policy(tmp_path / "run", map_seeds=(1000,))
    assert res["episodes"][0]["end"] in ("goal", "rollover", "out_of_arena", "time_limit")
    config = tmp_path / "run" / "config.json"
    oracle = {**meta, "env_kwargs": {**meta["env_kwargs"], "terrain_obs": "oracle"}}
    config.write_text(json.dumps(oracle))
    with pytest.raises(ModelError, match=r"\(patch_classes\) lie in \[-1, K-1\] for the env, in \[0, 1\] for the"):
        load_run(tmp_path / "run")
    with pytest.raises(ConfigError, match="terrain_obs must be one of"):
        _tiny(env_kwargs={"terrain_obs": "sonar"})
