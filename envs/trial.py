"""One simulated field trial, as in the paper (section IV-B): start facing the marker, sit still, drive
straight at a constant commanded speed, stop short of the marker.

The driver steps MuJoCo at 600 Hz and emits, in time order, to a :class:`TrialSink`: IMU samples at 200 Hz,
GNSS fixes at 10 Hz, ground-truth odometry at 50 Hz and JPEG camera frames at 60 Hz. A sink writes a ROS 2
bag (``stability_nav.io.bag_writer.BagSink``) or keeps arrays in memory (:class:`MemorySink`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import cv2
import mujoco
import numpy as np
from stability_nav.envs.model import CameraSpec, MarkerSpec, WorldSpec, build_model
from stability_nav.envs.sensors import GpsModel, GpsNoise, ImuModel, ImuNoise, make_renderer
from stability_nav.envs.terrain import Heightfield, generate_heightfield

from stability_nav.errors import ConfigError
from stability_nav.robot import RobotParams
from stability_nav.spec import WINDOW_SPEC
from stability_nav.terrain import TerrainSpec

#: Sensor rates of the simulated robot (Hz): the paper's Duro IMU/GNSS and D455 colour stream.
SENSOR_RATES_HZ: dict[str, float] = {"imu": WINDOW_SPEC.rate_hz, "gps": 10.0, "odom": 50.0, "camera": 60.0}

#: Speed levels of the paper's trials (m/s).
PAPER_SPEEDS_MPS: tuple[float, ...] = (0.5, 1.0, 1.5)


@dataclass(frozen=True)
class TrialConfig:
    """A field trial.

    Attributes:
        terrain: Terrain class.
        speed_mps: Commanded forward speed (m/s), at most the robot's limit.
        seed: Seed of the trial grid; the surface and the noise derive from ``(seed, run)``, so the same run
            index drives the same patch of ground at every speed.
        run: Run index.
        robot, marker, camera: Component specs.
        imu_noise, gps_noise: Sensor noise.
        settle_s: Unrecorded settling after spawn (s).
        idle_s: Recorded standstill before driving (s).
        stop_distance_m: Stop when base_link is this far before the marker board (m).
        stop_s: Recorded standstill after the stop command (s).
        max_duration_s: Give up driving after this recorded time (s).
        heading_gain: Yaw-rate feedback toward the marker (1/s); 0 = open loop, as the paper's trials.
        render: Render and record camera frames.
        start_time_ns: ROS time of the first recorded instant (ns).
        field_margin_m, field_half_width_m: Terrain extent around the drive (m), see ``WorldSpec``.
    """

    terrain: TerrainSpec
    speed_mps: float = 1.0
    seed: int = 0
    run: int = 0
    robot: RobotParams = field(default_factory=RobotParams)
    marker: MarkerSpec = field(default_factory=MarkerSpec)
    camera: CameraSpec = field(default_factory=CameraSpec)
    imu_noise: ImuNoise = field(default_factory=ImuNoise)
    gps_noise: GpsNoise = field(default_factory=GpsNoise)
    settle_s: float = 0.5
    idle_s: float = 1.0
    stop_distance_m: float = 2.5
    stop_s: float = 1.0
    max_duration_s: float = 60.0
    heading_gain: float = 0.0
    render: bool = True
    start_time_ns: int = 1_700_000_000_000_000_000
    field_margin_m: float = 2.0
    field_half_width_m: float = 3.0

    def __post_init__(self) -> None:
        vmax = self.robot.max_linear_speed_mps
        if not 0 < self.speed_mps <= vmax + 1e-9:
            raise ConfigError(
                f"Speed {self.speed_mps!r} m/s is outside the robot's range (0, {vmax}] m/s; "
                f"choose a speed up to {vmax}."
            )
        if self.stop_distance_m >= self.marker.distance_m:
            raise ConfigError(
                f"stop_distance_m {self.stop_distance_m} must be below the marker distance {self.marker.distance_m} m."
            )

    @property
    def trial_id(self) -> str:
        return f"{self.terrain.name}_{self.speed_mps:.1f}_r{self.run:03d}"

    def world(self) -> WorldSpec:
        return WorldSpec(
            robot=self.robot,
            terrain=self.terrain,
            marker=self.marker,
            camera=self.camera,
            field_margin_m=self.field_margin_m,
            field_half_width_m=self.field_half_width_m,
        )


class TrialSink(Protocol):
    """Receives a trial's messages in time order (stamps in ns, SI units, body-frame IMU)."""

    def imu(self, t_ns: int, gyro: np.ndarray, accel: np.ndarray, quat_xyzw: np.ndarray) -> None: ...

    def gps(self, t_ns: int, lat_deg: float, lon_deg: float, alt_m: float, cov: np.ndarray) -> None: ...

    def odom(
        self, t_ns: int, pos: np.ndarray, quat_xyzw: np.ndarray, lin_body: np.ndarray, ang_body: np.ndarray
    ) -> None: ...

    def image(self, t_ns: int, jpeg: bytes, K: np.ndarray, width: int, height: int) -> None: ...


@dataclass
class MemorySink:
    """Keeps a trial's messages as lists (arrays via :meth:`arrays`)."""

    imu_t: list = field(default_factory=list)
    imu_gyro: list = field(default_factory=list)
    imu_accel: list = field(default_factory=list)
    imu_quat: list = field(default_factory=list)
    gps_t: list = field(default_factory=list)
    gps_lla: list = field(default_factory=list)
    odom_t: list = field(default_factory=list)
    odom_pos: list = field(default_factory=list)
    odom_quat: list = field(default_factory=list)
    odom_lin: list = field(default_factory=list)
    odom_ang: list = field(default_factory=list)
    image_t: list = field(default_factory=list)
    images: list = field(default_factory=list)

    def imu(self, t_ns, gyro, accel, quat_xyzw) -> None:
        self.imu_t.append(t_ns)
        self.imu_gyro.append(gyro)
        self.imu_accel.append(accel)
        self.imu_quat.append(quat_xyzw)

    def gps(self, t_ns, lat_deg, lon_deg, alt_m, cov) -> None:
        self.gps_t.append(t_ns)
        self.gps_lla.append((lat_deg, lon_deg, alt_m))

    def odom(self, t_ns, pos, quat_xyzw, lin_body, ang_body) -> None:
        self.odom_t.append(t_ns)
        self.odom_pos.append(pos)
        self.odom_quat.append(quat_xyzw)
        self.odom_lin.append(lin_body)
        self.odom_ang.append(ang_body)

    def image(self, t_ns, jpeg, K, width, height) -> None:
        self.image_t.append(t_ns)
        self.images.append(jpeg)

    def arrays(self) -> dict[str, np.ndarray]:
        """All streams as numpy arrays (stamps int64 ns)."""
        names = [n for n in self.__dataclass_fields__ if n != "images"]
        out = {n: np.asarray(getattr(self, n)) for n in names}
        for n in ("imu_t", "gps_t", "odom_t", "image_t"):
            out[n] = out[n].astype(np.int64)
        return out


@dataclass(frozen=True)
class TrialSummary:
    """What a trial did (for progress output and the metadata file)."""

    trial_id: str
    duration_s: float
    drive_start_s: float
    drive_end_s: float
    distance_m: float
    mean_drive_speed_mps: float
    final_lateral_offset_m: float
    final_yaw_deg: float
    reached_stop: bool
    n_imu: int
    n_gps: int
    n_odom: int
    n_frames: int


def _steps_per(rate_hz: float, dt: float) -> int:
    n = 1.0 / (rate_hz * dt)
    if abs(n - round(n)) > 1e-6:
        raise ConfigError(f"Physics step {dt} s does not divide the {rate_hz} Hz sensor period.")
    return int(round(n))


def _wheel_targets(robot: RobotParams, v: float, w: float) -> np.ndarray:
    """Wheel spin targets (rad/s) fl, fr, rl, rr for a body command (v m/s, w rad/s), clamped to limits."""
    v = float(np.clip(v, -robot.max_linear_speed_mps, robot.max_linear_speed_mps))
    w = float(np.clip(w, -robot.max_angular_speed_radps, robot.max_angular_speed_radps))
    half = robot.track_multiplier * robot.track_m / 2
    left, right = (v - w * half) / robot.wheel_radius_m, (v + w * half) / robot.wheel_radius_m
    return np.array([left, right, left, right])


def _quat_xyzw(q_wxyz: np.ndarray) -> np.ndarray:
    return np.array([q_wxyz[1], q_wxyz[2], q_wxyz[3], q_wxyz[0]])


class _Trial:
    """Stateful stepping of one trial (kept small; the public entry point is :func:`run_trial`)."""

    def __init__(self, cfg: TrialConfig, hf: Heightfield | None = None) -> None:
        self.cfg = cfg
        rng_terrain, rng_imu, rng_gps = (
            np.random.default_rng(s) for s in np.random.SeedSequence([cfg.seed, cfg.run]).spawn(3)
        )
        world = cfg.world()
        xr, yr = world.field_ranges()
        self.hf = hf or generate_heightfield(cfg.terrain, rng_terrain, x_range_m=xr, y_range_m=yr)
        self.model = build_model(world, self.hf)
        self.data = mujoco.MjData(self.model)
        self.imu = ImuModel(cfg.imu_noise, rng_imu)
        self.gps = GpsModel(cfg.gps_noise, rng_gps)
        dt = self.model.opt.timestep
        self.steps_per_s = int(round(1.0 / dt))
        if abs(self.steps_per_s * dt - 1.0) > 1e-6:
            raise ConfigError(f"Physics step {dt} s must divide one second exactly (e.g. 1/600 s).")
        self.every = {k: _steps_per(r, dt) for k, r in SENSOR_RATES_HZ.items()}
        self.every["camera"] = _steps_per(cfg.camera.rate_hz, dt)
        self._sid = {n: self.model.sensor(n).adr[0] for n in ("imu_gyro", "imu_accel", "imu_quat")}
        self.renderer, self.scene_opt = (
            make_renderer(self.model, cfg.camera.width, cfg.camera.height) if cfg.render else (None, None)
        )
        self.K = cfg.camera.K()
        self._v_cmd = 0.0

    def close(self) -> None:
        if self.renderer is not None:
            self.renderer.close()

    def body_state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(pos (3,), quat wxyz (4,), body linear vel (3,), body angular vel (3,)) of base_link."""
        d = self.data
        q = d.qpos[3:7].copy()
        R = np.empty(9)
        mujoco.mju_quat2Mat(R, q)
        return d.qpos[0:3].copy(), q, R.reshape(3, 3).T @ d.qvel[0:3], d.qvel[3:6].copy()

    def yaw(self) -> float:
        w, x, y, z = self.data.qpos[3:7]
        return float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))

    def command(self, v: float, w: float = 0.0) -> None:
        """Set the wheel servos for a body command (v m/s, w rad/s); heading hold adds to w when enabled.

        The forward speed is slewed toward ``v`` at the robot's ``max_linear_accel_mps2``.
        """
        dv = self.cfg.robot.max_linear_accel_mps2 * self.model.opt.timestep
        self._v_cmd += float(np.clip(v - self._v_cmd, -dv, dv))
        v = self._v_cmd
        if v > 0 and self.cfg.heading_gain > 0:
            x, y = self.data.qpos[0:2]
            bearing = np.arctan2(-y, self.cfg.marker.distance_m - x)
            w += self.cfg.heading_gain * np.angle(np.exp(1j * (bearing - self.yaw())))
        self.data.ctrl[:] = _wheel_targets(self.cfg.robot, v, w)

    def frame(self) -> bytes:
        self.renderer.update_scene(self.data, camera="front_color", scene_option=self.scene_opt)
        rgb = self.renderer.render()
        ok, buf = cv2.imencode(".jpg", rgb[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, self.cfg.camera.jpeg_quality])
        return buf.tobytes()


def emit_sensors(trial: _Trial, sink: TrialSink, k: int, t_ns: int, acc: np.ndarray) -> None:
    """Send the sensor messages due after physics step ``k`` (``acc``: summed gyro+accel substeps, reset)."""
    ev, cam = trial.every, trial.cfg.camera
    if k % ev["imu"] == 0:
        gyro, accel = trial.imu.sample(acc[:3] / ev["imu"], acc[3:] / ev["imu"])
        qa = trial._sid["imu_quat"]
        sink.imu(t_ns, gyro, accel, _quat_xyzw(trial.data.sensordata[qa : qa + 4]))
        acc[:] = 0.0
    if k % ev["odom"] == 0 or k % ev["gps"] == 0:
        pos, q, lin, ang = trial.body_state()
        if k % ev["odom"] == 0:
            sink.odom(t_ns, pos, _quat_xyzw(q), lin, ang)
        if k % ev["gps"] == 0:
            sink.gps(t_ns, *trial.gps.fix(pos), trial.gps.covariance())
    if trial.renderer is not None and k % ev["camera"] == 0:
        sink.image(t_ns, trial.frame(), trial.K, cam.width, cam.height)


def run_trial(
    cfg: TrialConfig,
    sink: TrialSink,
    *,
    on_step: Callable[[float], None] | None = None,
    heightfield: Heightfield | None = None,
) -> TrialSummary:
    """Simulate one trial and send its messages to ``sink``.

    Args:
        cfg: The trial.
        sink: Receiver of messages (bag writer or memory).
        on_step: Called with the recorded sim time (s) every 0.5 s, for progress bars.
        heightfield: Reuse a surface (else generated from ``cfg.seed, cfg.run``).

    Returns:
        A summary of the drive.
    """
    trial = _Trial(cfg, heightfield)
    try:
        return _drive(trial, sink, on_step)
    finally:
        trial.close()


def _drive(trial: _Trial, sink: TrialSink, on_step) -> TrialSummary:
    cfg, m, d = trial.cfg, trial.model, trial.data
    dt = m.opt.timestep
    trial.command(0.0)
    mujoco.mj_step(m, d, nstep=int(round(cfg.settle_s / dt)))
    g, a = trial._sid["imu_gyro"], trial._sid["imu_accel"]
    acc = np.zeros(6)
    x0 = float(d.qpos[0])
    idle_steps, max_steps = int(round(cfg.idle_s / dt)), int(round(cfg.max_duration_s / dt))
    stop_x = cfg.marker.distance_m - cfg.stop_distance_m
    k, stop_k, reached = 0, None, False
    while True:
        driving = k >= idle_steps and stop_k is None
        trial.command(cfg.speed_mps if driving else 0.0)
        brake_x = stop_x - trial._v_cmd**2 / (2 * cfg.robot.max_linear_accel_mps2)
        if stop_k is None and k >= idle_steps and (d.qpos[0] >= brake_x or k >= max_steps):
            stop_k, reached = k, bool(d.qpos[0] >= brake_x)
        stop_steps = int(round((cfg.stop_s + cfg.speed_mps / cfg.robot.max_linear_accel_mps2) / dt))
        if stop_k is not None and k - stop_k >= stop_steps:
            break
        mujoco.mj_step(m, d)
        k += 1
        acc[:3] += d.sensordata[g : g + 3]
        acc[3:] += d.sensordata[a : a + 3]
        emit_sensors(trial, sink, k, cfg.start_time_ns + k * 1_000_000_000 // trial.steps_per_s, acc)
        if on_step is not None and k % 300 == 0:
            on_step(k * dt)
    pos, _, _, _ = trial.body_state()
    ev = trial.every
    n_steps = k
    drive_s = (stop_k - idle_steps) * dt
    return TrialSummary(
        trial_id=cfg.trial_id,
        duration_s=n_steps * dt,
        drive_start_s=idle_steps * dt,
        drive_end_s=stop_k * dt,
        distance_m=float(pos[0] - x0),
        mean_drive_speed_mps=float((pos[0] - x0) / max(drive_s, dt)),
        final_lateral_offset_m=float(pos[1]),
        final_yaw_deg=float(np.degrees(trial.yaw())),
        reached_stop=reached,
        n_imu=n_steps // ev["imu"],
        n_gps=n_steps // ev["gps"],
        n_odom=n_steps // ev["odom"],
        n_frames=(n_steps // ev["camera"]) if trial.renderer is not None else 0,
    )
