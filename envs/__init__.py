"""MuJoCo world of stability-nav: the Scout 2.0-like robot on terrain heightfields, its sensors, field trials
and free drives.

Public API (imported lazily, so ``import stability_nav.envs`` does not pull in mujoco until a name is used):

>>> from stability_nav.envs import RobotSim, WorldSpec, MemorySink
>>> sim = RobotSim(WorldSpec(terrain=TERRAIN_CLASSES["grass"]), seed=0, sink=MemorySink())
>>> sim.command(1.0, 0.0); sim.advance(2.0)

- :class:`RobotSim`, :class:`SensorSink`, :class:`MemorySink`, :data:`SENSOR_RATES_HZ`: the simulation core
  (:mod:`stability_nav.envs.sim`).
- :class:`WorldSpec`, :class:`CameraSpec`, :func:`build_model`: the MJCF world (:mod:`stability_nav.envs.world`).
- :class:`Heightfield`, :func:`generate_heightfield`: surface synthesis (:mod:`stability_nav.envs.heightfield`).
- :class:`ImuNoise`, :class:`GpsNoise`: sensor noise (:mod:`stability_nav.envs.sensors`).
- :class:`TrialConfig`, :func:`run_trial`: field trials (:mod:`stability_nav.envs.trial`);
  :func:`record_trial`, :class:`GridSpec`, :func:`simulate_grid`: as ROS 2 bags (:mod:`stability_nav.envs.trial_bags`).
- :class:`DriveConfig`, :func:`run_drive`: free drives (:mod:`stability_nav.envs.drives`).
- :class:`SensedDriveConfig`, :func:`sensed_drive`: drives over a terrain map with the range sensor building an
  elevation map (:mod:`stability_nav.envs.sensed_drive`; the sensor: :mod:`stability_nav.envs.range_sensor`).
- :class:`RoughTerrainNavEnv`: the Gymnasium environment (:mod:`stability_nav.envs.nav_env`), registered as
  ``stability_nav/RoughTerrainNav-v0`` on import (the entry point is a string, so only ``gym.make`` loads
  MuJoCo); :func:`realise_map`, :class:`ContactSelector`: a terrain map as a world
  (:mod:`stability_nav.envs.terrain_world`); :class:`StabilityCost`, :class:`StabilityCostVector`,
  :class:`StabilityCostVecEnv`: the cost wrappers (:mod:`stability_nav.envs.wrappers`); its observation of the
  terrain as the range sensor sees it (``terrain_obs="sensed"``): :mod:`stability_nav.envs.sensed_obs`.
"""

from __future__ import annotations

import gymnasium

from stability_nav.lazy import attach

#: Id of the navigation environment.
NAV_ENV_ID = "stability_nav/RoughTerrainNav-v0"
#: The same id with its module, for processes that have not imported stability_nav.envs (e.g. SB3's
#: SubprocVecEnv workers under forkserver/spawn): ``gym.make`` imports the module first.
NAV_ENV_IMPORT_ID = f"stability_nav.envs:{NAV_ENV_ID}"

if NAV_ENV_ID not in gymnasium.registry:
    gymnasium.register(id=NAV_ENV_ID, entry_point="stability_nav.envs.nav_env:RoughTerrainNavEnv")

#: Public name -> the submodule that defines it.
_EXPORTS: dict[str, str] = {
    "RobotSim": "sim",
    "SensorSink": "sim",
    "MemorySink": "sim",
    "SENSOR_RATES_HZ": "sim",
    "WorldSpec": "world",
    "CameraSpec": "world",
    "build_model": "world",
    "Heightfield": "heightfield",
    "generate_heightfield": "heightfield",
    "ImuNoise": "sensors",
    "GpsNoise": "sensors",
    "TrialConfig": "trial",
    "TrialSummary": "trial",
    "run_trial": "trial",
    "record_trial": "trial_bags",
    "GridSpec": "trial_bags",
    "simulate_grid": "trial_bags",
    "DriveConfig": "drives",
    "run_drive": "drives",
    "SensedDriveConfig": "sensed_drive",
    "SensedDrive": "sensed_drive",
    "sensed_drive": "sensed_drive",
    "RoughTerrainNavEnv": "nav_env",
    "realise_map": "terrain_world",
    "ContactSelector": "terrain_world",
    "TerrainWorld": "terrain_world",
    "StabilityCost": "wrappers",
    "StabilityCostVector": "wrappers",
    "StabilityCostVecEnv": "wrappers",
}

__getattr__, __dir__, __all__ = attach(__name__, _EXPORTS)
