"""One simulated field trial, as in the paper (section IV-B): start facing the marker, sit still, drive
straight at a constant commanded speed, stop short of the marker.

A trial may also drive a curved path (:attr:`TrialConfig.path`, :mod:`stability_nav.envs.paths`: arcs,
S-curves, slaloms, speed steps): it is then timed by the path, and its one marker board stands where it stays in
the camera's view along the planned path (:func:`~stability_nav.envs.paths.place_board`); the default
``straight`` path is the paper's trial, unchanged.

A trial is a schedule on a :class:`~stability_nav.envs.sim.RobotSim`: it steps MuJoCo at 600 Hz and the sim
emits, in time order, to a :class:`~stability_nav.envs.sim.SensorSink`: IMU samples at 200 Hz, GNSS fixes at
10 Hz, ground-truth odometry at 50 Hz and JPEG camera frames at 60 Hz. A sink writes a ROS 2 bag
(``stability_nav.io.bag_writer.BagSink``) or keeps arrays in memory (:class:`~stability_nav.envs.sim.MemorySink`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from stability_nav.envs.heightfield import Heightfield
from stability_nav.envs.paths import BoardPlacement, PathSpec, YawRamp, place_board, plan
from stability_nav.envs.sensors import GpsNoise, ImuNoise
from stability_nav.envs.sim import RobotSim, SensorSink
from stability_nav.envs.world import CameraSpec, WorldSpec
from stability_nav.errors import ConfigError
from stability_nav.marker import MarkerSpec
from stability_nav.robot import RobotParams
from stability_nav.terrain import TerrainSpec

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
        field_margin_m: Terrain extent behind the start (m); the field ends ``field_margin_m / 2`` beyond the
            marker.
        field_half_width_m: Terrain half-width across the driving direction (m).
        path: The driven path; ``straight`` (default) is the paper's trial. A curved path ignores
            ``marker.distance_m`` and ``stop_distance_m`` (the board is placed for it, at least
            ``min_board_distance_m`` from the camera) and ``max_duration_s``.
        min_board_distance_m: Least planned camera-to-board distance of a curved path (m).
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
    path: PathSpec = field(default_factory=PathSpec)
    min_board_distance_m: float = 2.0

    def __post_init__(self) -> None:
        vmax, wmax = self.robot.max_linear_speed_mps, self.robot.max_angular_speed_radps
        if self.path.curved and abs(self.path.yaw_rate_radps) > wmax + 1e-9:
            raise ConfigError(
                f"Yaw rate {self.path.yaw_rate_radps!r} rad/s is beyond the robot's limit {wmax} rad/s; "
                f"choose --yaw-rate up to {wmax}."
            )
        if self.path.curved and self.heading_gain > 0:
            raise ConfigError("heading_gain steers toward the marker on straight trials only; set it to 0.")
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
        if self.path.curved:
            return f"{self.terrain.name}_{self.speed_mps:.1f}_{self.path.tag}_r{self.run:03d}"
        return f"{self.terrain.name}_{self.speed_mps:.1f}_r{self.run:03d}"

    def planned(self) -> dict[str, np.ndarray]:
        """The curved path's kinematic plan (:func:`stability_nav.envs.paths.plan`)."""
        r = self.robot
        return plan(self.path, self.speed_mps, r.max_linear_speed_mps, r.max_linear_accel_mps2)

    def board(self) -> BoardPlacement:
        """Where the board of a curved path stands (:func:`stability_nav.envs.paths.place_board`).

        Raises:
            ConfigError: No position keeps it in view (too long a turn).
        """
        cached = self.__dict__.get("_board")
        if cached is None:
            cached = self._place_board()
            object.__setattr__(self, "_board", cached)  # not a field: equality, replace and asdict ignore it
        return cached

    def _place_board(self) -> BoardPlacement:
        return place_board(
            self.planned(),
            camera_forward_m=float(self.robot.camera_pos_m[0]),
            half_fov_rad=float(np.arctan2(self.camera.width / 2, self.camera.focal_px()[0])),
            board_m=self.marker.board_m,
            min_distance_m=self.min_board_distance_m,
        )

    @property
    def marker_position_m(self) -> tuple[float, float, float]:
        """Marker centre in the world frame (m): ``marker.position_m`` on straight trials, the placed board's
        on curved ones."""
        if not self.path.curved:
            return self.marker.position_m
        b = self.board()
        return (b.x_m, b.y_m, self.marker.center_height_m)

    def path_record(self) -> dict:
        """Extra ``trial.json`` keys of a curved path (``path``: its spec; ``board``: its placement); none on
        straight trials."""
        if not self.path.curved:
            return {}
        b = self.board()
        board = {"x_m": b.x_m, "y_m": b.y_m, "yaw_deg": float(np.degrees(b.yaw_rad)), "margin_deg": b.margin_deg}
        return {"path": self.path.to_dict(), "board": {**board, "distance_range_m": list(b.distance_range_m)}}

    def world(self) -> WorldSpec:
        """The trial's world: the marker board ahead, terrain from behind the start to beyond the board."""
        if self.path.curved:
            return self._curved_world()
        m, w = self.field_margin_m, self.field_half_width_m
        return WorldSpec(
            robot=self.robot,
            terrain=self.terrain,
            marker=self.marker,
            camera=self.camera,
            field_x_m=(-m, self.marker.distance_m + m / 2),
            field_y_m=(-w, w),
        )

    def _curved_world(self) -> WorldSpec:
        """A curved path's world: terrain over the planned path and the board, ``field_margin_m`` around them
        (at least ``field_half_width_m`` across), the board at its placement."""
        p, b = self.planned(), self.board()
        pad = max(self.field_margin_m, self.field_half_width_m)
        xs, ys = np.append(p["x"], b.x_m), np.append(p["y"], b.y_m)
        return WorldSpec(
            robot=self.robot,
            terrain=self.terrain,
            marker=self.marker,
            camera=self.camera,
            field_x_m=(float(xs.min() - pad), float(xs.max() + pad)),
            field_y_m=(float(ys.min() - pad), float(ys.max() + pad)),
            marker_pose=(b.x_m, b.y_m, 0.0, b.yaw_rad),
        )

    def sim(
        self, sink: SensorSink | None = None, heightfield: Heightfield | None = None, *, overlap_camera: bool = False
    ) -> RobotSim:
        """A :class:`RobotSim` of this trial: seed ``(seed, run)``, its noise, camera and start time
        (``overlap_camera``: see :class:`RobotSim`)."""
        return RobotSim(
            self.world(),
            seed=(self.seed, self.run),
            heightfield=heightfield,
            imu_noise=self.imu_noise,
            gps_noise=self.gps_noise,
            render=self.render,
            sink=sink,
            start_time_ns=self.start_time_ns,
            overlap_camera=overlap_camera,
        )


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


def is_curved_trial_id(trial_id: str) -> bool:
    """Whether a :attr:`TrialConfig.trial_id` (``<terrain>_<speed>[_<path tag>]_r<run>``; terrain names and path
    tags may hold ``_``) names a curved path: a straight trial's id has its speed just before the run number."""
    parts = str(trial_id).split("_")
    try:
        float(parts[-2])
    except (IndexError, ValueError):
        return True
    return False


def run_trial(
    cfg: TrialConfig,
    sink: SensorSink,
    *,
    on_step: Callable[[float], None] | None = None,
    heightfield: Heightfield | None = None,
    after_step: Callable[[RobotSim], None] | None = None,
) -> TrialSummary:
    """Simulate one trial and send its messages to ``sink``.

    Args:
        cfg: The trial.
        sink: Receiver of messages (bag writer or memory).
        on_step: Called with the recorded sim time (s) every 0.5 s, for progress bars.
        heightfield: Reuse a surface (else generated from ``cfg.seed, cfg.run``).
        after_step: Called with the sim after every recorded physics step (600 Hz), e.g. to sample
            :class:`~stability_nav.envs.physics_metrics.StabilityMeter` on the IMU stamps
            (``sim.n_steps % sim.sensor_every["imu"] == 0``, stamp ``sim.t_ns``). It must only read the sim:
            the trial is then the same as without it.

    Returns:
        A summary of the drive.
    """
    with cfg.sim(sink, heightfield, overlap_camera=True) as sim:  # the last frame reaches the sink at exit
        step = sim.step if after_step is None else _stepper(sim, after_step)
        return _drive_path(cfg, sim, on_step, step) if cfg.path.curved else _drive(cfg, sim, on_step, step)


def _stepper(sim: RobotSim, after_step: Callable[[RobotSim], None]) -> Callable[[], None]:
    """One physics step of ``sim``, then ``after_step(sim)``."""

    def step() -> None:
        sim.step()
        after_step(sim)

    return step


def _heading_rate(cfg: TrialConfig, sim: RobotSim) -> float:
    """Yaw-rate feedback toward the marker (rad/s) while moving forward; 0 when ``heading_gain`` is 0."""
    if not (sim.applied_speed_mps > 0 and cfg.heading_gain > 0):
        return 0.0
    x, y = sim.data.qpos[0:2]
    bearing = np.arctan2(-y, cfg.marker.distance_m - x)
    return cfg.heading_gain * float(np.angle(np.exp(1j * (bearing - sim.yaw_rad))))


def _drive(cfg: TrialConfig, sim: RobotSim, on_step, step: Callable[[], None]) -> TrialSummary:
    dt, a_max = sim.dt, cfg.robot.max_linear_accel_mps2
    sim.command(0.0)
    sim.settle(cfg.settle_s)
    x0 = float(sim.data.qpos[0])
    idle_steps, max_steps = int(round(cfg.idle_s / dt)), int(round(cfg.max_duration_s / dt))
    stop_steps = int(round((cfg.stop_s + cfg.speed_mps / a_max) / dt))
    stop_x = cfg.marker.distance_m - cfg.stop_distance_m
    k, stop_k, reached = 0, None, False
    while True:
        v = cfg.speed_mps if k >= idle_steps and stop_k is None else 0.0
        sim.command(v)
        if cfg.heading_gain > 0:
            sim.command(v, _heading_rate(cfg, sim))
        brake_x = stop_x - sim.applied_speed_mps**2 / (2 * a_max)
        if stop_k is None and k >= idle_steps and (sim.data.qpos[0] >= brake_x or k >= max_steps):
            stop_k, reached = k, bool(sim.data.qpos[0] >= brake_x)
        if stop_k is not None and k - stop_k >= stop_steps:
            break
        step()
        k += 1
        if on_step is not None and k % 300 == 0:
            on_step(k * dt)
    return _summary(cfg, sim, x0, idle_steps, stop_k, reached)


def _drive_path(cfg: TrialConfig, sim: RobotSim, on_step, step: Callable[[], None]) -> TrialSummary:
    """A curved path: idle, the path's (v, w) command over its duration, then stop and stand ``stop_s``."""
    dt, a_max = sim.dt, cfg.robot.max_linear_accel_mps2
    sim.command(0.0)
    sim.settle(cfg.settle_s)
    x0 = float(sim.data.qpos[0])
    idle_steps = int(round(cfg.idle_s / dt))
    drive_steps = int(round(cfg.path.drive_s() / dt))
    end = idle_steps + drive_steps + int(round((cfg.stop_s + cfg.speed_mps / a_max) / dt))
    ramp, vmax = YawRamp(cfg.path.yaw_accel_radps2, dt), cfg.robot.max_linear_speed_mps
    length, last = 0.0, np.array(sim.data.qpos[0:2])
    for k in range(end):
        t = np.array([(k - idle_steps) * dt])
        sim.command(float(cfg.path.speed_target(t, cfg.speed_mps, vmax)[0]), ramp(float(cfg.path.yaw_target(t)[0])))
        step()
        xy = np.array(sim.data.qpos[0:2])
        length, last = length + float(np.hypot(*(xy - last))), xy
        if on_step is not None and (k + 1) % 300 == 0:
            on_step((k + 1) * dt)
    summary = _summary(cfg, sim, x0, idle_steps, idle_steps + drive_steps, True)
    drive_s = drive_steps * dt
    return replace(summary, distance_m=length, mean_drive_speed_mps=length / max(drive_s, dt))


def _summary(cfg: TrialConfig, sim: RobotSim, x0: float, idle_steps: int, stop_k: int, reached: bool) -> TrialSummary:
    dt, ev, n_steps = sim.dt, sim.sensor_every, sim.n_steps
    pos = sim.position_m
    drive_s = (stop_k - idle_steps) * dt
    return TrialSummary(
        trial_id=cfg.trial_id,
        duration_s=n_steps * dt,
        drive_start_s=idle_steps * dt,
        drive_end_s=stop_k * dt,
        distance_m=float(pos[0] - x0),
        mean_drive_speed_mps=float((pos[0] - x0) / max(drive_s, dt)),
        final_lateral_offset_m=float(pos[1]),
        final_yaw_deg=float(np.degrees(sim.yaw_rad)),
        reached_stop=reached,
        n_imu=n_steps // ev["imu"],
        n_gps=n_steps // ev["gps"],
        n_odom=n_steps // ev["odom"],
        n_frames=(n_steps // ev["camera"]) if cfg.render else 0,
    )
