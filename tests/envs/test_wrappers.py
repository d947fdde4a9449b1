"""StabilityCost wrappers: the same cost as the env's own, one batched forward pass per vector step."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from stability_nav.envs import NAV_ENV_ID
from stability_nav.envs.nav_env import RoughTerrainNavEnv
from stability_nav.envs.wrappers import StabilityCost, StabilityCostVecEnv, StabilityCostVector
from stability_nav.errors import ConfigError
from tests.envs.test_nav_env import SMALL, CountingEstimator

NO_COST = {**SMALL, "cost_weight": 0.0}


def _actions(n: int, k: int) -> np.ndarray:
    return np.random.default_rng(5).uniform(-1, 1, (n, k, 2)).astype(np.float32)


def test_single_env_wrapper_equals_the_envs_own_cost():
    est = CountingEstimator()
    own = RoughTerrainNavEnv(**{**SMALL, "estimator": est, "cost_weight": 0.5})
    wrapped = StabilityCost(RoughTerrainNavEnv(**NO_COST), estimator=CountingEstimator(), cost_weight=0.5)
    own.reset(seed=2)
    wrapped.reset(seed=2)
    for a in _actions(14, 1)[:, 0]:
        _, r1, *_, i1 = own.step(a)
        _, r2, *_, i2 = wrapped.step(a)
        assert (i1["cost"], i1["cost_valid"]) == (i2["cost"], i2["cost_valid"])
        assert r1 == pytest.approx(r2)
    assert i2["cost_valid"] and i2["cost"] > 0


def test_gymnasium_vector_wrapper_one_batched_pass_per_step():
    venv = gym.make_vec(NAV_ENV_ID, num_envs=3, vectorization_mode="sync", **NO_COST, window_in_info=True)
    est = CountingEstimator()
    wrapped = StabilityCostVector(venv, estimator=est, cost_weight=1.0)
    wrapped.reset(seed=4)
    for a in _actions(12, 3):
        _, rewards, _, _, infos = wrapped.step(a)
    assert est.calls[-1] == 3 and len(est.calls) == 3  # full windows from step 10 on: one call of 3 per step
    assert infos["cost"].shape == (3,) and infos["cost_valid"].all()
    np.testing.assert_allclose(infos["reward_cost"], -infos["cost"])
    wrapped.close()


def test_gymnasium_vector_wrapper_via_method_call():
    venv = gym.make_vec(NAV_ENV_ID, num_envs=2, vectorization_mode="sync", **NO_COST)
    est = CountingEstimator()
    wrapped = StabilityCostVector(venv, estimator=est)
    wrapped.reset(seed=0)
    for a in _actions(11, 2):
        _, _, _, _, infos = wrapped.step(a)
    assert est.calls == [2, 2] and infos["cost_valid"].all()
    wrapped.close()


def test_sb3_vec_env_wrapper_batches():
    from stable_baselines3.common.env_util import make_vec_env

    venv = make_vec_env(NAV_ENV_ID, n_envs=2, seed=0, env_kwargs={**NO_COST, "window_in_info": True})
    est = CountingEstimator()
    wrapped = StabilityCostVecEnv(venv, estimator=est, cost_weight=2.0)
    wrapped.reset()
    for a in _actions(11, 2):
        _, rewards, _, infos = wrapped.step(a)
    assert est.calls == [2, 2]
    assert all(i["cost_valid"] and i["reward_cost"] == pytest.approx(-2.0 * i["cost"]) for i in infos)
    wrapped.close()


def test_wrappers_refuse_bad_weights_and_missing_estimator():
    with pytest.raises(ConfigError, match="cost_weight"):
        StabilityCost(RoughTerrainNavEnv(**NO_COST), estimator=CountingEstimator(), cost_weight=float("nan"))
    with pytest.raises(ConfigError, match="needs an estimator"):
        StabilityCost(RoughTerrainNavEnv(**NO_COST), estimator=None)
