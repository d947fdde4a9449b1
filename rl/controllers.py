"""Scripted controllers of RoughTerrainNav-v0: the no-learning references and the warm start's teacher."""

from __future__ import annotations

import math

import numpy as np

from stability_nav.errors import ConfigError


class GoalSeeker:
    """A scripted go-to-goal controller on the env's raw observation: the no-learning reference and the teacher.

    Turns toward the goal at up to the full yaw rate (full rate from ``full_turn_rad`` of bearing error on) and
    drives at ``speed`` x the robot's top speed scaled by ``max(0, cos(bearing))``, so it turns on the spot when
    the goal is behind. It ignores the terrain: it drives the straight line through rough ground, which is what a
    policy trained without the cost should learn at best.

    ``predict(obs, deterministic=True) -> (action, None)`` like an SB3 model; ``obs`` is (D,) or (N, D) raw
    RoughTerrainNav-v0 observations (goal bearing cos, sin at indices 0, 1).

    Args:
        speed: Forward speed as a fraction of the robot's top speed, in (0, 1].
        full_turn_rad: Bearing error (rad) from which the yaw-rate command saturates.
    """

    def __init__(self, speed: float = 1.0, full_turn_rad: float = 0.5) -> None:
        if not (math.isfinite(speed) and 0.0 < speed <= 1.0):
            raise ConfigError(f"speed must be a fraction in (0, 1], got {speed!r}.")
        if not (math.isfinite(full_turn_rad) and full_turn_rad > 0):
            raise ConfigError(f"full_turn_rad must be finite and > 0, got {full_turn_rad!r}.")
        self.speed, self.full_turn_rad = float(speed), float(full_turn_rad)

    def action(self, obs: np.ndarray) -> np.ndarray:
        """(2,) or (N, 2) float32 actions in [-1, 1] (forward speed, yaw rate, as fractions of the limits)."""
        obs = np.asarray(obs, np.float64)
        bearing = np.arctan2(obs[..., 1], obs[..., 0])
        v = self.speed * np.maximum(0.0, np.cos(bearing))
        w = np.clip(bearing / self.full_turn_rad, -1.0, 1.0)
        return np.stack([v, w], axis=-1).astype(np.float32)

    def predict(self, obs: np.ndarray, deterministic: bool = True):
        return self.action(obs), None


__all__ = ["GoalSeeker"]
