"""The terrain part of RoughTerrainNav-v0's observation as a robot senses it: the range sensor's elevation ahead.

``RoughTerrainNavEnv(terrain_obs="sensed")`` replaces the patch of true heights and terrain class ids (what the
map knows, no robot does) by what a real robot can have:

- **sensed heights**: a forward-looking range sensor (:class:`~stability_nav.envs.range_sensor.RangeSensor`,
  ``mujoco.mj_multiRay`` against the simulated world) scans at its ``rate_hz`` at the env's observation instants;
  every scan's hits (world = odometry frame) accumulate in an
  :class:`~stability_nav.envs.range_sensor.ElevationMapper` over the arena for the whole episode, so ground seen
  metres ahead stays known when the robot reaches it. Each of the ``P x P`` patch points reads one map cell, the
  mean hit z of the sensed cell nearest the point within ``sample_cells x sample_cells`` cells around it
  (:meth:`~stability_nav.envs.range_sensor.ElevationMapper.sample`; its own cell when sensed), minus the ground
  height under the robot as odometry gives it (``base_link`` z minus the robot's ride height on level ground,
  ``wheel_radius_m + axle_below_base_m``); 0 where nothing was sensed;
- **known mask**: 1 where such a cell holds a hit, 0 where the ground is unknown (never seen, occluded, beyond the
  range, outside the map);
- optionally the **near-to-far prediction** (``near2far``: a
  :class:`~stability_nav.estimator.near2far.model.Near2FarModel` or its checkpoint path): the predicted
  instability in [0, 1] of driving over each patch point, from the ``17 x 17``-cell sensed elevation around it,
  at the robot's forward speed clipped into the model's training speed range; -1 where the model has no
  prediction (too little of the point's patch sensed).

Nothing here reads the true heightfield or a class id: the sensor sees the simulated surface only through its rays.
The sensor's range noise comes from a generator seeded by the episode's noise seed, so one reset seed gives one
episode.

Cost. Ray casting against a heightfield is the expensive part: MuJoCo tests every heightfield triangle under the
stretch of a ray that lies within the heightfield's height range (not only up to ``max_range_m``), so a shallow ray
costs more, the more so across the grid's diagonal and the taller the terrain (about 3-40 us per ray here).
:data:`ENV_SENSOR` casts 256 rays (32 x 8) aimed at the patch (6-30 deg below the horizon) every second 10 Hz control
step: on training maps 0-2 (15 m, GoalSeeker at half speed) every point the patch reads holds a sensed cell about as
often as when it scans every step (67-99 % of each row against 79-100 %, the roughness of
:func:`~stability_nav.rl.controllers.patch_roughness_m` correlating 0.80 against 0.82 with the true heights'), for
half the rays. ``benchmarks/bench_env.py`` measures the env with and without it (``benchmarks/results/``).
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from stability_nav.envs.range_sensor import ElevationMapper, RangeSensor, RangeSensorConfig
from stability_nav.errors import ConfigError
from stability_nav.limits import check_range
from stability_nav.maps import TerrainMap
from stability_nav.robot import RobotParams

#: Values of the env's ``terrain_obs``: the map's truth (heights and class ids) or what the range sensor sensed.
TERRAIN_OBS = ("oracle", "sensed")

#: The range sensor of the sensed observation: 32 x 8 rays over 90 deg x 24 deg, pitched 18 deg down (rays 6-30
#: deg below the horizon: on level ground from about 0.9 m to 4.6 m ahead of the mount, the patch's reach),
#: 5 m range, 1 cm range noise, 5 Hz (a scan every second 10 Hz control step).
ENV_SENSOR = RangeSensorConfig(
    pitch_deg=18.0, hfov_deg=90.0, vfov_deg=24.0, n_horizontal=32, n_vertical=8, max_range_m=5.0, rate_hz=5.0
)

#: The near-to-far part's value where the model has no prediction (its predictions lie in [0, 1]).
UNKNOWN_PREDICTION = -1.0

#: Stream tag of the range noise in the episode's seed sequence.
_SENSOR_STREAM = 0x5E45


def check_terrain_obs(terrain_obs: object) -> str:
    """``terrain_obs`` if it is one of :data:`TERRAIN_OBS`, else a ConfigError naming them."""
    if not isinstance(terrain_obs, str) or terrain_obs not in TERRAIN_OBS:
        raise ConfigError(f"terrain_obs must be one of {list(TERRAIN_OBS)}, got {terrain_obs!r}.")
    return terrain_obs


@dataclass(frozen=True)
class SensedObsConfig:
    """How the sensed observation senses and maps the ground.

    Attributes:
        sensor: The range sensor (mount, rays, range, noise, rate; default :data:`ENV_SENSOR`). It scans at the
            env's observation instants once ``1 / rate_hz`` has passed since its last scan (at most once per
            control step).
        map_resolution_m: Cell size of the episode's elevation map (m, [0.01, 1]; a near-to-far model needs the
            cell size it was trained on, 0.1 m).
        sample_cells: Side of the square of map cells searched for each patch point's sensed cell (odd; 1: only
            the cell holding it). 3 reads a point within 0.1 m at 0.1 m cells: on training maps 0-2 (GoalSeeker at
            half speed, :data:`ENV_SENSOR`) 67-99 % of each patch row known against 16-81 % with 1, the roughness
            statistic's scale unchanged.

    Raises:
        ConfigError: a value outside its range.
    """

    sensor: RangeSensorConfig = field(default_factory=lambda: ENV_SENSOR)
    map_resolution_m: float = 0.1
    sample_cells: int = 3

    def __post_init__(self) -> None:
        name = type(self).__name__
        if not isinstance(self.sensor, RangeSensorConfig):
            raise ConfigError(f"{name}.sensor must be a RangeSensorConfig, got {type(self.sensor).__name__}.")
        check_range(f"{name}.map_resolution_m", self.map_resolution_m, 0.01, 1.0, "m")
        k = check_range(f"{name}.sample_cells", self.sample_cells, 1, 255, integer=True)
        if k % 2 == 0:
            raise ConfigError(f"{name}.sample_cells must be odd (a square centred on the point's cell), got {k}.")

    @classmethod
    def of(cls, value: SensedObsConfig | Mapping[str, Any] | None) -> SensedObsConfig:
        """A config from None (the defaults), a config, or its fields as a mapping (a run's ``config.json``); a
        mapping's ``sensor`` may be a mapping of the fields that differ from :data:`ENV_SENSOR`.

        Raises:
            ConfigError: another type or an unknown field.
        """
        if value is None:
            return cls()
        if isinstance(value, cls):
            return value
        if not isinstance(value, Mapping):
            raise ConfigError(f"sensed_obs must be a SensedObsConfig, a dict of its fields or None, got {value!r}.")
        return cls(**_fields(cls, value, "sensed_obs"), **_sensor(value))


def _fields(cls, value: Mapping[str, Any], what: str) -> dict[str, Any]:
    known = {f.name for f in fields(cls)}
    if unknown := sorted(set(value) - known):
        raise ConfigError(f"{what} has unknown fields {unknown}; it takes {sorted(known)}.")
    return {k: v for k, v in value.items() if k != "sensor"}


def _sensor(value: Mapping[str, Any]) -> dict[str, RangeSensorConfig]:
    s = value.get("sensor")
    if s is None or isinstance(s, RangeSensorConfig):
        return {} if s is None else {"sensor": s}
    if not isinstance(s, Mapping):
        raise ConfigError(f"sensed_obs.sensor must be a RangeSensorConfig or a dict of its fields, got {s!r}.")
    return {"sensor": dataclasses.replace(ENV_SENSOR, **_fields(RangeSensorConfig, s, "sensed_obs.sensor"))}


def sensed_parts(patch_cells: int, near2far: bool, height_max_m: float) -> tuple[tuple[str, float, float, int], ...]:
    """``(name, low, high, size)`` of the sensed terrain part of the observation, in order."""
    p2 = int(patch_cells) ** 2
    parts = [("sensed_heights_m", -height_max_m, height_max_m, p2), ("sensed_known", 0.0, 1.0, p2)]
    if near2far:
        parts.append(("near2far_instability", UNKNOWN_PREDICTION, 1.0, p2))
    return tuple(parts)


def resolve_near2far(near2far, resolution_m: float):
    """The near-to-far model of ``near2far`` (a checkpoint path or a loaded model), checked against the map's cells.

    Any object with ``predict(elevation (N, P, P), speed_mps (N,)) -> (N,)``, ``patch_cells`` and ``spec``
    (``resolution_m``, ``speed_levels_mps``) works, as :class:`~stability_nav.estimator.near2far.model.Near2FarModel`.

    Raises:
        ConfigError: not a model, or one trained on another cell size than ``resolution_m``.
        CheckpointNotFoundError, ModelError: a path that is not a near-to-far checkpoint.
    """
    if near2far is None:
        return None
    if isinstance(near2far, str | os.PathLike):
        from stability_nav.estimator.runtime import load_near2far

        near2far = load_near2far(near2far)
    if not all(hasattr(near2far, a) for a in ("predict", "patch_cells", "spec")):
        raise ConfigError(
            f"near2far must be a near-to-far checkpoint path or a Near2FarModel, got {type(near2far).__name__}."
        )
    if not math.isclose(float(near2far.spec.resolution_m), float(resolution_m), rel_tol=1e-6):
        raise ConfigError(
            f"The near-to-far model was trained on {near2far.spec.resolution_m:g} m cells but the sensed elevation "
            f"map has {resolution_m:g} m cells; pass sensed_obs={{'map_resolution_m': {near2far.spec.resolution_m:g}}}."
        )
    return near2far


class SensedTerrain:
    """The range sensor, the episode's elevation map and the sensed terrain part of one env's observation.

    Args:
        model: The env's MuJoCo model (the sensor casts its rays in it).
        config: Sensor, map cell size, sampling.
        patch_cells: P of the env's P x P patch.
        robot: The robot (its ride height sets the height reference).
        near2far: A near-to-far model or checkpoint path (:func:`resolve_near2far`), or None.
    """

    def __init__(self, model, config: SensedObsConfig, patch_cells: int, robot: RobotParams, near2far=None) -> None:
        self.model, self.config, self.patch_cells = model, config, int(patch_cells)
        self.ride_height_m = float(robot.wheel_radius_m + robot.axle_below_base_m)
        self.near2far = resolve_near2far(near2far, config.map_resolution_m)
        self.sensor: RangeSensor | None = None
        self.mapper: ElevationMapper | None = None
        self._extent: tuple | None = None
        self.scans = 0

    def reset(self, terrain_map: TerrainMap, noise_seed: int) -> None:
        """A new episode on ``terrain_map``'s extent: an empty map, the sensor's noise re-seeded from ``noise_seed``."""
        extent = (tuple(terrain_map.origin_m), tuple(terrain_map.size_m))
        if self.mapper is None or extent != self._extent:
            self.mapper = ElevationMapper(extent[0], extent[1], self.config.map_resolution_m, frame_id="odom")
            self._extent = extent
        else:
            self.mapper.clear()
        rng = np.random.default_rng(np.random.SeedSequence([int(noise_seed), _SENSOR_STREAM]))
        self.sensor = RangeSensor(self.model, self.config.sensor, rng)
        self.scans = 0

    def observe(self, data, time_s: float, x: np.ndarray, y: np.ndarray, base_z_m: float, speed_mps: float) -> list:
        """Scan if due, then the terrain part at the patch points ``(x, y)`` (P x P, m, world frame).

        Args:
            data: The env's MjData (current state).
            time_s: Simulated time (s), for the sensor's rate.
            x, y: The patch points.
            base_z_m: ``base_link`` height (m, odometry).
            speed_mps: Forward speed (m/s), the near-to-far model's speed input.

        Returns:
            ``[heights (P^2,), known (P^2,)]`` (and ``near2far (P^2,)``), float32, as :func:`sensed_parts` orders them.
        """
        if self.sensor is None or self.mapper is None:
            raise ConfigError("SensedTerrain.observe before reset; reset the env first.")
        points = self.sensor.scan_if_due(data, time_s)
        if points is not None:
            self.mapper.integrate(points)
            self.scans += 1
        xs, ys = np.ravel(x), np.ravel(y)
        elev, count = self.mapper.sample(xs, ys, self.config.sample_cells)
        known = count > 0
        ground_m = float(base_z_m) - self.ride_height_m
        heights = np.where(known, elev - ground_m, 0.0).astype(np.float32)
        out = [heights, known.astype(np.float32)]
        if self.near2far is not None:
            out.append(self._predict(xs, ys, speed_mps))
        return out

    def _predict(self, xs: np.ndarray, ys: np.ndarray, speed_mps: float) -> np.ndarray:
        model = self.near2far
        levels = np.asarray(model.spec.speed_levels_mps, np.float64)
        v = float(np.clip(abs(speed_mps), levels.min(), levels.max())) if levels.size else abs(float(speed_mps))
        patches = self.mapper.patches(xs, ys, model.patch_cells)
        pred = np.asarray(model.predict(patches, np.full(len(xs), v, np.float32)), np.float32).reshape(-1)
        return np.where(np.isfinite(pred), np.clip(pred, 0.0, 1.0), UNKNOWN_PREDICTION).astype(np.float32)


__all__ = [
    "ENV_SENSOR",
    "TERRAIN_OBS",
    "UNKNOWN_PREDICTION",
    "SensedObsConfig",
    "SensedTerrain",
    "check_terrain_obs",
    "resolve_near2far",
    "sensed_parts",
]
