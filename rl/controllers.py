"""Scripted controllers of RoughTerrainNav-v0: the no-learning references and the warm start's teacher.

- :class:`GoalSeeker`: steer to the goal at a constant fraction of the top speed, blind to the ground.
- :class:`TerrainAwareSeeker`: the same steering, its speed set by the roughness of the height patch ahead
  (:func:`patch_roughness_m`), from the observation alone (never the patch's terrain class ids): the true heights
  (``terrain_obs="oracle"``) or the range sensor's (``"sensed"``, unknown points left out).
- :class:`ClassSpeedSeeker`: the same steering, its speed set per terrain class from the patch's true class ids,
  an oracle reference (no robot has the ids) that bounds what choosing the speed alone can gain.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from stability_nav.envs.nav_env import HEAD_SIZE, OBS_HEAD
from stability_nav.envs.sensed_obs import check_terrain_obs
from stability_nav.errors import ConfigError

#: Index of the previous forward command in the observation (the first value of ``last_action``).
LAST_ACTION_INDEX = sum(n for _, n in OBS_HEAD[: [name for name, _ in OBS_HEAD].index("last_action")])


def _check_fraction(name: str, value: float) -> float:
    if not (math.isfinite(value) and 0.0 < value <= 1.0):
        raise ConfigError(f"{name} must be a fraction in (0, 1], got {value!r}.")
    return float(value)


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
        self.speed = _check_fraction("speed", speed)
        if not (math.isfinite(full_turn_rad) and full_turn_rad > 0):
            raise ConfigError(f"full_turn_rad must be finite and > 0, got {full_turn_rad!r}.")
        self.full_turn_rad = float(full_turn_rad)

    def speed_fraction(self, obs: np.ndarray) -> np.ndarray:
        """() or (N,) forward speed before the bearing factor, as a fraction of the top speed: ``speed``."""
        return np.full(np.shape(obs)[:-1], self.speed)

    def action(self, obs: np.ndarray) -> np.ndarray:
        """(2,) or (N, 2) float32 actions in [-1, 1] (forward speed, yaw rate, as fractions of the limits)."""
        obs = np.asarray(obs, np.float64)
        bearing = np.arctan2(obs[..., 1], obs[..., 0])
        v = self.speed_fraction(obs) * np.maximum(0.0, np.cos(bearing))
        w = np.clip(bearing / self.full_turn_rad, -1.0, 1.0)
        return np.stack([v, w], axis=-1).astype(np.float32)

    def predict(self, obs: np.ndarray, deterministic: bool = True):
        return self.action(obs), None


@dataclass(frozen=True)
class RoughnessWindow:
    """Which points of the observation's P x P height patch the roughness statistic reads.

    The patch's rows lie ``(i + 0.5) * patch_cell_m`` ahead (row 0 nearest), its columns left to right
    (:class:`~stability_nav.envs.nav_env.RoughTerrainNavEnv`, observation table). The defaults, on the env's
    default 8 x 8 patch at 0.5 m: rows 0-3 (0.25-1.75 m ahead: about 1 s at the top speed of 1.5 m/s, the
    distance the 1 m/s^2 ramp needs to slow from full to a third of it) and the central 4 columns (0.75 m either
    side of the centre line, the robot's track plus a margin).

    Attributes:
        patch_cells: P, the env's ``patch_cells``.
        rows: Nearest rows used (>= 3: the statistic takes second differences along them).
        cols: Central columns used (>= 3).
    """

    patch_cells: int = 8
    rows: int = 4
    cols: int = 4

    def __post_init__(self) -> None:
        if not (3 <= self.rows <= self.patch_cells and 3 <= self.cols <= self.patch_cells):
            raise ConfigError(
                f"rows and cols must be in [3, patch_cells={self.patch_cells}], got {self.rows!r}, {self.cols!r}."
            )


def _mean_curvature(h: np.ndarray, known: np.ndarray | None, axis: int) -> np.ndarray:
    """Mean absolute second difference of ``h`` (..., R, C) along ``axis``, over the triples of known points
    (all of them without ``known``); NaN where there is none."""
    d2 = np.abs(np.diff(h, 2, axis=axis))
    if known is None:
        return d2.mean(axis=(-2, -1))
    m = h.shape[axis] - 2
    valid = np.logical_and.reduce([np.take(known, np.arange(i, i + m), axis=axis) for i in range(3)])
    count = valid.sum(axis=(-2, -1))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, np.where(valid, d2, 0.0).sum(axis=(-2, -1)) / count, np.nan)


def patch_roughness_m(
    obs: np.ndarray, window: RoughnessWindow | None = None, terrain_obs: str = "oracle"
) -> np.ndarray:
    """() or (N,) roughness (m) of the ground ahead from raw RoughTerrainNav-v0 observations (D,) or (N, D).

    The mean absolute second difference of the patch heights along the driving direction plus that across it,
    over the points of ``window`` (default :class:`RoughnessWindow`): a plane (a slope, a ramp) scores 0, bumps
    and hollows of about a patch spacing score their curvature. Only the patch heights are read (observation
    indices ``22 .. 22 + P^2 - 1``) and, with ``terrain_obs="sensed"``, the known mask after them: a second
    difference counts only where its three points are sensed, and the roughness is NaN (unknown) where either
    direction has none.
    """
    window = RoughnessWindow() if window is None else window
    obs = np.asarray(obs, np.float64)
    p = window.patch_cells
    c0 = (p - window.cols) // 2

    def block(k: int) -> np.ndarray:
        part = obs[..., HEAD_SIZE + k * p * p : HEAD_SIZE + (k + 1) * p * p].reshape(*obs.shape[:-1], p, p)
        return part[..., : window.rows, c0 : c0 + window.cols]

    known = block(1) > 0.5 if check_terrain_obs(terrain_obs) == "sensed" else None
    h = block(0)
    return _mean_curvature(h, known, -2) + _mean_curvature(h, known, -1)


class RampedSeeker(GoalSeeker):
    """:class:`GoalSeeker` whose forward command may fall at once but rise by at most ``rise_per_step`` (fraction of
    the top speed per control step) above the previous command, which the observation holds (``last_action``): the
    base of the controllers that set their speed from the ground ahead, so that a smooth point inside rough ground
    does not speed the robot up, while the controller keeps no state of its own.

    Args:
        speed: Forward speed fraction before the ground is read, in (0, 1].
        window: The patch points the subclass reads (default :class:`RoughnessWindow`).
        rise_per_step: Largest rise of the forward command per control step (fraction of the top speed, > 0).
        full_turn_rad: As in :class:`GoalSeeker`.
    """

    def __init__(
        self,
        speed: float = 1.0,
        window: RoughnessWindow | None = None,
        rise_per_step: float = 0.05,
        full_turn_rad: float = 0.5,
    ) -> None:
        super().__init__(speed=speed, full_turn_rad=full_turn_rad)
        self.window = RoughnessWindow() if window is None else window
        if not (math.isfinite(rise_per_step) and rise_per_step > 0):
            raise ConfigError(f"rise_per_step must be finite and > 0, got {rise_per_step!r}.")
        self.rise_per_step = float(rise_per_step)

    def ramp_params(self) -> dict:
        """The ramp's, the window's and the steering's settings, as JSON (the subclasses' ``params`` add theirs)."""
        w = self.window
        return {
            "rise_per_step": self.rise_per_step,
            "window": {"patch_cells": w.patch_cells, "rows": w.rows, "cols": w.cols},
            "full_turn_rad": self.full_turn_rad,
        }

    def action(self, obs: np.ndarray) -> np.ndarray:
        """As :meth:`GoalSeeker.action`, the forward command at most ``rise_per_step`` above the previous one."""
        a = super().action(obs)
        last = np.asarray(obs, np.float64)[..., LAST_ACTION_INDEX]
        a[..., 0] = np.minimum(a[..., 0], np.maximum(last, 0.0) + self.rise_per_step)
        return a


class TerrainAwareSeeker(RampedSeeker):
    """:class:`GoalSeeker`'s steering with the speed set by the roughness of the sensed ground ahead.

    Target speed fraction: ``max_speed`` up to ``smooth_m`` of :func:`patch_roughness_m`, ``min_speed`` from
    ``rough_m`` on, linear in between; times ``max(0, cos(bearing))`` as in GoalSeeker. The forward command may
    fall at once but rise by at most ``rise_per_step`` (fraction of the top speed per control step) above the
    previous command, which the observation holds (``last_action``): a smooth point inside a rough band does not
    speed the robot up, and the controller keeps no state of its own. It reads the observation's height patch,
    never its terrain class ids: with ``terrain_obs="oracle"`` the true heights, with ``"sensed"`` the range
    sensor's and their known mask, where ground too little of which is sensed for the statistic (NaN) counts as
    rough (``min_speed``).

    Where the defaults come from (GoalSeeker drives at half the top speed on training maps 0-5, 15 m arenas, the
    RL experiment's world; no held-out map): the statistic's median ahead of grass was 4.5 cm, of ``dirt_rocks``
    5.4 cm, of ``dirt`` 6.5 cm; ``smooth_m = 0.05`` leaves about two thirds of the grass points at full speed,
    ``rough_m = 0.07`` is about the upper quartile of ``dirt``; ``rise_per_step = 0.05`` (0.75 m/s^2 at 10 Hz)
    takes a third of the top speed back to full in 1.3 s. 0.5 m between patch points cannot resolve single
    rocks: the statistic tells the rough band from grass only loosely (AUROC about 0.7 for "rough ground under the
    robot within 0.8 s" on those drives, the best of the simple patch statistics tried). The sensed heights
    (one 0.1 m map cell per point, the env's default sensor) give the statistic about the same scale: on training
    maps 0-2 (GoalSeeker at half speed, 20 s) it was defined on 98 % of the steps, its median 4.8 cm against 4.6 cm
    from the true heights, correlation 0.80; so the same thresholds serve both.

    Args:
        max_speed: Speed fraction on smooth ground, in (0, 1].
        min_speed: Speed fraction on rough ground, in (0, max_speed].
        smooth_m: Roughness (m) up to which it drives at ``max_speed``.
        rough_m: Roughness (m) from which it drives at ``min_speed`` (> ``smooth_m``).
        window: The patch points read (default :class:`RoughnessWindow`; its ``patch_cells`` must be the env's).
        rise_per_step: Largest rise of the forward command per control step (fraction of the top speed, > 0).
        full_turn_rad: As in :class:`GoalSeeker`.
        terrain_obs: The env's ``terrain_obs`` (``"oracle"`` or ``"sensed"``): which patch the observation holds.
    """

    def __init__(
        self,
        max_speed: float = 1.0,
        min_speed: float = 1.0 / 3.0,
        smooth_m: float = 0.05,
        rough_m: float = 0.07,
        window: RoughnessWindow | None = None,
        rise_per_step: float = 0.05,
        full_turn_rad: float = 0.5,
        terrain_obs: str = "oracle",
    ) -> None:
        super().__init__(speed=max_speed, window=window, rise_per_step=rise_per_step, full_turn_rad=full_turn_rad)
        self.terrain_obs = check_terrain_obs(terrain_obs)
        self.min_speed = _check_fraction("min_speed", min_speed)
        if self.min_speed > self.speed:
            raise ConfigError(f"min_speed ({min_speed!r}) must not exceed max_speed ({max_speed!r}).")
        if not (math.isfinite(smooth_m) and math.isfinite(rough_m) and 0.0 <= smooth_m < rough_m):
            raise ConfigError(f"Need 0 <= smooth_m < rough_m (finite, m), got {smooth_m!r}, {rough_m!r}.")
        self.smooth_m, self.rough_m = float(smooth_m), float(rough_m)

    def params(self) -> dict:
        """The settings, as JSON (the experiment's reference records them)."""
        return {
            "max_speed": self.speed,
            "min_speed": self.min_speed,
            "smooth_m": self.smooth_m,
            "rough_m": self.rough_m,
            **self.ramp_params(),
            "terrain_obs": self.terrain_obs,
        }

    def speed_fraction(self, obs: np.ndarray) -> np.ndarray:
        """() or (N,) speed fraction from the roughness ahead (before the bearing factor); unknown ground: rough."""
        rough = patch_roughness_m(obs, self.window, self.terrain_obs)
        t = np.clip(np.nan_to_num((rough - self.smooth_m) / (self.rough_m - self.smooth_m), nan=1.0), 0.0, 1.0)
        return self.speed - t * (self.speed - self.min_speed)


class ClassSpeedSeeker(RampedSeeker):
    """:class:`GoalSeeker`'s steering with a speed fraction per terrain class, read from the patch's true class ids.

    The target speed fraction is the smallest of ``speeds[c]`` over the classes ``c`` of the points of ``window``
    (the ground the robot reaches within about 1 s at the top speed; points outside the map are left out, and
    with none left it drives at ``max(speeds)``); times ``max(0, cos(bearing))`` as in GoalSeeker, and the forward
    command rises by at most ``rise_per_step`` per control step, as in :class:`TerrainAwareSeeker`. It reads the
    observation's class ids (``terrain_obs="oracle"`` only), which no robot has: it is the upper reference of
    controllers that keep GoalSeeker's path and choose only the speed.

    Args:
        speeds: Speed fraction in (0, 1] per class index of the env's map (generated maps: grass, pavement,
            the rough core, its rim).
        window: The patch points read (default :class:`RoughnessWindow`; its ``patch_cells`` must be the env's).
        rise_per_step: Largest rise of the forward command per control step (fraction of the top speed, > 0).
        full_turn_rad: As in :class:`GoalSeeker`.
    """

    def __init__(
        self,
        speeds: tuple[float, ...],
        window: RoughnessWindow | None = None,
        rise_per_step: float = 0.05,
        full_turn_rad: float = 0.5,
    ) -> None:
        table = tuple(_check_fraction("speeds[i]", float(v)) for v in speeds)
        if not table:
            raise ConfigError("speeds is empty; pass one speed fraction per terrain class of the map.")
        super().__init__(speed=max(table), window=window, rise_per_step=rise_per_step, full_turn_rad=full_turn_rad)
        self.speeds = table

    def params(self) -> dict:
        """The settings, as JSON."""
        return {"speeds": list(self.speeds), **self.ramp_params()}

    def speed_fraction(self, obs: np.ndarray) -> np.ndarray:
        """() or (N,) the smallest class speed over the window's points (before the bearing factor).

        Raises:
            ConfigError: a class id in the patch has no entry in ``speeds``.
        """
        obs = np.asarray(obs, np.float64)
        w, p = self.window, self.window.patch_cells
        c0 = (p - w.cols) // 2
        ids = obs[..., HEAD_SIZE + p * p : HEAD_SIZE + 2 * p * p].reshape(*obs.shape[:-1], p, p)
        ids = np.rint(ids[..., : w.rows, c0 : c0 + w.cols]).astype(np.intp).reshape(*obs.shape[:-1], -1)
        if ids.size and ids.max() >= len(self.speeds):
            raise ConfigError(
                f"The patch holds class id {int(ids.max())} but speeds has {len(self.speeds)} entries; "
                "pass one speed per class of the map."
            )
        table = np.append(np.asarray(self.speeds), max(self.speeds))  # id -1 (outside the map) -> index -1
        return table[np.where(ids < 0, len(self.speeds), ids)].min(axis=-1)


__all__ = [
    "ClassSpeedSeeker",
    "GoalSeeker",
    "RampedSeeker",
    "RoughnessWindow",
    "TerrainAwareSeeker",
    "patch_roughness_m",
]
