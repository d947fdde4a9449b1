"""Free drives with varied speeds and turns, for IMUNet's own pretraining task (velocity regression).

A drive holds piecewise-constant body commands drawn from a seeded generator (speed and yaw rate each held
for a random segment), inside a circular arena on a terrain class; when the robot nears the arena's edge the
yaw command turns it back toward the centre. No camera. The result is IMU windows (6 x 200) with the mean
body-frame velocity over each window as target — ground truth from the simulator, never an input.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np
from stability_nav.envs.model import MarkerSpec
from stability_nav.envs.sensors import ImuNoise
from stability_nav.envs.trial import MemorySink, TrialConfig, _Trial, emit_sensors

from stability_nav.robot import RobotParams
from stability_nav.spec import WINDOW_SPEC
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

    def trial_config(self) -> TrialConfig:
        """The world of the drive: a field of +-(arena + 3) m around the centre, no camera."""
        half = self.arena_radius_m + 3.0
        return TrialConfig(
            terrain=self.terrain,
            seed=self.seed,
            run=self.run,
            robot=self.robot,
            imu_noise=self.imu_noise,
            render=False,
            marker=MarkerSpec(distance_m=half),
            stop_distance_m=1.0,
            field_margin_m=2 * half,
            field_half_width_m=2 * half,
        )


def _next_command(cfg: DriveConfig, rng: np.random.Generator) -> tuple[float, float, float]:
    return (
        float(rng.uniform(*cfg.speed_range_mps)),
        float(rng.uniform(*cfg.yaw_rate_range_radps)),
        float(rng.uniform(*cfg.segment_s)),
    )


def run_drive(cfg: DriveConfig) -> MemorySink:
    """Simulate a free drive; returns its IMU (200 Hz), odometry (50 Hz) and GNSS (10 Hz) in memory."""
    tcfg = cfg.trial_config()
    trial = _Trial(tcfg)
    m, d = trial.model, trial.data
    rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, cfg.run, 1]))
    centre = np.array([tcfg.marker.distance_m / 2, 0.0])
    d.qpos[0] = centre[0]  # start at the arena centre
    mujoco.mj_forward(m, d)
    mujoco.mj_step(m, d, nstep=int(round(tcfg.settle_s / m.opt.timestep)))
    sink, acc = MemorySink(), np.zeros(6)
    g, a = trial._sid["imu_gyro"], trial._sid["imu_accel"]
    v, w, hold = 0.0, 0.0, tcfg.idle_s
    n_steps, seg_end = int(round(cfg.duration_s * trial.steps_per_s)), int(round(hold * trial.steps_per_s))
    for k in range(1, n_steps + 1):
        if k >= seg_end:
            v, w, hold = _next_command(cfg, rng)
            seg_end = k + int(round(hold * trial.steps_per_s))
        offset = d.qpos[0:2] - centre
        if np.hypot(*offset) > cfg.arena_radius_m:
            back = np.arctan2(-offset[1], -offset[0])
            w = float(np.clip(2.0 * np.angle(np.exp(1j * (back - trial.yaw()))), -0.5, 0.5))
        trial.command(v, w)
        mujoco.mj_step(m, d)
        acc[:3] += d.sensordata[g : g + 3]
        acc[3:] += d.sensordata[a : a + 3]
        emit_sensors(trial, sink, k, tcfg.start_time_ns + k * 1_000_000_000 // trial.steps_per_s, acc)
    trial.close()
    return sink


def velocity_windows(sink: MemorySink, stride: int = 50) -> tuple[np.ndarray, np.ndarray]:
    """IMU windows and their velocity targets.

    Returns:
        X6: (N, 6, 200) float32, channels gyro xyz (rad/s), accel xyz (m/s^2), body frame.
        v: (N, 2) float32 mean body-frame (vx, vy) over each window (m/s), from ground-truth odometry.
    """
    a = sink.arrays()
    L = WINDOW_SPEC.length
    imu = np.concatenate([a["imu_gyro"], a["imu_accel"]], axis=1).astype(np.float32)  # (T, 6)
    t = a["imu_t"].astype(np.float64)
    vel = np.stack([np.interp(t, a["odom_t"].astype(np.float64), a["odom_lin"][:, i]) for i in range(2)], axis=1)
    starts = np.arange(0, len(t) - L + 1, stride)
    idx = starts[:, None] + np.arange(L)[None, :]
    X6 = imu[idx].transpose(0, 2, 1)
    v = vel[idx].mean(axis=1).astype(np.float32)
    return np.ascontiguousarray(X6), v
