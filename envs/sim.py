"""The simulation core: one robot in one MuJoCo world, driven by a body-frame command, with its sensors.

:class:`RobotSim` owns the model and data built from a :class:`~stability_nav.envs.world.WorldSpec`, the
body-frame command ``(v, omega)`` with the robot's acceleration limit, stepping, and the sensors: a 200 Hz
IMU (gyro and accelerometer averaged over the physics substeps of each sample period, then noise), 10 Hz
GNSS fixes, 50 Hz ground-truth odometry and, when rendering, camera frames at the camera's rate. Sensor
messages go in time order to an optional :class:`SensorSink` (a ROS 2 bag writer,
``stability_nav.io.bag_writer.BagSink``, or :class:`MemorySink`).

Field trials (:mod:`stability_nav.envs.trial`), free drives (:mod:`stability_nav.envs.drives`), the
Gymnasium environment and closed-loop planner drives are thin users::

    sim = RobotSim(world, seed=(seed, run), sink=MemorySink())
    sim.settle(0.5)                  # let the suspension settle, unrecorded
    sim.command(1.0, 0.2)            # v (m/s), omega (rad/s), held until the next command
    sim.advance(0.1)                 # 0.1 s of physics at 600 Hz, sensors emitted on the way
    x, y, z = sim.position_m

Time: the recorded clock counts physics steps since the last reset (``n_steps``); message stamps are
``start_time_ns + n_steps * 1e9 // steps_per_s`` (ns). :meth:`RobotSim.settle` steps physics without
advancing the clock or emitting anything.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import cv2
import mujoco
import numpy as np

from stability_nav.envs.heightfield import Heightfield, generate_heightfield
from stability_nav.envs.sensors import (
    GpsModel,
    GpsNoise,
    ImuModel,
    ImuNoise,
    RawFrame,
    apply_motion_blur,
    make_renderer,
    rotation_blur_px,
)
from stability_nav.envs.world import WorldSpec, build_model, replace_heightfield
from stability_nav.errors import ConfigError
from stability_nav.io.images import encode_jpeg
from stability_nav.io.trial_meta import TrialMeta
from stability_nav.io.validate import check_stream
from stability_nav.recording import CameraInfo, GpsStream, ImuStream, OdomStream, Recording
from stability_nav.robot import RobotParams
from stability_nav.spec import WINDOW_SPEC

#: Sample rates of the simulated sensors (Hz): the paper's Duro IMU/GNSS and the ground-truth odometry.
#: The camera runs at ``WorldSpec.camera.rate_hz``.
SENSOR_RATES_HZ: dict[str, float] = {"imu": WINDOW_SPEC.rate_hz, "gps": 10.0, "odom": 50.0}

#: Names of the MuJoCo sensors of the IMU site, in ``RobotSim.sensor_adr``.
IMU_SENSORS: tuple[str, ...] = ("imu_gyro", "imu_accel", "imu_quat")


#: The message streams a :class:`SensorSink` can receive.
SINK_STREAMS = frozenset({"imu", "gps", "odom", "image"})

# What falls due after a physics step, as bits of one int (RobotSim._due_flags).
_IMU, _ODOM, _GPS, _CAMERA, _SHUTTER = 1, 2, 4, 8, 16

#: Longest common period of the sensor rates (physics steps) tabulated in RobotSim; longer ones are worked out
#: step by step.
_DUE_TABLE_MAX = 100_000

#: IMU samples RobotSim holds back at most for a sink that takes them in batches (``imu_batch``) or for no sink.
IMU_BATCH = 64


def _sink_streams(sink) -> frozenset[str] | set[str]:
    """The streams ``sink`` declares in ``streams`` (a set of :data:`SINK_STREAMS` names), else all of them;
    proxies whose ``__getattr__`` answers every name count as declaring nothing."""
    wants = getattr(sink, "streams", SINK_STREAMS)
    return wants if isinstance(wants, (set, frozenset)) else SINK_STREAMS


def _develop(frame: RawFrame | np.ndarray, blur_px: np.ndarray | None = None) -> np.ndarray:
    """(H, W, 3) uint8 RGB of a camera frame: a renderer's read-back developed, then blurred by ``blur_px``."""
    rgb = frame.develop() if isinstance(frame, RawFrame) else frame
    return rgb if blur_px is None else apply_motion_blur(rgb, blur_px)


class SensorSink(Protocol):
    """Receives the simulator's messages in time order (stamps in ns, SI units, body-frame IMU)."""

    def imu(self, t_ns: int, gyro: np.ndarray, accel: np.ndarray, quat_xyzw: np.ndarray) -> None: ...

    def gps(self, t_ns: int, lat_deg: float, lon_deg: float, alt_m: float, cov: np.ndarray) -> None: ...

    def odom(
        self, t_ns: int, pos: np.ndarray, quat_xyzw: np.ndarray, lin_body: np.ndarray, ang_body: np.ndarray
    ) -> None: ...

    def image(self, t_ns: int, jpeg: bytes, K: np.ndarray, width: int, height: int) -> None: ...

    # Optional: ``imu_batch(t_ns, gyro, accel, quat_xyzw, lin_body)``, the IMU samples of a stretch of physics steps
    # in one call: (m,) int64 stamps, (m, 3) gyro, (m, 3) accel, (m, 4) orientation, and (m, 3) the linear velocity
    # of ``base_link`` in its body frame at each sample (``data.xmat`` transposed times ``data.qvel[0:3]`` as
    # they stand after the sample's physics step); the sink owns the arrays. A sink that records the IMU only
    # (``streams == {"imu"}``) and has it receives every IMU sample through it instead of ``imu``: the simulator
    # holds up to IMU_BATCH samples back and sends them at :meth:`RobotSim.flush`, ``reset`` and ``close``, and
    # when that many are held, numbers identical to those ``imu`` would have had.
    # Optional: ``streams``, the names (of SINK_STREAMS) the sink records; the simulator samples only those
    # (default: all). Optional: ``image_rgb(t_ns, frame, jpeg_quality, K, width, height, prepare)`` receives the
    # rendered frame instead of JPEG bytes, to develop and encode it off the stepping thread
    # (:class:`~stability_nav.io.bag_writer.BagSink` does; the bytes are those of
    # :func:`~stability_nav.io.images.encode_jpeg`): the sink owns ``frame`` and encodes ``prepare(frame)``, an
    # (H, W, 3) uint8 RGB image. ``prepare`` develops the renderer's read-back
    # (:meth:`~stability_nav.envs.sensors.RawFrame.develop`) and, for a frame exposed while the camera turned
    # (``CameraSpec.exposure_s``), applies the motion blur.


class _MemoryImages:
    """JPEG frames kept in memory, as a :class:`~stability_nav.recording.ImageSource` (decoded lazily)."""

    def __init__(self, t_ns: np.ndarray, jpegs: list[bytes]) -> None:
        self._t_ns = t_ns
        self._jpegs = jpegs

    def __len__(self) -> int:
        return len(self._jpegs)

    def frames(self) -> Iterator[tuple[int, np.ndarray]]:
        for t, jpeg in zip(self._t_ns, self._jpegs, strict=True):
            yield int(t), cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)

    def stamps(self) -> np.ndarray:
        return self._t_ns.copy()


@dataclass
class MemorySink:
    """Keeps the messages as lists; :meth:`arrays` gives numpy arrays, :meth:`recording` a Recording."""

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
    camera_info: CameraInfo | None = None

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
        if self.camera_info is None:
            self.camera_info = CameraInfo(width=int(width), height=int(height), K=np.asarray(K, np.float64))

    def arrays(self) -> dict[str, np.ndarray]:
        """All sample streams as numpy arrays (stamps int64 ns; JPEGs stay in :attr:`images`)."""
        names = [n for n in self.__dataclass_fields__ if n not in ("images", "camera_info")]
        out = {n: np.asarray(getattr(self, n)) for n in names}
        for n in ("imu_t", "gps_t", "odom_t", "image_t"):
            out[n] = out[n].astype(np.int64)
        return out

    def recording(self, source: str = "memory", metadata: TrialMeta | None = None) -> Recording:
        """The messages as the same validated :class:`~stability_nav.recording.Recording` a bag reader returns.

        Streams without messages are None; every sample stream passes ``stability_nav.io.validate``'s checks.
        The IMU is already in the body frame at 200 Hz; camera frames are decoded lazily (BGR).

        Args:
            source: Description of where the recording came from.
            metadata: Trial metadata (:class:`~stability_nav.io.trial_meta.TrialMeta`); None = none.
        """
        a = self.arrays()
        imu = gps = odom = None
        if len(a["imu_t"]):
            imu = ImuStream(
                t_ns=a["imu_t"], gyro=a["imu_gyro"], accel=a["imu_accel"], orientation=a["imu_quat"].astype(float)
            )
        if len(a["gps_t"]):
            lla = a["gps_lla"].astype(np.float64)
            gps = GpsStream(t_ns=a["gps_t"], lat_deg=lla[:, 0], lon_deg=lla[:, 1], alt_m=lla[:, 2])
        if len(a["odom_t"]):
            odom = OdomStream(
                t_ns=a["odom_t"],
                position=a["odom_pos"],
                orientation=a["odom_quat"],
                linear=a["odom_lin"],
                angular=a["odom_ang"],
            )
        streams = {n: s for n, s in (("imu", imu), ("gps", gps), ("odom", odom)) if s is not None}
        checked = {n: check_stream(n, s, source=source) for n, s in streams.items()}
        images = _MemoryImages(a["image_t"], list(self.images)) if self.images else None
        return Recording(
            source=source,
            images=images,
            camera_info=self.camera_info,
            metadata=metadata if metadata is not None else TrialMeta(),
            **checked,
        )


class _HeldImu:
    """IMU samples held back for one vectorised delivery to ``sink`` (a batch sink or None): per sample the physics
    step, the sum of the gyro and accel substeps, and what the sample's step left in ``data`` (orientation sensor,
    body-frame velocity).

    Args:
        quat, rot_T, qvel: Views of ``data``: the orientation sensor (4,) wxyz, ``base_link``'s (3, 3) rotation
            transposed and the free joint's (3,) linear velocity.
    """

    def __init__(self, quat: np.ndarray, rot_T: np.ndarray, qvel: np.ndarray) -> None:
        self._quat, self._rot_T, self._qvel = quat, rot_T, qvel
        self.k = np.empty(IMU_BATCH, np.int64)
        self.acc = np.empty((IMU_BATCH, 6))
        self.quat = np.empty((IMU_BATCH, 4))
        self.lin_body = np.empty((IMU_BATCH, 3))
        self.n = 0
        self.sink: SensorSink | None = None  # whom the held samples are for

    def add(self, k: int, acc: np.ndarray) -> bool:
        """Hold the sample of physics step ``k`` (``acc``: its substep sums, zeroed here); True when full."""
        i = self.n
        self.k[i] = k
        self.acc[i] = acc
        acc.fill(0.0)
        self.quat[i] = self._quat
        self.lin_body[i] = self._rot_T @ self._qvel  # world -> body frame, as a sink reading ``data`` computes it
        self.n = i + 1
        return self.n == IMU_BATCH


def _steps_per(rate_hz: float, dt: float) -> int:
    n = 1.0 / (rate_hz * dt)
    if abs(n - round(n)) > 1e-6:
        raise ConfigError(f"Physics step {dt} s does not divide the {rate_hz} Hz sensor period.")
    return int(round(n))


def wheel_targets(robot: RobotParams, v_mps: float, w_radps: float) -> np.ndarray:
    """Wheel spin targets (rad/s) fl, fr, rl, rr for a body command (v m/s, w rad/s), clamped to the limits."""
    left, right = _wheel_speeds(robot, v_mps, w_radps)
    return np.array([left, right, left, right])


def _clip(x: float, lo: float, hi: float) -> float:
    """``np.clip`` on one float, without numpy's per-call overhead (the same value, NaN stays NaN)."""
    return min(max(x, lo), hi)


def _wheel_speeds(robot: RobotParams, v_mps: float, w_radps: float) -> tuple[float, float]:
    """(left, right) wheel spin targets (rad/s) of a body command, clamped to the robot's limits."""
    v = _clip(float(v_mps), -robot.max_linear_speed_mps, robot.max_linear_speed_mps)
    w = _clip(float(w_radps), -robot.max_angular_speed_radps, robot.max_angular_speed_radps)
    half = robot.track_multiplier * robot.track_m / 2
    return (v - w * half) / robot.wheel_radius_m, (v + w * half) / robot.wheel_radius_m


def _quat_xyzw(q_wxyz: np.ndarray) -> np.ndarray:
    return np.array([q_wxyz[1], q_wxyz[2], q_wxyz[3], q_wxyz[0]])


class RobotSim:
    """One robot in one MuJoCo world with its command, stepping and sensors.

    Args:
        world: The world (robot, terrain, field extent, optional marker board, camera, physics step).
        seed: Seed of the world's random draws; ``np.random.SeedSequence(seed).spawn(3)`` gives the
            generators of the surface, the IMU noise and the GNSS noise, in that order.
        heightfield: The surface; None synthesises one from ``world.terrain`` over ``world.field_x_m`` x
            ``world.field_y_m`` with the first generator.
        imu_noise, gps_noise: Sensor noise (defaults: :class:`ImuNoise`, :class:`GpsNoise`).
        render: Render camera frames (needs a working ``MUJOCO_GL``); frames are emitted only to a sink.
        sink: Receiver of sensor messages, or None (sensors are still sampled, see :attr:`last_imu`).
        start_time_ns: Stamp of the first recorded instant after a reset (ns).
        start_xy_m, start_yaw_rad: Start pose of ``base_link`` (m, rad; yaw counter-clockwise from +x). The
            robot is spawned at the MJCF height above z = 0, so keep the start on level ground near 0 m.
        overlap_camera: Let the rasteriser draw each camera frame while the physics steps on: a frame is
            rendered at its stamp (the same pixels) but reaches the sink when the next frame falls due, or at
            :meth:`flush`, :meth:`reset` or :meth:`close`; so until then the sink lacks the latest frame (a
            bag records it after a few later IMU messages, with its own stamp). For recording whole trials.

    Raises:
        ConfigError: No terrain in ``world``, or a physics step that does not divide the sensor periods.
    """

    def __init__(
        self,
        world: WorldSpec,
        *,
        seed: int | Sequence[int] | np.random.SeedSequence = 0,
        heightfield: Heightfield | None = None,
        imu_noise: ImuNoise | None = None,
        gps_noise: GpsNoise | None = None,
        render: bool = False,
        sink: SensorSink | None = None,
        start_time_ns: int = 0,
        start_xy_m: tuple[float, float] = (0.0, 0.0),
        start_yaw_rad: float = 0.0,
        overlap_camera: bool = False,
    ) -> None:
        if world.terrain is None:
            raise ConfigError("WorldSpec.terrain is not set; pass a TerrainSpec (see stability_nav.terrain).")
        self.world = world
        self.robot = world.robot
        self.imu_noise = imu_noise or ImuNoise()
        self.gps_noise = gps_noise or GpsNoise()
        self.sink = sink
        self.start_time_ns = int(start_time_ns)
        rng_terrain, rng_imu, rng_gps = self._generators(seed)
        xr, yr = world.field_ranges()
        self.heightfield = heightfield or generate_heightfield(world.terrain, rng_terrain, x_range_m=xr, y_range_m=yr)
        self.model = build_model(world, self.heightfield)
        self.data = mujoco.MjData(self.model)
        self.dt = float(self.model.opt.timestep)
        self.steps_per_s = int(round(1.0 / self.dt))
        if abs(self.steps_per_s * self.dt - 1.0) > 1e-6:
            raise ConfigError(f"Physics step {self.dt} s must divide one second exactly (e.g. 1/600 s).")
        self.sensor_every: dict[str, int] = {k: _steps_per(r, self.dt) for k, r in SENSOR_RATES_HZ.items()}
        self.sensor_every["camera"] = _steps_per(world.camera.rate_hz, self.dt)
        #: Physics steps of a frame's exposure (0: sharp frames); the shutter opens that many steps before.
        self._exposure_steps = int(round(world.camera.exposure_s / self.dt))
        self._exposure_steps = min(self._exposure_steps, self.sensor_every["camera"])
        # what falls due at each physics step of one common period of all rates (None: worked out per step)
        period = math.lcm(*self.sensor_every.values())
        self._due: tuple[int, ...] | None = (
            tuple(self._due_flags(k) for k in range(period)) if period <= _DUE_TABLE_MAX else None
        )
        self.sensor_adr: dict[str, int] = {n: int(self.model.sensor(n).adr[0]) for n in IMU_SENSORS}
        g, a, q = (self.sensor_adr[n] for n in IMU_SENSORS)
        d, sd = self.data, self.data.sensordata  # views of MjData's arrays stay valid as long as the data
        #: (6,) views of gyro xyz then accel xyz in ``sensordata`` (one when they are adjacent, as built)
        self._imu_src = (sd[g : g + 6],) if a == g + 3 else (sd[g : g + 3], sd[a : a + 3])
        self._quat_xyzw_idx = np.array([q + 1, q + 2, q + 3, q], dtype=np.intp)
        base = int(self.model.body("base_link").id)
        self._held = _HeldImu(sd[q : q + 4], d.xmat[base].reshape(3, 3).T, d.qvel[0:3])
        self.camera_K = world.camera.K()
        self._camera_id = int(self.model.camera("front_color").id)
        self._renderer, self._scene_opt = (
            make_renderer(self.model, world.camera.width, world.camera.height) if render else (None, None)
        )
        self._imu = ImuModel(self.imu_noise, rng_imu)
        self._gps = GpsModel(self.gps_noise, rng_gps)
        self._overlap_camera = bool(overlap_camera)
        self._pending_frame: tuple[SensorSink, int, np.ndarray | None] | None = None  # (sink, stamp ns, blur px)
        self._start = (tuple(start_xy_m), float(start_yaw_rad))
        self._clear_state()
        self._place(*self._start)

    # ------------------------------------------------------------------ lifecycle

    @staticmethod
    def _generators(seed) -> list[np.random.Generator]:
        ss = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
        return [np.random.default_rng(s) for s in ss.spawn(3)]

    def _clear_state(self) -> None:
        self._v_base = 0.0  # applied forward speed of the last physics step (m/s)
        self._v_cmd = 0.0  # applied forward speed of the next physics step (m/s)
        self._target = (0.0, 0.0)
        self._k = 0
        self._acc = np.zeros(6)
        self._shutter_xmat = None  # camera orientation (3x3 flat) when the current frame's shutter opened
        self._last_imu: tuple[np.ndarray, np.ndarray] | None = None
        self._held.n = 0
        self.data.ctrl[:] = 0.0
        self._applied: tuple[float, float] | None = None  # (speed, yaw rate) the servo targets were set for

    def _place(self, xy_m: tuple[float, float], yaw_rad: float) -> None:
        d = self.data
        d.qpos[0:2] = xy_m
        if yaw_rad:
            d.qpos[3:7] = (np.cos(yaw_rad / 2), 0.0, 0.0, np.sin(yaw_rad / 2))
        mujoco.mj_forward(self.model, d)

    def reset(
        self,
        *,
        seed: int | Sequence[int] | np.random.SeedSequence | None = None,
        heightfield: Heightfield | None = None,
        start_xy_m: tuple[float, float] | None = None,
        start_yaw_rad: float | None = None,
        start_time_ns: int | None = None,
    ) -> None:
        """Back to the start without rebuilding the model: physics state, command, clock and IMU averaging.

        Args:
            seed: Re-draw the sensor noise (IMU bias and white noise, GNSS noise) from this seed, as the
                constructor would; None keeps the noise generators running on.
            heightfield: A new surface on the same grid (same shape and extent), uploaded in place.
            start_xy_m, start_yaw_rad, start_time_ns: A new start (None keeps the previous one).

        Raises:
            ConfigError: ``heightfield`` does not match the model's grid (build a new RobotSim instead).
        """
        self.flush()
        if heightfield is not None:
            self._set_heightfield(heightfield)
        if seed is not None:
            _, rng_imu, rng_gps = self._generators(seed)
            self._imu = ImuModel(self.imu_noise, rng_imu)
            self._gps = GpsModel(self.gps_noise, rng_gps)
        if start_time_ns is not None:
            self.start_time_ns = int(start_time_ns)
        xy, yaw = self._start
        self._start = (
            tuple(start_xy_m) if start_xy_m is not None else xy,
            yaw if start_yaw_rad is None else start_yaw_rad,
        )
        mujoco.mj_resetData(self.model, self.data)
        self._clear_state()
        self._place(*self._start)

    def _set_heightfield(self, hf: Heightfield) -> None:
        replace_heightfield(self.model, self.heightfield, hf)
        if self._renderer is not None:
            self._renderer.upload_hfield(0)
        self.heightfield = hf

    def flush(self) -> None:
        """Send what is held back to the sink: IMU samples for a batch sink (see :class:`SensorSink`) and a camera
        frame still being drawn (``overlap_camera``); nothing otherwise."""
        self._send_held_imu()
        self._flush_frame()

    def _flush_frame(self) -> None:
        if self._pending_frame is not None and self._renderer is not None:
            sink, t_ns, blur = self._pending_frame
            self._pending_frame = None
            self._send_frame(sink, t_ns, self._renderer.finish_raw(), blur)

    def close(self) -> None:
        """Send a frame still being drawn (see :meth:`flush`), then release the renderer (if any)."""
        try:
            self.flush()
        finally:
            self._close_renderer()

    def _close_renderer(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __enter__(self) -> RobotSim:
        return self

    def __exit__(self, exc_type, *exc) -> None:
        if exc_type is None:
            self.close()
        else:  # the trial failed: its last frame is not worth sending
            self._pending_frame = None
            self._close_renderer()

    # ------------------------------------------------------------------ command and stepping

    def command(self, v_mps: float, w_radps: float = 0.0) -> None:
        """Set the body-frame command: forward speed ``v_mps`` (m/s) and yaw rate ``w_radps`` (rad/s).

        The command holds until the next call. Each physics step the applied forward speed moves toward
        ``v_mps`` by at most ``robot.max_linear_accel_mps2 * dt`` (a motor driver's ramp); speed and yaw rate
        are clamped to the robot's limits when turned into wheel servo targets. Calling ``command`` again
        before stepping replaces the command (the ramp starts from the last stepped speed).
        """
        self._target = (float(v_mps), float(w_radps))
        self._apply()

    def _apply(self) -> None:
        v, w = self._target
        dv = self.robot.max_linear_accel_mps2 * self.dt
        self._v_cmd = self._v_base + _clip(v - self._v_base, -dv, dv)
        if (self._v_cmd, w) != self._applied:  # after the ramp the servo targets stay: skip rewriting them
            left, right = _wheel_speeds(self.robot, self._v_cmd, w)
            self.data.ctrl[:] = (left, right, left, right)
            self._applied = (self._v_cmd, w)

    @property
    def applied_speed_mps(self) -> float:
        """Forward speed (m/s) the next physics step applies: the command after the acceleration ramp."""
        return self._v_cmd

    @property
    def target(self) -> tuple[float, float]:
        """The current command ``(v_mps, w_radps)`` as given to :meth:`command`."""
        return self._target

    def _apply_steady(self) -> bool:
        """:meth:`_apply`, then whether the ramp has come to rest: the applied speed did not change (bit for bit),
        so every later ``_apply`` under the same command would compute the same values and write nothing."""
        self._apply()
        a, b = self._v_cmd, self._v_base
        return a == b and math.copysign(1.0, a) == math.copysign(1.0, b)

    def settle(self, duration_s: float) -> None:
        """Step physics for ``duration_s`` (s) under the current command without recording: the clock stays,
        no message is emitted and no IMU sample is averaged."""
        m, d = self.model, self.data
        n = int(round(duration_s / self.dt))
        while n > 0:
            n -= 1
            steady = self._apply_steady()
            mujoco.mj_step(m, d)
            self._v_base = self._v_cmd
            if steady and n > 0:  # the ramp is over: nothing between the physics steps changes any more
                mujoco.mj_step(m, d, nstep=n)
                n = 0

    @property
    def last_imu(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(gyro (3,) rad/s, accel (3,) m/s^2) of the latest IMU sample, None before the first after a reset
        (samples held back for a batch sink are sent first)."""
        self._send_held_imu()
        return self._last_imu

    def _holding(self) -> _HeldImu | None:
        """Where the next IMU samples are held back: for no sink, or one that takes batches and records nothing
        else; None: they go out one by one. Samples held for another sink go to it first."""
        sink, held = self.sink, self._held
        batching = sink is None or (
            getattr(type(sink), "imu_batch", None) is not None and _sink_streams(sink) == {"imu"}
        )
        if held.n and not (batching and held.sink is sink):
            self._send_held_imu()
        held.sink = sink
        return held if batching else None

    def step(self, n: int = 1) -> None:
        """Advance ``n`` physics steps under the current command, emitting the sensor messages that fall due
        (IMU samples for a batch sink or no sink are held back, see :class:`SensorSink`)."""
        m, d, mj_step, acc = self.model, self.data, mujoco.mj_step, self._acc
        src = self._imu_src[0] if len(self._imu_src) == 1 else None
        due, due_flags = self._due, self._due_flags
        period = len(due) if due is not None else 0
        held = self._holding()
        # what can do anything: holding samples back, odometry, GNSS and frames go nowhere (no sink, or one that
        # records the IMU only); the shutter matters to a renderer only
        mask = (_IMU | (_SHUTTER if self._renderer is not None else 0)) if held is not None else -1
        steady = False
        for _ in range(n):
            if not steady:  # the command ramp; after it the servo targets and applied speed stay as they are
                steady = self._apply_steady()
                mj_step(m, d)
                self._v_base = self._v_cmd
            else:
                mj_step(m, d)
            self._k = k = self._k + 1
            if src is not None:  # sum of the IMU substeps of the sample period
                acc += src
            else:
                acc[:3] += self._imu_src[0]
                acc[3:] += self._imu_src[1]
            flags = (due[k % period] if due is not None else due_flags(k)) & mask
            if not flags:  # most physics steps: no sensor due
                continue
            if held is not None and flags & _IMU:
                if held.add(k, acc):
                    self._send_held_imu()
                flags &= ~_IMU
            if flags:
                self._emit(flags)

    def advance(self, duration_s: float) -> int:
        """Advance ``round(duration_s / dt)`` physics steps (see :meth:`step`); returns that number."""
        n = int(round(duration_s / self.dt))
        self.step(n)
        return n

    def _send_held_imu(self) -> None:
        """Turn the held-back IMU sums into samples (the noise drawn in order) and send them to a batch sink."""
        held = self._held
        m = held.n
        if m == 0:
            return
        held.n = 0
        s = self._imu.sample_means(held.acc[:m] / self.sensor_every["imu"])  # (m, 6)
        self._last_imu = (s[m - 1, :3], s[m - 1, 3:])
        if held.sink is not None:
            t_ns = self.start_time_ns + held.k[:m] * 1_000_000_000 // self.steps_per_s
            quat_xyzw = held.quat[:m][:, [1, 2, 3, 0]]
            held.sink.imu_batch(t_ns, s[:, :3], s[:, 3:], quat_xyzw, held.lin_body[:m].copy())

    def _due_flags(self, k: int) -> int:
        """What falls due after physics step ``k``: the ``_IMU`` ... ``_SHUTTER`` bits (0: nothing)."""
        ev = self.sensor_every
        flags = 0
        for bit, name in ((_IMU, "imu"), (_ODOM, "odom"), (_GPS, "gps"), (_CAMERA, "camera")):
            if k % ev[name] == 0:
                flags |= bit
        return flags | (_SHUTTER if self._shutter_opens(k) else 0)

    def _emit(self, flags: int) -> None:
        """Sample the sensors due after physics step ``n_steps`` (``flags``: :meth:`_due_flags`) and send them to
        the sink."""
        sink = self.sink
        t_ns = self.t_ns if sink is not None else 0  # stamps only matter to a sink
        if flags & _IMU:
            acc = self._acc
            self._last_imu = gyro, accel = self._imu.sample_mean(acc / self.sensor_every["imu"])
            acc.fill(0.0)
            if sink is not None:
                sink.imu(t_ns, gyro, accel, self.data.sensordata[self._quat_xyzw_idx])
        if sink is not None and flags & (_ODOM | _GPS):  # nobody sees them without a sink
            wants = _sink_streams(sink)
            odom, gps = bool(flags & _ODOM) and "odom" in wants, bool(flags & _GPS) and "gps" in wants
            if odom or gps:
                pos, q, lin, ang = self.body_state()
                if odom:
                    sink.odom(t_ns, pos, _quat_xyzw(q), lin, ang)
                if gps:  # the GNSS noise has its own generator: skipping it changes no other draw
                    sink.gps(t_ns, *self._gps.fix(pos), self._gps.covariance())
        if flags & _CAMERA and self._renderer is not None and sink is not None and "image" in _sink_streams(sink):
            blur = self._exposure_blur_px()
            if self._overlap_camera:
                self._flush_frame()
                self._renderer.update_scene(self.data, camera=self._camera_id, scene_option=self._scene_opt)
                self._renderer.begin()
                self._pending_frame = (sink, t_ns, blur)
            else:
                self._send_frame(sink, t_ns, self.frame_rgb(), blur)
        if flags & _SHUTTER:  # after the frame: at the longest exposure it opens as the last one closes
            self._shutter_xmat = self.data.cam_xmat[self._camera_id].copy()

    def _shutter_opens(self, k: int) -> bool:
        """Whether a frame's exposure starts after physics step ``k`` (never for sharp frames)."""
        return self._exposure_steps > 0 and (k + self._exposure_steps) % self.sensor_every["camera"] == 0

    def _exposure_blur_px(self) -> np.ndarray | None:
        """(2,) px the image moved while the shutter was open; None for sharp frames or a frame whose shutter
        opened before the last reset (no blur work at all)."""
        if self._exposure_steps == 0 or self._shutter_xmat is None:
            return None
        blur = rotation_blur_px(self._shutter_xmat, self.data.cam_xmat[self._camera_id], self.camera_K)
        self._shutter_xmat = None
        return blur

    def _send_frame(
        self, sink: SensorSink, t_ns: int, frame: RawFrame | np.ndarray, blur_px: np.ndarray | None
    ) -> None:
        """Send a camera frame (a renderer's read-back, or an RGB image) to ``sink``, blurred by ``blur_px``."""
        cam = self.world.camera
        if getattr(type(sink), "image_rgb", None) is not None:  # it develops, blurs and encodes on its own thread
            prepare = functools.partial(_develop, blur_px=blur_px)
            sink.image_rgb(t_ns, frame, cam.jpeg_quality, self.camera_K, cam.width, cam.height, prepare)
        else:
            jpeg = encode_jpeg(_develop(frame, blur_px), cam.jpeg_quality)
            sink.image(t_ns, jpeg, self.camera_K, cam.width, cam.height)

    # ------------------------------------------------------------------ state

    @property
    def n_steps(self) -> int:
        """Recorded physics steps since the last reset."""
        return self._k

    @property
    def time_s(self) -> float:
        """Recorded time since the last reset (s)."""
        return self._k * self.dt

    @property
    def t_ns(self) -> int:
        """Stamp of the current state (ns)."""
        return self.start_time_ns + self._k * 1_000_000_000 // self.steps_per_s

    def body_state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(position (3,) m, quaternion wxyz (4,), body linear velocity (3,) m/s, body angular velocity
        (3,) rad/s)`` of ``base_link``; velocities in the body frame (x forward, y left, z up)."""
        d = self.data
        q = d.qpos[3:7].copy()
        R = np.empty(9)
        mujoco.mju_quat2Mat(R, q)
        return d.qpos[0:3].copy(), q, R.reshape(3, 3).T @ d.qvel[0:3], d.qvel[3:6].copy()

    @property
    def position_m(self) -> np.ndarray:
        """(3,) world position of ``base_link`` (m, ENU)."""
        return self.data.qpos[0:3].copy()

    @property
    def quat_wxyz(self) -> np.ndarray:
        """(4,) orientation of ``base_link`` (w, x, y, z)."""
        return self.data.qpos[3:7].copy()

    @property
    def yaw_rad(self) -> float:
        """Heading of ``base_link`` (rad, counter-clockwise from +x)."""
        w, x, y, z = self.data.qpos[3:7]
        return float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))

    @property
    def roll_pitch_rad(self) -> tuple[float, float]:
        """(roll, pitch) of ``base_link`` (rad; ZYX Euler angles, pitch positive nose down)."""
        w, x, y, z = self.data.qpos[3:7]
        roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
        pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
        return float(roll), float(pitch)

    @property
    def body_velocity(self) -> tuple[np.ndarray, np.ndarray]:
        """(linear (3,) m/s, angular (3,) rad/s) velocity of ``base_link`` in the body frame."""
        _, _, lin, ang = self.body_state()
        return lin, ang

    def frame_rgb(self) -> np.ndarray:
        """Render the front camera: (H, W, 3) uint8 RGB. Needs ``render=True``."""
        if self._renderer is None:
            raise ConfigError("RobotSim was built with render=False; pass render=True to render camera frames.")
        self.flush()
        self._renderer.update_scene(self.data, camera=self._camera_id, scene_option=self._scene_opt)
        return self._renderer.render()

    def frame_jpeg(self) -> bytes:
        """Render the front camera as JPEG bytes (quality ``world.camera.jpeg_quality``)."""
        return encode_jpeg(self.frame_rgb(), self.world.camera.jpeg_quality)


__all__ = ["IMU_SENSORS", "SENSOR_RATES_HZ", "SINK_STREAMS", "MemorySink", "RobotSim", "SensorSink", "wheel_targets"]
