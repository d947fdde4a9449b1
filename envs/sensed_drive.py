"""Drives over a terrain map with the range sensor on: the sensor streams, every scan's hits and the elevation map.

:func:`sensed_drive` realises a :class:`~stability_nav.maps.TerrainMap` in MuJoCo
(:func:`~stability_nav.envs.terrain_world.realise_map`: the blended surface of the map's seed, friction and
contact softness per patch through :class:`~stability_nav.envs.terrain_world.ContactSelector`) and drives from the
map's start pose through seeded random waypoints, at speeds drawn from ``speeds_mps`` and held for a random time
each. The range sensor (:class:`~stability_nav.envs.range_sensor.RangeSensor`, forward-looking) scans at its rate;
every scan goes into a :class:`~stability_nav.elevation.HitLog` with its stamp (the recording's clock) and into an
:class:`~stability_nav.envs.range_sensor.ElevationMapper` over the map's extent. So the elevation of a place is
known from the scans that saw it, typically metres before the robot got there; nothing is read from the true
surface or the class of a cell.

Steering (:class:`SensedDriveConfig`): the yaw rate is ``heading_gain`` times the heading error to the current
waypoint, clamped to the robot's limit; with a heading error above ``slow_turn_rad`` the speed drops to the lowest
of ``speeds_mps``. A waypoint counts as reached within ``reach_m``; the next is drawn uniformly inside the map
less ``margin_m``, at least ``waypoint_min_m`` away and within ``waypoint_turn_rad`` of the robot's heading where
such a point exists (fewer turns on the spot); one not reached within ``waypoint_timeout_s`` is replaced.
The drive ends after ``duration_s`` of recording, or earlier when the robot leaves the map less half the margin
(``status`` says which).

The labels of a drive come from the caller (``label_fn(recording)``, e.g.
:class:`stability_nav.estimator.path_labels.table.DriveLabeller`): this module runs no estimator.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from stability_nav.elevation import HitLog
from stability_nav.envs.range_sensor import ElevationMapper, RangeSensor, RangeSensorConfig
from stability_nav.envs.sensors import ImuNoise
from stability_nav.errors import ConfigError
from stability_nav.grid import Grid
from stability_nav.limits import check_allocation, check_range, check_seed, check_setting
from stability_nav.maps import TerrainMap
from stability_nav.recording import Recording
from stability_nav.robot import RobotParams

#: Bytes per logged hit (three float32 coordinates plus the scan index and list overhead, generously).
HIT_BYTES = 32


@dataclass(frozen=True)
class SensedDriveConfig:
    """A drive with the range sensor.

    Attributes:
        duration_s: Recorded duration (s).
        seed: Seeds the waypoints, speeds, IMU and GNSS noise and the range noise (each its own stream).
        speeds_mps: Speed levels (m/s) the drive holds, each for a time drawn from ``hold_s``.
        hold_s: Range of the hold time of a speed (s).
        margin_m: Waypoints keep this far from the map's edges (m).
        waypoint_min_m: The next waypoint lies at least this far from the robot (m).
        waypoint_turn_rad: ... and within this bearing of its heading (rad), where the map allows.
        reach_m: A waypoint counts as reached within this distance (m).
        waypoint_timeout_s: A waypoint not reached within this time (s) is replaced.
        heading_gain: Yaw-rate command per radian of heading error (1/s).
        slow_turn_rad: Above this heading error (rad) the robot drives at the lowest speed level.
        control_hz: Command rate (Hz); must divide the physics rate.
        contact_hz: Rate of the per-tyre terrain-class contact update (Hz); must divide the physics rate.
        settle_s: Unrecorded settling at the start (s).
        sensor: The range sensor (mount, rays, range, noise, rate).
        map_resolution_m: Cell size of the elevation map (m); None: the terrain map's.
        robot, imu_noise: As in a trial.
        start_time_ns: ROS time of the first recorded instant (ns).

    Raises:
        ConfigError: a value outside its range.
    """

    duration_s: float = 60.0
    seed: int = 0
    speeds_mps: tuple[float, ...] = (0.5, 1.0, 1.5)
    hold_s: tuple[float, float] = (3.0, 8.0)
    margin_m: float = 3.0
    waypoint_min_m: float = 6.0
    waypoint_turn_rad: float = math.radians(100.0)
    reach_m: float = 1.0
    waypoint_timeout_s: float = 30.0
    heading_gain: float = 1.5
    slow_turn_rad: float = math.radians(35.0)
    control_hz: float = 10.0
    contact_hz: float = 100.0
    settle_s: float = 0.5
    sensor: RangeSensorConfig = field(default_factory=RangeSensorConfig)
    map_resolution_m: float | None = None
    robot: RobotParams = field(default_factory=RobotParams)
    imu_noise: ImuNoise = field(default_factory=ImuNoise)
    start_time_ns: int = 1_700_000_000_000_000_000

    def __post_init__(self) -> None:
        name = type(self).__name__
        check_setting(f"{name}.duration_s", self.duration_s, "drive_s")
        check_seed(f"{name}.seed", self.seed)
        speeds = np.asarray(self.speeds_mps, dtype=float).reshape(-1)
        top = self.robot.max_linear_speed_mps
        if speeds.size == 0 or not np.all(np.isfinite(speeds)) or np.any(speeds <= 0) or np.any(speeds > top):
            raise ConfigError(f"{name}.speeds_mps must be speeds in (0, {top:g}] m/s, got {self.speeds_mps!r}.")
        lo, hi = (float(v) for v in self.hold_s)
        if not (0 < lo <= hi <= 3600):
            raise ConfigError(f"{name}.hold_s must be (low, high) with 0 < low <= high <= 3600 s, got {self.hold_s!r}.")
        for key in ("margin_m", "waypoint_min_m", "reach_m", "waypoint_timeout_s", "heading_gain"):
            check_range(f"{name}.{key}", getattr(self, key), 1e-3, 1e4)
        check_range(f"{name}.slow_turn_rad", self.slow_turn_rad, 0.0, math.pi, "rad")
        check_range(f"{name}.waypoint_turn_rad", self.waypoint_turn_rad, 0.0, math.pi, "rad")
        check_range(f"{name}.settle_s", self.settle_s, 0.0, 60.0, "s")
        if self.map_resolution_m is not None:
            check_range(f"{name}.map_resolution_m", self.map_resolution_m, 0.01, 1.0, "m")


@dataclass(eq=False)
class SensedDrive:
    """What one drive with the range sensor recorded.

    Attributes:
        recording: The sensor streams in memory (IMU 200 Hz, odometry 50 Hz, GNSS 10 Hz), as a bag reader gives.
        hits: Every scan's stamp and hit points (world frame).
        elevation: The elevation map at the end of the drive (``elevation``, ``elevation_count``; NaN unknown),
            over the terrain map's extent, frame ``"odom"`` (the simulator's odometry is its world frame).
        terrain_map: The map driven on (its classes are not used by the drive; evaluation may use them).
        status: ``"completed"``, ``"left the map"`` or ``"physics diverged"``.
        drive_s: Recorded drive time (s).
        wall_s: Wall time of the simulation (s, realising the map included).
        label_s: Wall time of ``label_fn`` (s; 0 without one).
        waypoints_reached: Waypoints reached.
        seed: The config's seed.
        labels: ``label_fn(recording)`` when a labeller was given, else None.
    """

    recording: Recording
    hits: HitLog
    elevation: Grid
    terrain_map: TerrainMap
    status: str
    drive_s: float
    wall_s: float
    waypoints_reached: int
    seed: int
    label_s: float = 0.0
    labels: Any = None

    def summary(self) -> dict:
        """JSON-ready numbers of the drive (no arrays)."""
        known = np.isfinite(self.elevation.layers["elevation"])
        return {
            "map_seed": self.terrain_map.seed,
            "classes": list(self.terrain_map.class_names),
            "seed": self.seed,
            "status": self.status,
            "drive_s": self.drive_s,
            "wall_s": self.wall_s,
            "label_s": self.label_s,
            "waypoints_reached": self.waypoints_reached,
            "scans": len(self.hits),
            "hits": self.hits.n_hits,
            "elevation_known_share": float(known.mean()),
        }


class _Waypoints:
    """Seeded waypoints inside the map, and the speed schedule."""

    def __init__(self, tmap: TerrainMap, cfg: SensedDriveConfig, rng: np.random.Generator) -> None:
        xmin, xmax, ymin, ymax = tmap.extent_m
        m = cfg.margin_m
        if xmax - xmin <= 2 * m or ymax - ymin <= 2 * m:
            raise ConfigError(
                f"The map ({xmax - xmin:g} x {ymax - ymin:g} m) leaves no room for waypoints {m:g} m from its edges; "
                "use a larger map or a smaller margin_m."
            )
        self.box = (xmin + m, xmax - m, ymin + m, ymax - m)
        self.cfg, self.rng = cfg, rng
        self.reached = 0

    def draw(self, x: float, y: float, yaw: float) -> np.ndarray:
        """The first of 64 uniform candidates at least ``waypoint_min_m`` from ``(x, y)`` and within
        ``waypoint_turn_rad`` of ``yaw``; else the first far enough; else the farthest."""
        x0, x1, y0, y1 = self.box
        cand = np.column_stack([self.rng.uniform(x0, x1, 64), self.rng.uniform(y0, y1, 64)])
        d = np.hypot(cand[:, 0] - x, cand[:, 1] - y)
        turn = np.abs(np.angle(np.exp(1j * (np.arctan2(cand[:, 1] - y, cand[:, 0] - x) - yaw))))
        far = d >= self.cfg.waypoint_min_m
        for ok in (np.flatnonzero(far & (turn <= self.cfg.waypoint_turn_rad)), np.flatnonzero(far)):
            if ok.size:
                return cand[ok[0]]
        return cand[int(np.argmax(d))]

    def speed(self) -> tuple[float, float]:
        """``(speed m/s, hold s)`` of the next speed segment."""
        return float(self.rng.choice(self.cfg.speeds_mps)), float(self.rng.uniform(*self.cfg.hold_s))


def _steer(x: float, y: float, yaw: float, goal: np.ndarray, v_level: float, cfg: SensedDriveConfig) -> tuple:
    """``(v m/s, w rad/s)`` toward ``goal``."""
    err = math.atan2(goal[1] - y, goal[0] - x) - yaw
    err = (err + math.pi) % (2 * math.pi) - math.pi
    w_max = cfg.robot.max_angular_speed_radps
    w = max(-w_max, min(w_max, cfg.heading_gain * err))
    v = v_level if abs(err) <= cfg.slow_turn_rad else min(v_level, min(cfg.speeds_mps))
    return v, w


def _divisor(name: str, rate_hz: float, physics_hz: int) -> int:
    n = physics_hz / rate_hz
    if abs(n - round(n)) > 1e-6 or round(n) < 1:
        raise ConfigError(f"SensedDriveConfig.{name} must divide the {physics_hz} Hz physics rate, got {rate_hz!r}.")
    return int(round(n))


def _inside(tmap: TerrainMap, x: float, y: float, margin_m: float) -> bool:
    xmin, xmax, ymin, ymax = tmap.extent_m
    return xmin + margin_m <= x <= xmax - margin_m and ymin + margin_m <= y <= ymax - margin_m


@dataclass
class _Loop:
    """The drive's moving parts."""

    sim: Any
    contacts: Any
    sensor: RangeSensor
    mapper: ElevationMapper
    hits: HitLog
    route: _Waypoints


def _run(loop: _Loop, tmap: TerrainMap, cfg: SensedDriveConfig) -> str:
    """The control loop; returns the status."""
    sim = loop.sim
    n_ctrl = _divisor("control_hz", cfg.control_hz, sim.steps_per_s)
    n_cont = math.gcd(n_ctrl, _divisor("contact_hz", cfg.contact_hz, sim.steps_per_s))
    pos = sim.position_m
    goal, goal_t = loop.route.draw(pos[0], pos[1], sim.yaw_rad), 0.0
    v_level, hold_end = loop.route.speed()
    while sim.time_s < cfg.duration_s - 1e-9:
        x, y, yaw = float(sim.position_m[0]), float(sim.position_m[1]), sim.yaw_rad
        if not _inside(tmap, x, y, cfg.margin_m / 2):
            return "left the map"
        pts = loop.sensor.scan_if_due(sim.data, sim.time_s)
        if pts is not None:
            loop.hits.add(sim.t_ns, pts)
            loop.mapper.integrate(pts)
        if math.hypot(goal[0] - x, goal[1] - y) <= cfg.reach_m or sim.time_s - goal_t > cfg.waypoint_timeout_s:
            loop.route.reached += math.hypot(goal[0] - x, goal[1] - y) <= cfg.reach_m
            goal, goal_t = loop.route.draw(x, y, yaw), sim.time_s
        if sim.time_s >= hold_end:
            v_level, hold = loop.route.speed()
            hold_end = sim.time_s + hold
        sim.command(*_steer(x, y, yaw, goal, v_level, cfg))
        for _ in range(n_ctrl // n_cont):
            loop.contacts.update(sim.data)
            sim.step(n_cont)
        if not (np.all(np.isfinite(sim.data.qpos)) and np.all(np.isfinite(sim.data.qvel))):
            return "physics diverged"
    return "completed"


def sensed_drive(
    tmap: TerrainMap,
    cfg: SensedDriveConfig | None = None,
    *,
    world=None,
    label_fn: Callable[[Recording], Any] | None = None,
) -> SensedDrive:
    """Drive on a terrain map in MuJoCo with the range sensor building an elevation map (see the module docstring).

    Args:
        tmap: The map (start pose, extent; its classes set the surface and contact, never the sensing).
        cfg: The drive (default :class:`SensedDriveConfig`).
        world: A :class:`~stability_nav.envs.terrain_world.TerrainWorld` of ``tmap`` to reuse across drives; None
            realises the map (surface seed: the map's seed, else 0; no texture, no camera).
        label_fn: ``label_fn(recording) -> labels`` of the drive (stored in :attr:`SensedDrive.labels`), e.g.
            :class:`~stability_nav.estimator.path_labels.table.DriveLabeller`; None: no labels.

    Raises:
        ConfigError: a map too small for the margin, rates that do not divide the physics, or a hit log or
            elevation map above the memory budget.
    """
    from stability_nav.envs.sim import MemorySink, RobotSim
    from stability_nav.envs.terrain_world import ContactSelector, realise_map

    t0 = time.perf_counter()
    cfg = cfg or SensedDriveConfig()
    check_allocation(
        f"Logging the range hits of a {cfg.duration_s:g} s drive "
        f"({cfg.sensor.n_rays} rays at {cfg.sensor.rate_hz:g} Hz)",
        HIT_BYTES * cfg.sensor.n_rays * cfg.sensor.rate_hz * cfg.duration_s,
        "drive for a shorter duration_s or use fewer rays",
    )
    ss = np.random.SeedSequence([cfg.seed, 0x5E])
    route_ss, sim_ss, sensor_ss = ss.spawn(3)
    route = _Waypoints(tmap, cfg, np.random.default_rng(route_ss))
    tw = (
        world if world is not None else realise_map(tmap, seed=tmap.seed if tmap.seed is not None else 0, texture=False)
    )
    mapper = ElevationMapper(tmap.origin_m, tmap.size_m, cfg.map_resolution_m or tmap.resolution_m, frame_id="odom")
    sink = MemorySink()
    sim = RobotSim(
        tw.world,
        seed=sim_ss,
        heightfield=tw.heightfield,
        imu_noise=cfg.imu_noise,
        sink=sink,
        start_time_ns=cfg.start_time_ns,
        start_xy_m=tw.start_xy_m,
        start_yaw_rad=tw.start_yaw_rad,
    )
    hits = HitLog()
    with sim:
        contacts = ContactSelector(sim.model, tw.terrain_map)
        contacts.update(sim.data)
        sensor = RangeSensor(sim.model, cfg.sensor, np.random.default_rng(sensor_ss))
        sim.command(0.0, 0.0)
        sim.settle(cfg.settle_s)
        status = _run(_Loop(sim, contacts, sensor, mapper, hits, route), tmap, cfg)
        drive_s = sim.time_s
    recording = sink.recording(source=f"sensed drive (map seed {tmap.seed}, seed {cfg.seed})")
    drive = SensedDrive(
        recording=recording,
        hits=hits,
        elevation=mapper.grid(),
        terrain_map=tmap,
        status=status,
        drive_s=float(drive_s),
        wall_s=time.perf_counter() - t0,
        waypoints_reached=int(route.reached),
        seed=int(cfg.seed),
    )
    if label_fn is not None:
        t1 = time.perf_counter()
        drive.labels = label_fn(recording)
        drive.label_s = time.perf_counter() - t1
    return drive


__all__ = ["SensedDrive", "SensedDriveConfig", "sensed_drive"]
