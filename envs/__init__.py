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
  :func:`record_trial`, :class:`GridSpec`, :func:`simulate_grid`: as ROS 2 bags (:mod:`stability_nav.envs.record`).
- :class:`DriveConfig`, :func:`run_drive`: free drives (:mod:`stability_nav.envs.drives`).
"""

from __future__ import annotations

import importlib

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
    "record_trial": "record",
    "GridSpec": "record",
    "simulate_grid": "record",
    "DriveConfig": "drives",
    "run_drive": "drives",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> object:
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    globals()[name] = value  # later look-ups skip __getattr__
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
