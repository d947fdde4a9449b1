"""Free drives with varied speeds and turns, for IMUNet's own pretraining task (velocity regression).

A drive holds piecewise-constant body commands drawn from a seeded generator (speed and yaw rate each held
for a random segment), inside a circular arena on a terrain class; when the robot nears the arena's edge the
yaw command turns it back toward the centre. No marker, no camera. The result is a
:class:`~stability_nav.envs.sim.MemorySink`; ``sink.recording()`` is the same Recording a bag reader returns,
so windows and their velocity targets come from the estimator's windowing
(``stability_nav.estimator.labels.windows.make_windows(..., velocity_source="odom")``): ground truth from
the simulator, never an input.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from stability_nav.envs.sensors import ImuNoise
from stability_nav.envs.sim import MemorySink, RobotSim
from stability_nav.envs.world import WorldSpec
from stability_nav.robot import RobotParams
from stability_nav.terrain import TerrainSpec


@dataclass(frozen=True)
class DriveConfig:
    """A free drive.

    Attributes:
        terrain: Terrain class.
        duration_s: Recorded duration (s).
        seed, run: The drive's seed; commands, surface and noise derive from ``(seed, run)``.
        segment_s: Range of the hold time of each command (s).
        speed_range_mps: Range of commanded forward speed (m/s).
        yaw_rate_range_radps: Range of commanded yaw rate (rad/s).
        arena_radius_m: Turn back toward the centre beyond this radius (m).
        robot, imu_noise: As in a trial.
        settle_s: Unrecorded settling after spawn (s).
        idle_s: Recorded standstill before the first command (s).
        start_time_ns: ROS time of the first recorded instant (ns).
    """

    terrain: TerrainSpec
    duration_s: float = 40.0
    seed: int = 0
    run: int = 0
    segment_s: tuple[float, float] = (1.5, 4.0)
    speed_range_mps: tuple[float, float] = (0.2, 1.5)
    yaw_rate_range_radps: tuple[float, float] = (-0.5, 0.5)
    arena_radius_m: float = 7.0
    robot: RobotParams = field(default_factory=RobotParams)
    imu_noise: ImuNoise = field(default_factory=ImuNoise)
    settle_s: float = 0.5
    idle_s: float = 1.0
    start_time_ns: int = 1_700_000_000_000_000_000

    @classmethod
    def constant(
        cls, terrain: TerrainSpec, speed_mps: float, yaw_rate_radps: float = 0.0, duration_s: float = 12.0, **kw
    ) -> DriveConfig:
        """A drive holding one command ``(speed_mps, yaw_rate_radps)`` from the end of the idle to the end.

        The hold outlasts the drive and the arena (``speed_mps * duration_s + 3`` m unless given) holds its
        whole track, so the turn-back never steers. Other fields as keywords (``seed``, ``run``, ...).
        """
        kw.setdefault("arena_radius_m", abs(speed_mps) * duration_s + 3.0)
        return cls(
            terrain,
            duration_s=duration_s,
            segment_s=(duration_s + 1.0, duration_s + 1.0),
            speed_range_mps=(speed_mps, speed_mps),
            yaw_rate_range_radps=(yaw_rate_radps, yaw_rate_radps),
            **kw,
        )

    @property
    def field_half_m(self) -> float:
        """Half-side of the square terrain field around the origin (m): ``2 (arena_radius_m + 3)``."""
        return 2 * (self.arena_radius_m + 3.0)

    @property
    def arena_center_m(self) -> tuple[float, float]:
        """Start and arena centre (m): ``((arena_radius_m + 3) / 2, 0)``, the layout the drives were first
        recorded with, kept so that seeds give the same drives."""
        return ((self.arena_radius_m + 3.0) / 2, 0.0)

    def world(self) -> WorldSpec:
        """The drive's world: a square field of +-:attr:`field_half_m`, no marker."""
        half = self.field_half_m
        return WorldSpec(robot=self.robot, terrain=self.terrain, field_x_m=(-half, half), field_y_m=(-half, half))


def _next_command(cfg: DriveConfig, rng: np.random.Generator) -> tuple[float, float, float]:
    return (
        float(rng.uniform(*cfg.speed_range_mps)),
        float(rng.uniform(*cfg.yaw_rate_range_radps)),
        float(rng.uniform(*cfg.segment_s)),
    )


def _turn_back(cfg: DriveConfig, sim: RobotSim, w: float) -> float:
    """The yaw command: ``w``, or a turn toward the centre (rad/s) once outside the arena."""
    offset = sim.data.qpos[0:2] - np.asarray(cfg.arena_center_m)
    if np.hypot(*offset) <= cfg.arena_radius_m:
        return w
    back = np.arctan2(-offset[1], -offset[0])
    return float(np.clip(2.0 * np.angle(np.exp(1j * (back - sim.yaw_rad))), -0.5, 0.5))


def run_drive(cfg: DriveConfig) -> MemorySink:
    """Simulate a free drive; returns its IMU (200 Hz), odometry (50 Hz) and GNSS (10 Hz) in memory."""
    sink = MemorySink()
    sim = RobotSim(
        cfg.world(),
        seed=(cfg.seed, cfg.run),
        imu_noise=cfg.imu_noise,
        sink=sink,
        start_time_ns=cfg.start_time_ns,
        start_xy_m=cfg.arena_center_m,
    )
    with sim:
        rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, cfg.run, 1]))
        sim.settle(cfg.settle_s)
        v, w = 0.0, 0.0
        n_steps, seg_end = int(round(cfg.duration_s * sim.steps_per_s)), int(round(cfg.idle_s * sim.steps_per_s))
        for k in range(1, n_steps + 1):
            if k >= seg_end:
                v, w, hold = _next_command(cfg, rng)
                seg_end = k + int(round(hold * sim.steps_per_s))
            w = _turn_back(cfg, sim, w)
            sim.command(v, w)
            sim.step()
    return sink
