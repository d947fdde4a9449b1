"""A learnt speed on top of a controller that steers: the policy scales a base controller's command.

The base controller (any ``env -> controller`` with ``action(obs) -> (2,)`` in the env's action units, e.g. a
planner that tracks its path, which the application layer composes: this package does not import the planners)
chooses where to drive; the policy chooses how fast, as a fraction of the base's command:

- action: ``(1,)`` in [-1, 1], mapped linearly to a speed fraction in [``min_fraction``, 1] (:func:`speed_fraction`);
- executed: the base's ``(speed, yaw rate)`` command times that fraction (:func:`compose`), both, so the path's
  curvature stays the base's at every speed;
- observation: the env's, then the base's command of this step (2 values in [-1, 1]) (:func:`residual_observation`).

:class:`ResidualSpeed` is the training env (a Gymnasium wrapper); :class:`ResidualSpeedPolicy` runs a trained policy
on the plain env (evaluation, the demo), composing the same way.

>>> env = ResidualSpeed(RoughTerrainNavEnv(map_seed=[0, 1], terrain_obs="sensed"), base_factory)
>>> obs, info = env.reset(seed=0)
>>> obs, reward, terminated, truncated, info = env.step(np.array([1.0], np.float32))   # the base as it is
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from stability_nav.errors import ConfigError

#: The slowest speed fraction by default: a third of the base's command, the constant-speed front's slowest point.
MIN_FRACTION = 1.0 / 3.0
#: The observation part the base's command adds: (name, low, high, size), as ``observation_parts`` gives them.
BASE_ACTION_PART = ("base_action", -1.0, 1.0, 2)


def check_min_fraction(value: float) -> float:
    """``value`` as the slowest speed fraction, in (0, 1)."""
    if not (isinstance(value, (int, float)) and math.isfinite(value) and 0.0 < value < 1.0):
        raise ConfigError(f"min_fraction must be a fraction in (0, 1), got {value!r}.")
    return float(value)


def speed_fraction(action: np.ndarray, min_fraction: float = MIN_FRACTION) -> float:
    """The speed fraction of a ``(1,)`` action: -1 -> ``min_fraction``, +1 -> 1, linear between (clipped)."""
    a = float(np.clip(np.ravel(action)[0], -1.0, 1.0))
    return min_fraction + (1.0 - min_fraction) * 0.5 * (a + 1.0)


def compose(base_action: np.ndarray, fraction: float) -> np.ndarray:
    """(2,) float32 env action: the base's speed and yaw-rate commands, both times ``fraction``."""
    return (np.asarray(base_action, np.float32) * np.float32(fraction)).astype(np.float32)


def residual_observation(obs: np.ndarray, base_action: np.ndarray) -> np.ndarray:
    """(n + 2,) float32: the env's observation, then the base's command."""
    return np.concatenate([np.asarray(obs, np.float32), np.asarray(base_action, np.float32)])


class ResidualSpeed(gym.Wrapper):
    """The training env of a residual speed policy: the base controller steers, the action sets the speed fraction.

    ``info`` gains ``speed_fraction`` (the executed fraction) and ``base_action`` (the base's command this step).
    After the episode's last step the base is not asked again (a base may not plan from a terminal state, e.g. off
    the map); the observation then carries a zero command.

    Args:
        env: A RoughTerrainNav-v0 env (any wrappers; the base is built on its ``unwrapped``).
        base_factory: ``env -> controller`` with ``action(obs) -> (2,)``, built once on the unwrapped env.
        min_fraction: The speed fraction of action -1, in (0, 1).
    """

    def __init__(self, env: gym.Env, base_factory: Callable[[Any], Any], min_fraction: float = MIN_FRACTION) -> None:
        super().__init__(env)
        self.min_fraction = check_min_fraction(min_fraction)
        self.base = base_factory(env.unwrapped)
        inner = env.observation_space
        self.observation_space = spaces.Box(
            np.concatenate([inner.low, [-1.0, -1.0]]).astype(np.float32),
            np.concatenate([inner.high, [1.0, 1.0]]).astype(np.float32),
            dtype=np.float32,
        )
        self.action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
        self._base_action = np.zeros(2, np.float32)

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._base_action = np.asarray(self.base.action(obs), np.float32)
        return residual_observation(obs, self._base_action), info

    def step(self, action):
        fraction = speed_fraction(action, self.min_fraction)
        obs, reward, terminated, truncated, info = self.env.step(compose(self._base_action, fraction))
        info["speed_fraction"], info["base_action"] = fraction, self._base_action
        done = terminated or truncated
        self._base_action = np.zeros(2, np.float32) if done else np.asarray(self.base.action(obs), np.float32)
        return residual_observation(obs, self._base_action), reward, terminated, truncated, info


class ResidualSpeedPolicy:
    """A trained residual speed policy on the plain env: ``predict(obs)`` gives the composed ``(2,)`` env action.

    Args:
        policy: The trained policy on residual observations (``predict(obs, deterministic) -> (action, state)``,
            e.g. a :class:`~stability_nav.rl.evaluation.NavPolicy`).
        base: The base controller, built on the env it drives.
        min_fraction: The run's slowest speed fraction.
    """

    def __init__(self, policy, base, min_fraction: float = MIN_FRACTION) -> None:
        self.policy, self.base, self.min_fraction = policy, base, check_min_fraction(min_fraction)

    def predict(self, obs: np.ndarray, deterministic: bool = True):
        base_action = np.asarray(self.base.action(obs), np.float32)
        a, _ = self.policy.predict(residual_observation(obs, base_action), deterministic=deterministic)
        return compose(base_action, speed_fraction(a, self.min_fraction)), None


class FullSpeed:
    """The residual's warm-start teacher: the base as it is (action +1, speed fraction 1), whatever it observes."""

    def action(self, obs: np.ndarray) -> np.ndarray:
        return np.ones(1, np.float32)


__all__ = [
    "BASE_ACTION_PART",
    "MIN_FRACTION",
    "FullSpeed",
    "ResidualSpeed",
    "ResidualSpeedPolicy",
    "check_min_fraction",
    "compose",
    "residual_observation",
    "speed_fraction",
]
