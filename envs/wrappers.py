"""The stability cost as a wrapper: ``info["cost"]`` = predicted instability of the latest 8 x 200 window.

Any env that exposes its IMU + velocity window (WINDOW_SPEC order and units) works: either in
``info["imu_window"]`` ((8, 200) float32; ``RoughTerrainNav-v0`` with ``window_in_info=True``) or through a
method ``imu_window()`` returning the window or None before the first full one.

- :class:`StabilityCost`: one env, one forward pass per step.
- :class:`StabilityCostVector`: a Gymnasium ``VectorEnv`` (sync or async); the windows of all sub-envs go
  through the estimator in **one** batched forward pass per vector step.
- :class:`StabilityCostVecEnv`: the same for stable-baselines3's ``VecEnv`` (``DummyVecEnv``,
  ``SubprocVecEnv``).

Each sets ``info["cost"]`` (0.0 before the first full window, with ``info["cost_valid"] = False``) and, with
``cost_weight > 0``, subtracts ``cost_weight * cost`` from the reward (``info["reward_cost"]``). Give the inner
env ``estimator=None`` and ``cost_weight=0`` so the cost is not counted twice.

>>> env = StabilityCost(gym.make(NAV_ENV_ID, estimator=None, cost_weight=0.0), cost_weight=1.0)
>>> venv = StabilityCostVector(gym.make_vec(NAV_ENV_ID, 8, estimator=None, cost_weight=0.0, window_in_info=True))
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

from stability_nav.errors import ConfigError
from stability_nav.estimator.runtime import resolve_estimator
from stability_nav.spec import WINDOW_SPEC

WINDOW_KEY = "imu_window"
#: Info key saying whether ``info["imu_window"]`` is a full window (zeros before the first one).
FULL_KEY = "imu_window_full"


def _weight(cost_weight: float) -> float:
    w = float(cost_weight)
    if not math.isfinite(w) or w < 0:
        raise ConfigError(f"cost_weight must be finite and >= 0, got {cost_weight!r}.")
    return w


def _scores(estimator, windows: list[np.ndarray | None]) -> tuple[np.ndarray, np.ndarray]:
    """(cost (N,) float64, valid (N,) bool): one forward pass over the full windows, 0 for the others."""
    valid = np.array([w is not None for w in windows], dtype=bool)
    cost = np.zeros(len(windows), np.float64)
    if valid.any():
        batch = np.stack([w for w in windows if w is not None]).astype(np.float32)
        if batch.shape[1:] != WINDOW_SPEC.shape:
            raise ConfigError(f"IMU window shape {batch.shape[1:]} does not match WINDOW_SPEC {WINDOW_SPEC.shape}.")
        cost[valid] = estimator.predict(batch)
    return cost, valid


class StabilityCost(gym.Wrapper):
    """Adds ``info["cost"]`` from a stability estimator to one env (see the module docstring).

    Args:
        env: Env exposing ``info["imu_window"]`` or ``imu_window()``.
        estimator: ``"default"``, a checkpoint path or a ``StabilityEstimator``.
        cost_weight: Subtracted from the reward times the cost (finite, >= 0).
    """

    def __init__(self, env: gym.Env, estimator="default", cost_weight: float = 0.0) -> None:
        super().__init__(env)
        self.cost_weight = _weight(cost_weight)
        if estimator is None:
            raise ConfigError("StabilityCost needs an estimator ('default', a checkpoint path or an estimator).")
        self.estimator = resolve_estimator(estimator, num_threads=1)

    def _window(self, info: dict) -> np.ndarray | None:
        if WINDOW_KEY in info:
            return info[WINDOW_KEY] if info.get(FULL_KEY, True) else None
        return self.env.get_wrapper_attr("imu_window")()

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        cost, valid = _scores(self.estimator, [self._window(info)])
        info = {**info, "cost": float(cost[0]), "cost_valid": bool(valid[0])}
        if self.cost_weight:
            info["reward_cost"] = -self.cost_weight * float(cost[0])
            reward = float(reward) + info["reward_cost"]
        return obs, reward, terminated, truncated, info


class StabilityCostVector(gym.vector.VectorWrapper):
    """Adds ``infos["cost"]`` (N,) to a Gymnasium vector env with one batched forward pass per step.

    Args:
        env: Vector env whose sub-envs expose ``info["imu_window"]`` or ``imu_window()`` (the latter costs one
            more round trip to the workers of an ``AsyncVectorEnv`` per step).
        estimator, cost_weight: As in :class:`StabilityCost`.
    """

    def __init__(self, env: gym.vector.VectorEnv, estimator="default", cost_weight: float = 0.0) -> None:
        super().__init__(env)
        self.cost_weight = _weight(cost_weight)
        self.estimator = resolve_estimator(estimator, num_threads=1)
        if self.estimator is None:
            raise ConfigError("StabilityCostVector needs an estimator ('default', a checkpoint path or an estimator).")

    def _windows(self, infos: dict) -> list[np.ndarray | None]:
        if WINDOW_KEY in infos:
            mask = infos.get("_" + WINDOW_KEY, np.ones(self.num_envs, bool))
            full = np.asarray(mask, bool) & np.asarray(infos.get(FULL_KEY, np.ones(self.num_envs, bool)), bool)
            return [w if f else None for w, f in zip(infos[WINDOW_KEY], full, strict=True)]
        return list(self.env.call("imu_window"))

    def step(self, actions):
        obs, rewards, terminations, truncations, infos = self.env.step(actions)
        cost, valid = _scores(self.estimator, self._windows(infos))
        infos = dict(infos)
        infos["cost"], infos["_cost"] = cost, np.ones(self.num_envs, bool)
        infos["cost_valid"], infos["_cost_valid"] = valid, np.ones(self.num_envs, bool)
        if self.cost_weight:
            infos["reward_cost"], infos["_reward_cost"] = -self.cost_weight * cost, np.ones(self.num_envs, bool)
            rewards = np.asarray(rewards, np.float64) - self.cost_weight * cost
        return obs, rewards, terminations, truncations, infos


class StabilityCostVecEnv(VecEnvWrapper):
    """Adds ``info["cost"]`` to each sub-env's info of an SB3 ``VecEnv``, one batched forward pass per step.

    With auto-reset, a sub-env that just finished is already reset when ``imu_window()`` is asked, so give the
    sub-envs ``window_in_info=True`` to score the terminal step's own window.

    Args:
        venv: SB3 vector env.
        estimator, cost_weight: As in :class:`StabilityCost`.
    """

    def __init__(self, venv: VecEnv, estimator="default", cost_weight: float = 0.0) -> None:
        super().__init__(venv)
        self.cost_weight = _weight(cost_weight)
        self.estimator = resolve_estimator(estimator, num_threads=1)
        if self.estimator is None:
            raise ConfigError("StabilityCostVecEnv needs an estimator ('default', a checkpoint path or an estimator).")

    def reset(self):
        return self.venv.reset()

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        if all(WINDOW_KEY in i for i in infos):
            windows = [i[WINDOW_KEY] if i.get(FULL_KEY, True) else None for i in infos]
        else:
            windows = list(self.venv.env_method("imu_window"))
        cost, valid = _scores(self.estimator, windows)
        for i, info in enumerate(infos):
            info["cost"], info["cost_valid"] = float(cost[i]), bool(valid[i])
            if self.cost_weight:
                info["reward_cost"] = -self.cost_weight * float(cost[i])
        if self.cost_weight:
            rewards = np.asarray(rewards, np.float32) - np.float32(self.cost_weight) * cost.astype(np.float32)
        return obs, rewards, dones, infos


__all__ = ["FULL_KEY", "WINDOW_KEY", "StabilityCost", "StabilityCostVecEnv", "StabilityCostVector"]
