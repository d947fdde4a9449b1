"""``stability_nav/RoughTerrainNav-v0``: drive to a goal across a terrain map, paying for predicted instability."""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces
from scipy.ndimage import map_coordinates

from stability_nav.envs.heightfield import check_heightfield_size
from stability_nav.envs.physics_metrics import StabilityMeter
from stability_nav.envs.sensed_obs import SensedObsConfig, SensedTerrain, check_terrain_obs, sensed_parts
from stability_nav.envs.sim import SENSOR_RATES_HZ, SINK_STREAMS, MemorySink, RobotSim
from stability_nav.envs.terrain_world import GOAL_BOARD, ContactSelector, TerrainWorld, realise_map
from stability_nav.envs.world import CameraSpec
from stability_nav.errors import ConfigError, RenderError
from stability_nav.grid import Grid
from stability_nav.limits import check_allocation, check_range, check_seed
from stability_nav.maps import TerrainMap, check_map_size, generate_terrain_map
from stability_nav.marker import MarkerSpec
from stability_nav.spec import WINDOW_SPEC

#: Observation layout: name -> size (the patch and window parts depend on the arguments).
OBS_HEAD: tuple[tuple[str, int], ...] = (
    ("goal_bearing_cos_sin", 2),
    ("goal_distance_m", 1),
    ("body_velocity", 3),
    ("roll_pitch_rad", 2),
    ("imu_mean", 6),
    ("imu_std", 6),
    ("last_action", 2),
)
HEAD_SIZE = sum(n for _, n in OBS_HEAD)

#: Observation bounds: distance (m), speeds (m/s, rad/s), IMU values (rad/s, m/s^2), patch heights (m).
OBS_DISTANCE_MAX_M = 1000.0
OBS_SPEED_MAX = 20.0
OBS_IMU_MAX = 200.0
OBS_HEIGHT_MAX_M = 10.0

#: MuJoCo warnings that mean the physics diverged (MuJoCo resets the state when it sees them).
PHYSICS_WARNINGS: tuple[tuple[str, int], ...] = (
    ("bad qacc (NaN/inf acceleration)", int(mujoco.mjtWarning.mjWARN_BADQACC)),
    ("bad qpos", int(mujoco.mjtWarning.mjWARN_BADQPOS)),
    ("bad qvel", int(mujoco.mjtWarning.mjWARN_BADQVEL)),
)
_WARNING_IDS = np.array([i for _, i in PHYSICS_WARNINGS], dtype=np.intp)

#: Keys of the physics stability metrics in ``info`` (from :class:`~stability_nav.envs.physics_metrics.StabilityMeter`).
METRIC_KEYS: tuple[str, ...] = ("ssm_m", "fasm_rad", "fasm_nm", "zmp_margin_m", "ltr", "n_support")


class WindowSink:
    """Keeps the last ``length`` IMU samples with the body velocity as an 8-channel ring (WINDOW_SPEC order).

    The velocity channels ``vx``, ``vy`` are the simulated body-frame velocity of ``base_link`` at each IMU
    sample (the field data's GNSS-derived velocity without its noise). Other messages go to ``inner``
    (a :class:`MemorySink` in camera mode) or nowhere.
    """

    def __init__(self, length: int, inner: MemorySink | None = None) -> None:
        self.length = int(length)
        self.inner = inner
        self._buf = np.zeros((self.length, 8), np.float32)
        self.count = 0
        self.data: mujoco.MjData | None = None
        self.body_id = 1  # base_link; set by the env from the model (attach)
        self._RT: np.ndarray | None = None  # (3, 3) transposed view of the body's rotation in ``data.xmat``
        self._qvel: np.ndarray | None = None  # (3,) view of the free joint's linear velocity in ``data.qvel``

    def attach(self, data: mujoco.MjData, body_id: int) -> None:
        """Read the body velocity of body ``body_id`` (a free body, e.g. ``base_link``) from ``data``."""
        self.data, self.body_id = data, int(body_id)
        self._RT = data.xmat[self.body_id].reshape(3, 3).T
        self._qvel = data.qvel[0:3]

    @property
    def streams(self) -> frozenset[str]:
        """What the simulator needs to sample for this sink: the IMU only, unless an inner sink records all."""
        return SINK_STREAMS if self.inner is not None else frozenset({"imu"})

    def clear(self) -> None:
        self._buf[:] = 0.0
        self.count = 0

    def imu(self, t_ns, gyro, accel, quat_xyzw) -> None:
        v = self._RT @ self._qvel  # world -> body frame
        i = self.count % self.length
        buf = self._buf
        buf[i, 0:3], buf[i, 3:6], buf[i, 6:8] = gyro, accel, v[0:2]
        self.count += 1
        if self.inner is not None:
            self.inner.imu(t_ns, gyro, accel, quat_xyzw)

    def imu_batch(self, t_ns, gyro, accel, quat_xyzw, lin_body) -> None:
        """``m`` samples at once (see :class:`~stability_nav.envs.sim.SensorSink`): the rows :meth:`imu` would
        write, the velocity channels from ``lin_body`` (m, 3)."""
        m = len(gyro)
        if self.inner is not None:
            for i in range(m):
                self.inner.imu(int(t_ns[i]), gyro[i], accel[i], quat_xyzw[i])
        buf, n = self._buf, self.length
        first = max(0, m - n)  # older samples would be overwritten within this batch
        j = (self.count + first) % n
        split = min(m, first + n - j)  # samples [first, split) fill the rows from j on, the rest those from 0 on
        for a, b, r in ((first, split, j), (split, m, 0)):
            if b > a:
                rows = buf[r : r + b - a]
                rows[:, 0:3], rows[:, 3:6], rows[:, 6:8] = gyro[a:b], accel[a:b], lin_body[a:b, 0:2]
        self.count += m

    def gps(self, *args) -> None:
        if self.inner is not None:
            self.inner.gps(*args)

    def odom(self, *args) -> None:
        if self.inner is not None:
            self.inner.odom(*args)

    def image(self, *args) -> None:
        if self.inner is not None:
            self.inner.image(*args)

    def last(self, n: int) -> np.ndarray:
        """(min(n, count), 8) latest samples, oldest first."""
        n = min(n, self.count, self.length)
        idx = np.arange(self.count - n, self.count) % self.length
        return self._buf[idx]

    def window(self) -> np.ndarray | None:
        """(8, length) float32 window of the latest samples, or None before ``length`` samples."""
        if self.count < self.length:
            return None
        return np.ascontiguousarray(self.last(self.length).T)


@dataclass(frozen=True)
class EpisodeRecording:
    """What camera mode recorded in one episode, for labelling with the real C3.

    Attributes:
        sink: Frames (JPEG), odometry, IMU and GNSS of the episode.
        marker: The board and ``marker_position_m`` its centre in the world frame (m).
        window_end_ns: (N,) stamps (ns) of the ends of the windows scored as ``info["cost"]`` (one per step
            with a full window); each window spans ``WINDOW_SPEC.duration_s`` before its end.
        predicted: (N,) the predicted instability of those windows (NaN where no estimator ran).
        camera_mount: The label camera's mounting on ``base_link`` as recordings keep it
            (:meth:`~stability_nav.robot.RobotParams.camera_mount_record`), which the steering-compensated C3 needs.
    """

    sink: MemorySink
    marker: MarkerSpec
    marker_position_m: tuple[float, float, float]
    window_end_ns: np.ndarray
    predicted: np.ndarray
    camera_mount: dict | None = None


#: Bytes per patch point of the observation: its bounds, the per-step point, height and class arrays.
PATCH_BYTES_PER_POINT = 64


def check_patch_cells(patch_cells: object) -> int:
    """``patch_cells`` as an int >= 1, refused first if the P x P patch of every observation would not fit.

    Raises:
        ConfigError: not a whole number >= 1, or ``PATCH_BYTES_PER_POINT * P**2`` above the memory budget.
    """
    p = int(check_range("patch_cells", patch_cells, 1, math.inf, integer=True))
    check_allocation(
        f"An observation patch of patch_cells={p} ({p} x {p} points)",
        PATCH_BYTES_PER_POINT * p * p,
        "use a smaller patch_cells (8 by default)",
    )
    return p


def check_arena(map_size_m: float, map_resolution_m: float, surface_cell_m: float) -> None:
    """Refuse a generated arena whose map or surface would not fit in the memory budget, before either is drawn.

    Raises:
        ConfigError: the terrain map or its heightfield is estimated above the memory budget.
    """
    size = check_range("map_size_m", map_size_m, 10.0, math.inf, "m")
    res = check_range("map_resolution_m", map_resolution_m, 0.0, math.inf, "m")
    cell = check_range("surface_cell_m", surface_cell_m, 0.0, math.inf, "m")
    if res > 0:
        check_map_size(size, res)
    if cell > 0:
        check_heightfield_size((0.0, size), (0.0, size), cell, "use a smaller map_size_m (--map-size), e.g. 30 m")


#: Bounds (low, high) of the parts of :data:`OBS_HEAD`, in its order.
OBS_HEAD_BOUNDS: tuple[tuple[float, float], ...] = (
    (-1.0, 1.0),
    (0.0, OBS_DISTANCE_MAX_M),
    (-OBS_SPEED_MAX, OBS_SPEED_MAX),
    (-math.pi, math.pi),
    (-OBS_IMU_MAX, OBS_IMU_MAX),
    (0.0, OBS_IMU_MAX),
    (-1.0, 1.0),
)


def observation_parts(
    patch_cells: int = 8,
    include_imu_window: bool = False,
    terrain_obs: str = "oracle",
    near2far: bool = False,
    n_classes: int | None = None,
) -> tuple[tuple[str, float, float, int], ...]:
    """``(name, low, high, size)`` of every part of the observation for these arguments, in order.

    ``n_classes`` sets the class ids' upper bound (``terrain_obs="oracle"``); None leaves it NaN (a bound that
    depends on the map), e.g. to compare layouts without building a map.

    Raises:
        ConfigError: an unknown ``terrain_obs``, or ``near2far`` without ``terrain_obs="sensed"``.
    """
    p2 = int(patch_cells) ** 2
    head = tuple((name, lo, hi, n) for (name, n), (lo, hi) in zip(OBS_HEAD, OBS_HEAD_BOUNDS, strict=True))
    if check_terrain_obs(terrain_obs) == "sensed":
        terrain = sensed_parts(patch_cells, near2far, OBS_HEIGHT_MAX_M)
    elif near2far:
        raise ConfigError("near2far needs terrain_obs='sensed' (it predicts from the sensed elevation).")
    else:
        top = math.nan if n_classes is None else float(n_classes - 1)
        terrain = (("patch_heights_m", -OBS_HEIGHT_MAX_M, OBS_HEIGHT_MAX_M, p2), ("patch_classes", -1.0, top, p2))
    window = (("imu_window", -OBS_IMU_MAX, OBS_IMU_MAX, 8 * WINDOW_SPEC.length),) if include_imu_window else ()
    return head + terrain + window


def observation_size(
    patch_cells: int = 8, include_imu_window: bool = False, terrain_obs: str = "oracle", near2far: bool = False
) -> int:
    """Length of the observation vector for these arguments: ``22 + 2 P^2 [+ P^2] [+ 1600]`` (the env's
    docstring)."""
    return sum(n for *_, n in observation_parts(patch_cells, include_imu_window, terrain_obs, near2far))


def _seeds(map_seed) -> tuple[int, ...]:
    if isinstance(map_seed, str | bytes) or not isinstance(map_seed, Iterable):
        return (check_seed("map_seed", map_seed),)
    seeds = tuple(check_seed("map_seed", s) for s in map_seed)
    if not seeds:
        raise ConfigError("map_seed is an empty sequence; pass a seed or a non-empty sequence of seeds.")
    return seeds


def _finite(name: str, value: float, lo: float | None = None) -> float:
    v = float(value)
    if not math.isfinite(v) or (lo is not None and v < lo):
        bound = "" if lo is None else f" and >= {lo}"
        raise ConfigError(f"{name} must be finite{bound}, got {value!r}.")
    return v


class RoughTerrainNavEnv(gym.Env):
    r"""Drive a Scout 2.0-like skid-steer robot to a goal across a terrain map; the cost is its predicted instability.

    ## Description
    The arena is a :class:`~stability_nav.maps.TerrainMap` (default: a generated 30 m x 30 m map whose straight
    start-goal line crosses ``dirt_rocks`` with a ``dirt`` rim while a ``grass``/``pavement`` detour goes
    around) realised in MuJoCo by :func:`~stability_nav.envs.terrain_world.realise_map`: one blended surface,
    friction and contact softness per patch class. Robot, 600 Hz physics, the 200 Hz IMU and the terrain
    classes are those of the field trials (:class:`~stability_nav.envs.sim.RobotSim`). The cost is the stability
    estimator's predicted instability of the latest 1 s IMU + velocity window.

    ## Action Space
    ``Box(-1, 1, (2,), float32)``. Real actions outside [-1, 1] are clipped into it; complex, non-numeric or
    NaN/inf actions and a wrong shape raise :class:`~stability_nav.errors.ConfigError` (a ``ValueError``), never
    clipped or cast.

    | Num | Action                                   | Min | Max | Unit (after scaling)                  |
    |-----|------------------------------------------|-----|-----|---------------------------------------|
    | 0   | forward speed command / ``max_linear``   | -1  | 1   | m/s (``robot.max_linear_speed_mps``)  |
    | 1   | yaw rate command / ``max_angular``       | -1  | 1   | rad/s (``robot.max_angular_speed_radps``) |

    The command holds for one control period (``1 / control_hz`` s); the forward speed reaches it through the
    robot's acceleration ramp (``robot.max_linear_accel_mps2``), exactly as in the field trials.

    ## Observation Space
    ``Box(low, high, (22 + 2 P^2 [+ P^2] [+ 1600],), float32)`` with ``P = patch_cells``; body frame x forward,
    y left. The bounds are wide physical limits (distance 0..1000 m, speeds +-20, IMU values +-200, heights +-10 m,
    classes -1..K-1, masks 0..1, predictions -1..1); the observation is clipped into them (NaN -> 0), which only a
    diverged state reaches. ``terrain_obs`` chooses the terrain part (22 onwards): ``"oracle"`` (the default, which
    the shipped policy was trained on) reads the map's truth, which no robot has; ``"sensed"`` what the range
    sensor has seen (:mod:`stability_nav.envs.sensed_obs`). The last column says where a real robot gets each input.

    | Index               | Observation                                          | Unit         | Real robot       |
    |---------------------|------------------------------------------------------|--------------|------------------|
    | 0, 1                | cos, sin of the goal bearing in the body frame       | -            | yes: goal, GNSS, |
    |                     |                                                      |              | odometry         |
    | 2                   | distance to the goal (horizontal)                    | m            | yes: the same    |
    | 3, 4                | body velocity vx, vy of ``base_link`` (noise-free    | m/s          | yes: odometry    |
    |                     | here)                                                |              |                  |
    | 5                   | yaw rate wz                                          | rad/s        | yes: IMU         |
    | 6, 7                | roll, pitch (ZYX Euler, pitch positive nose down)    | rad          | yes: IMU         |
    | 8-10, 11-13         | mean gyro xyz, mean accel xyz (gravity included) of  | rad/s, m/s^2 | yes: IMU         |
    |                     | the IMU samples of the last control period (20 at 10 |              |                  |
    |                     | Hz)                                                  |              |                  |
    | 14-16, 17-19        | their standard deviations                            | rad/s, m/s^2 | yes: IMU         |
    | 20, 21              | the previous action (clipped)                        | -            | yes              |
    | ``"oracle"``:       |                                                      |              |                  |
    | 22 .. 22+P^2-1      | patch heights: true surface height at P x P points   | m            | **no**: the true |
    |                     | ahead minus the true height under the robot; row-    |              | heightfield      |
    |                     | major, rows forward ``(i + 0.5) * patch_cell_m``,    |              |                  |
    |                     | columns left to right                                |              |                  |
    | 22+P^2 .. 22+2P^2-1 | terrain class index of the same points (-1 outside   | index        | **no**: the      |
    |                     | the map)                                             |              | map's class ids  |
    | ``"sensed"``:       |                                                      |              |                  |
    | 22 .. 22+P^2-1      | sensed heights at the same points: mean range-sensor | m            | yes: range       |
    |                     | hit z of the episode so far in the sensed map cell   |              | sensor, odometry |
    |                     | nearest each, minus the odometry ground height under |              |                  |
    |                     | the robot; 0 where unknown                           |              |                  |
    | 22+P^2 .. 22+2P^2-1 | known mask: 1 where sensed, 0 where unknown          | -            | yes: the same    |
    | 22+2P^2 .. 21+3P^2  | with ``near2far``: its predicted instability (0..1)  | -            | yes: from the    |
    |                     | of driving over each point at the current speed; -1  |              | sensed heights   |
    |                     | where none                                           |              |                  |
    | (+1600)             | with ``include_imu_window``: the raw 8 x 200 window, | SI           | yes: IMU,        |
    |                     | channels first (WINDOW_SPEC order), zeros before the |              | odometry         |
    |                     | first full window                                    |              |                  |

    ## Rewards
    ``reward = reward_progress + reward_time + reward_goal + reward_cost + reward_out_of_arena + reward_rollover``:

    - ``reward_progress = progress_weight * (d_{t-1} - d_t)``, d the goal distance (m);
    - ``reward_time = -time_weight / control_hz`` (time_weight per second);
    - ``reward_goal = goal_bonus`` on the step that reaches the goal, else 0;
    - ``reward_cost = -cost_weight * cost``, ``cost = info["cost"]`` in [0, 1];
    - ``reward_out_of_arena = -out_of_arena_penalty`` when the robot leaves the arena, else 0;
    - ``reward_rollover = -rollover_penalty`` on rollover, else 0.

    ``info["cost"]`` is the estimator's prediction for the latest 8 x 200 window (the 200 newest IMU samples,
    velocity channels from the simulated body velocity); it is 0.0 with ``info["cost_valid"] = False`` before
    the first full window (1 s after reset) or without an estimator (``estimator=None``: wrap the env in
    :class:`~stability_nav.envs.wrappers.StabilityCost` for a batched cost).

    ## Info
    Every ``reward_*`` term, ``cost``, ``cost_valid``, ``x_position``, ``y_position`` (m), ``distance_to_goal``
    (m), ``time_s`` (s since reset), ``yaw_rate_radps`` (body yaw rate at the end of the step, rad/s),
    ``is_success``, the physics stability metrics ``ssm_m``, ``fasm_rad``,
    ``fasm_nm``, ``zmp_margin_m``, ``ltr``, ``n_support`` (:mod:`stability_nav.envs.physics_metrics`, from the tyre
    contacts at the end of the step), ``terrain_class`` (index under ``base_link``) and ``terrain_name``, and
    ``physics_error`` ("" unless the physics diverged). With ``window_in_info`` also ``imu_window`` ((8, 200)
    float32, zeros before the first full window) and ``imu_window_full``.

    ## Starting State
    ``base_link`` at the map's start facing the goal, yaw perturbed by ``U(-reset_noise_scale,
    reset_noise_scale)`` rad, on the level start pad; 0.5 s of unrecorded settling. With a sequence of map seeds
    each reset picks one map (uniformly, from ``np_random``). IMU and GNSS noise are re-drawn from ``np_random``.

    ## Episode End
    Terminates on reaching the goal (``distance_to_goal <= goal_radius_m``), on rollover (``|roll|`` or
    ``|pitch|`` above ``rollover_limit_rad``) and on leaving the arena (``base_link`` within 0.5 m of the map
    edge). Truncates at ``max_episode_seconds`` (the env counts it itself, so it follows ``control_hz``; the
    registration sets no ``max_episode_steps``) and when the physics diverges (NaN state or a MuJoCo bad
    qpos/qvel/qacc warning; ``info["physics_error"]`` says which), never raising mid-episode.

    ## Arguments
    | Argument               | Default                    | Meaning                                               |
    |------------------------|----------------------------|-------------------------------------------------------|
    | ``terrain_map``        | None                       | a TerrainMap or its npz path; None = generated        |
    | ``map_seed``           | 0                          | seed, or sequence of seeds (one per reset) of the map;|
    |                        |                            | integers in [0, 2**32 - 1]                            |
    | ``map_size_m``         | 30.0                       | side of a generated map (m, >= 10; map and surface    |
    |                        |                            | are estimated against the memory budget first)        |
    | ``map_resolution_m``   | 0.1                        | class cell size of a generated map (m)                |
    | ``rough_classes``      | ("dirt_rocks", "dirt")     | (core, rim) of the rough band (names/files/specs)     |
    | ``smooth_classes``     | ("grass", "pavement")      | (background, detour) classes                          |
    | ``surface_cell_m``     | 0.05                       | heightfield sample spacing (m)                        |
    | ``blend_m``            | 0.3                        | border smoothing of the surface (m)                   |
    | ``control_hz``         | 10.0                       | control rate (Hz); must divide 600 Hz physics         |
    | ``cost_weight``        | 1.0                        | weight of the cost in the reward (finite, >= 0)       |
    | ``estimator``          | "default"                  | "default", checkpoint path, StabilityEstimator, None  |
    | ``max_episode_seconds``| 60.0                       | time limit (s)                                        |
    | ``goal_radius_m``      | 1.0                        | goal reached within this distance (m)                 |
    | ``progress_weight``    | 1.0                        | reward per metre of progress (1/m)                    |
    | ``time_weight``        | 0.1                        | penalty per second (1/s)                              |
    | ``goal_bonus``         | 10.0                       | reward on reaching the goal                           |
    | ``out_of_arena_penalty``| 10.0                      | penalty for leaving the arena                         |
    | ``rollover_penalty``   | 10.0                       | penalty for rolling over                              |
    | ``rollover_limit_rad`` | 0.785 (45 deg)             | roll/pitch limit of rollover (rad)                    |
    | ``patch_cells``        | 8                          | P: the local patch is P x P points (whole number >= 1,|
    |                        |                            | estimated against the memory budget)                  |
    | ``patch_cell_m``       | 0.5                        | spacing of the patch points (m)                       |
    | ``terrain_obs``        | "oracle"                   | terrain part: "oracle" (true heights, class ids) or   |
    |                        |                            | "sensed" (range-sensor elevation and known mask)      |
    | ``sensed_obs``         | None                       | SensedObsConfig (or a dict of its fields): sensor,    |
    |                        |                            | map cell size, sampling; None = the defaults          |
    | ``near2far``           | None                       | near-to-far model or checkpoint path: add its         |
    |                        |                            | predictions to the sensed part                        |
    | ``include_imu_window`` | False                      | append the raw 8 x 200 window to the observation      |
    | ``window_in_info``     | False                      | put the window in ``info["imu_window"]``              |
    | ``reset_noise_scale``  | 0.1                        | start-yaw noise half-range (rad)                      |
    | ``contact_hz``         | 100.0                      | rate of the per-tyre terrain-class contact update (Hz)|
    | ``camera``             | False                      | render the 60 Hz label camera, marker behind the goal |
    | ``render_mode``        | None                       | "rgb_array" (chase view) or "human" (needs a display) |
    | ``width``, ``height``  | 480, 360                   | chase-view image size (px)                            |

    ## Version History
    - v0: first version; ``terrain_obs="sensed"`` added later (the default observation is unchanged).
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 10}

    def __init__(
        self,
        terrain_map: TerrainMap | str | os.PathLike | None = None,
        map_seed: int | Sequence[int] = 0,
        map_size_m: float = 30.0,
        map_resolution_m: float = 0.1,
        rough_classes: tuple = ("dirt_rocks", "dirt"),
        smooth_classes: tuple = ("grass", "pavement"),
        surface_cell_m: float = 0.05,
        blend_m: float = 0.3,
        control_hz: float = 10.0,
        cost_weight: float = 1.0,
        estimator="default",
        max_episode_seconds: float = 60.0,
        goal_radius_m: float = 1.0,
        progress_weight: float = 1.0,
        time_weight: float = 0.1,
        goal_bonus: float = 10.0,
        out_of_arena_penalty: float = 10.0,
        rollover_penalty: float = 10.0,
        rollover_limit_rad: float = math.radians(45.0),
        patch_cells: int = 8,
        patch_cell_m: float = 0.5,
        terrain_obs: str = "oracle",
        sensed_obs: SensedObsConfig | dict | None = None,
        near2far=None,
        include_imu_window: bool = False,
        window_in_info: bool = False,
        reset_noise_scale: float = 0.1,
        contact_hz: float = 100.0,
        camera: bool = False,
        render_mode: str | None = None,
        width: int = 480,
        height: int = 360,
    ) -> None:
        self._cost_weight = _finite("cost_weight", cost_weight, 0.0)
        for name, value in (
            ("max_episode_seconds", max_episode_seconds),
            ("goal_radius_m", goal_radius_m),
            ("patch_cell_m", patch_cell_m),
            ("rollover_limit_rad", rollover_limit_rad),
        ):
            if _finite(name, value) <= 0:
                raise ConfigError(f"{name} must be > 0, got {value!r}.")
        self._weights = {
            n: _finite(n, v)
            for n, v in (
                ("progress_weight", progress_weight),
                ("time_weight", time_weight),
                ("goal_bonus", goal_bonus),
                ("out_of_arena_penalty", out_of_arena_penalty),
                ("rollover_penalty", rollover_penalty),
                ("reset_noise_scale", reset_noise_scale),
            )
        }
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ConfigError(f"render_mode {render_mode!r} is not one of {self.metadata['render_modes']} or None.")
        if render_mode == "human" and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            raise RenderError("render_mode='human' needs a display (DISPLAY is unset); use render_mode='rgb_array'.")
        patch_cells = check_patch_cells(patch_cells)
        self._terrain_obs = check_terrain_obs(terrain_obs)
        observation_parts(patch_cells, terrain_obs=self._terrain_obs, near2far=near2far is not None)  # checks both
        sensed_cfg = SensedObsConfig.of(sensed_obs)
        if terrain_map is None:
            check_arena(map_size_m, map_resolution_m, surface_cell_m)
        self._max_s, self._goal_r = float(max_episode_seconds), float(goal_radius_m)
        self._roll_limit = float(rollover_limit_rad)
        self._patch, self._patch_m = int(patch_cells), float(patch_cell_m)
        self._include_window, self._window_in_info = bool(include_imu_window), bool(window_in_info)
        self._camera = bool(camera)
        self.render_mode, self._size = render_mode, (int(width), int(height))
        from stability_nav.estimator.runtime import resolve_estimator

        self._estimator = resolve_estimator(estimator, num_threads=1)
        self._worlds = self._make_worlds(
            terrain_map,
            map_seed,
            map_size_m,
            map_resolution_m,
            rough_classes,
            smooth_classes,
            surface_cell_m,
            blend_m,
        )
        tw = self._worlds[self._seeds[0]]
        self._tw = tw
        self._sink = WindowSink(WINDOW_SPEC.length, MemorySink() if self._camera else None)
        self.sim = RobotSim(
            tw.world,
            heightfield=tw.heightfield,
            render=self._camera,
            sink=self._sink,
            start_xy_m=tw.start_xy_m,
            start_yaw_rad=tw.start_yaw_rad,
        )
        self._sink.attach(self.sim.data, self.sim.model.body("base_link").id)
        self._physics_hz = self.sim.steps_per_s
        self._steps_per_action = self._divisor("control_hz", control_hz)
        self._steps_per_contact = self._divisor("contact_hz", contact_hz)
        if self._steps_per_action % self._steps_per_contact:
            self._steps_per_contact = math.gcd(self._steps_per_action, self._steps_per_contact)
        self.control_hz = self._physics_hz / self._steps_per_action
        self.metadata = {**self.metadata, "render_fps": int(round(self.control_hz))}
        self.dt = 1.0 / self.control_hz
        self._imu_per_action = int(round(SENSOR_RATES_HZ["imu"] / self.control_hz))
        self.contacts = ContactSelector(self.sim.model, tw.terrain_map)
        self.meter = StabilityMeter(self.sim.model, tw.world.robot)
        self._sensed = (
            SensedTerrain(self.sim.model, sensed_cfg, self._patch, tw.world.robot, near2far)
            if self._terrain_obs == "sensed"
            else None
        )
        self._base_id = self.sim.model.body("base_link").id
        self._viewer = self._renderer = None
        self._warnings = np.zeros(len(PHYSICS_WARNINGS), dtype=np.int64)
        self._warning_counts = self.sim.data.warning.number  # (mjNWARNING,) view, read after each physics chunk
        self._warning_raw = self._warning_counts.tobytes()
        self._patch_offsets = self._patch_grid()
        self._heights_out = np.empty(self._patch**2 + 1, np.float32)  # map_coordinates' output (the surface's dtype)
        self._parts = observation_parts(
            self._patch, self._include_window, self._terrain_obs, near2far is not None, len(tw.terrain_map.terrains)
        )
        low, high = self._bounds()
        n = low.size
        self.observation_space = spaces.Box(low, high, (n,), np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.observation_structure = self._structure()
        self._last_action = np.zeros(2, np.float32)
        self._episode = None

    # ------------------------------------------------------------------ construction helpers

    def _divisor(self, name: str, rate_hz: float) -> int:
        rate = _finite(name, rate_hz)
        n = self._physics_hz / rate if rate > 0 else 0.0
        if rate <= 0 or abs(n - round(n)) > 1e-6 or round(n) < 1:
            raise ConfigError(
                f"{name} must divide the {self._physics_hz} Hz physics rate (e.g. 10, 20), got {rate_hz!r}."
            )
        return int(round(n))

    def _make_worlds(self, terrain_map, map_seed, size_m, res_m, rough, smooth, cell_m, blend_m):
        board = GOAL_BOARD if self._camera else None
        cam = CameraSpec(width=640, height=480)
        if terrain_map is not None:
            tmap = terrain_map if isinstance(terrain_map, TerrainMap) else TerrainMap.load(terrain_map)
            seed = tmap.seed if tmap.seed is not None else 0
            self._seeds = (seed,)
            return {seed: realise_map(tmap, seed=seed, cell_m=cell_m, blend_m=blend_m, board=board, camera=cam)}
        self._seeds = _seeds(map_seed)
        worlds: dict[int, TerrainWorld] = {}
        for s in dict.fromkeys(self._seeds):
            tmap = generate_terrain_map(s, size_m, res_m, rough=tuple(rough), smooth=tuple(smooth))
            worlds[s] = realise_map(tmap, seed=s, cell_m=cell_m, blend_m=blend_m, board=board, camera=cam)
        return worlds

    def _bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Observation bounds (the observation is clipped into them; physical values stay well inside)."""
        low = np.concatenate([np.full(k, lo, np.float32) for _, lo, _, k in self._parts])
        high = np.concatenate([np.full(k, hi, np.float32) for _, _, hi, k in self._parts])
        return low, high

    def _structure(self) -> dict[str, int]:
        return {name: k for name, *_, k in self._parts}

    # ------------------------------------------------------------------ public helpers

    @property
    def terrain_map(self) -> TerrainMap:
        """The map of the current episode."""
        return self._tw.terrain_map

    @property
    def terrain_obs(self) -> str:
        """What the observation holds of the terrain ahead: ``"oracle"`` (true heights, class ids) or ``"sensed"``."""
        return self._terrain_obs

    @property
    def estimator(self):
        return self._estimator

    def sensed_elevation(self) -> Grid | None:
        """With ``terrain_obs="sensed"``: a copy of the episode's elevation map so far (what the range sensor has
        seen since the reset, odometry frame, layers ``elevation`` (m, NaN unseen) and ``elevation_count``); None
        with the oracle observation or before the first reset."""
        mapper = None if self._sensed is None else self._sensed.mapper
        return None if mapper is None else mapper.grid()

    def imu_window(self) -> np.ndarray | None:
        """(8, 200) float32 latest window (WINDOW_SPEC order and units), or None before the first full one."""
        return self._sink.window()

    def episode_recording(self) -> EpisodeRecording | None:
        """With ``camera=True``: the frames, odometry and scored windows of the current episode."""
        return self._episode_recording() if self._camera else None

    # ------------------------------------------------------------------ Gymnasium API

    @property
    def cost_weight(self) -> float:
        """Weight of the predicted instability in the reward (``reward_cost = -cost_weight * cost``)."""
        return self._cost_weight

    def set_cost_weight(self, cost_weight: float) -> None:
        """Change the cost weight from the next step on (e.g. a warm-up schedule during training).

        Raises:
            ConfigError: The weight is not finite or is negative.
        """
        self._cost_weight = _finite("cost_weight", cost_weight, 0.0)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        rng = self.np_random
        map_seed = self._seeds[int(rng.integers(len(self._seeds)))] if len(self._seeds) > 1 else self._seeds[0]
        yaw_noise = rng.uniform(-1.0, 1.0) * self._weights["reset_noise_scale"]
        noise_seed = int(rng.integers(2**63 - 1))
        self._switch_world(self._worlds[map_seed])
        tw = self._tw
        self.sim.reset(seed=noise_seed, start_xy_m=tw.start_xy_m, start_yaw_rad=tw.start_yaw_rad + yaw_noise)
        self.contacts.set_map(tw.terrain_map)
        self.contacts.update(self.sim.data)
        self.sim.settle(0.5)
        if self._sensed is not None:
            self._sensed.reset(tw.terrain_map, noise_seed)
        self._sink.clear()
        if self._sink.inner is not None:
            self._sink.inner = MemorySink()
        self._windows_t, self._windows_pred = [], []
        self._warnings[:] = self._warning_counts[_WARNING_IDS]
        self._warning_raw = self._warning_counts.tobytes()
        self._last_action = np.zeros(2, np.float32)
        self._distance = self._goal_distance()
        self._last_obs, here = self._obs(self.sim.roll_pitch_rad)
        info = self._info(self._zero_terms(), 0.0, False, "", here)
        return self._last_obs, info

    def step(self, action):
        a = self._check_action(action)
        robot = self.sim.robot
        self.sim.command(float(a[0]) * robot.max_linear_speed_mps, float(a[1]) * robot.max_angular_speed_radps)
        self._last_action = a
        error = self._advance()
        if error:
            terms = self._zero_terms()
            info = self._info(terms, 0.0, False, error)
            return self._last_obs, 0.0, False, True, info
        cost, valid = self._cost()
        d_prev, self._distance = self._distance, self._goal_distance()
        reached = self._distance <= self._goal_r
        roll_pitch = self.sim.roll_pitch_rad
        rolled = max(abs(x) for x in roll_pitch) > self._roll_limit
        out = self._out_of_arena()
        terms = self._reward_terms(d_prev, cost, reached, rolled, out)
        reward = float(sum(terms.values()))
        terminated = bool(reached or rolled or out)
        truncated = bool(not terminated and self.sim.time_s >= self._max_s - 1e-9)
        self._last_obs, here = self._obs(roll_pitch)
        info = self._info(terms, cost, valid, "", here)
        if self.render_mode == "human":
            self.render()
        return self._last_obs, reward, terminated, truncated, info

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array' to gym.make.")
            return None
        if self.render_mode == "human":
            return self._render_human()
        return self._render_rgb()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        if self._viewer is not None:
            self._viewer.close()
            self._viewer = None
        self.sim.close()

    # ------------------------------------------------------------------ stepping

    def _check_action(self, action) -> np.ndarray:
        raw = np.asarray(action)
        if raw.dtype.kind not in "biuf":
            what = "complex" if raw.dtype.kind == "c" else f"not numbers ({raw.dtype})"
            raise ConfigError(f"Action {action!r} is {what}; pass two real numbers in [-1, 1].")
        a = raw.astype(np.float32)
        if a.shape != (2,):
            raise ConfigError(f"Action dimension mismatch. Expected {(2,)}, found {a.shape}.")
        if not np.isfinite(a).all():
            raise ConfigError(f"Action must be finite, got {action!r}; pass two real numbers in [-1, 1].")
        return np.minimum(np.maximum(a, -1.0), 1.0)  # np.clip's values for finite numbers

    def _advance(self) -> str:
        """Step one control period; returns "" or what diverged."""
        sim, n, k = self.sim, self._steps_per_action, self._steps_per_contact
        try:
            for _ in range(n // k):
                self.contacts.update(sim.data)
                sim.step(k)
                error = self._physics_error()
                if error:
                    return error
        finally:
            sim.flush()  # the IMU samples held back for the window sink
        return self._state_error()

    def _physics_error(self) -> str:
        raw = self._warning_counts.tobytes()  # all counters: most chunks change none of them
        if raw == self._warning_raw:
            return ""
        self._warning_raw = raw
        counts = self._warning_counts[_WARNING_IDS]
        if not (counts != self._warnings).any():
            return ""
        j = int(np.flatnonzero(counts != self._warnings)[0])
        self._warnings[:] = counts
        return f"MuJoCo warning: {PHYSICS_WARNINGS[j][0]} at t = {self.sim.time_s:.3f} s"

    def _state_error(self) -> str:
        d = self.sim.data
        if not (np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all()):
            return f"non-finite state at t = {self.sim.time_s:.3f} s"
        return ""

    def _cost(self) -> tuple[float, bool]:
        if self._estimator is None and not self._camera:  # no score to make or record
            return 0.0, False
        window = self._sink.window()
        if window is None:
            return 0.0, False
        pred = float("nan")
        if self._estimator is not None:
            pred = float(self._estimator.predict(window[None])[0])
        if self._camera:
            self._windows_t.append(self.sim.t_ns)
            self._windows_pred.append(pred)
        return (0.0, False) if math.isnan(pred) else (pred, True)

    def _reward_terms(self, d_prev: float, cost: float, reached: bool, rolled: bool, out: bool) -> dict[str, float]:
        w = self._weights
        return {
            "reward_progress": w["progress_weight"] * (d_prev - self._distance),
            "reward_time": -w["time_weight"] * self.dt,
            "reward_goal": w["goal_bonus"] if reached else 0.0,
            "reward_cost": -self._cost_weight * cost,
            "reward_out_of_arena": -w["out_of_arena_penalty"] if out else 0.0,
            "reward_rollover": -w["rollover_penalty"] if rolled else 0.0,
        }

    @staticmethod
    def _zero_terms() -> dict[str, float]:
        names = ("progress", "time", "goal", "cost", "out_of_arena", "rollover")
        return {f"reward_{n}": 0.0 for n in names}

    def _goal_distance(self) -> float:
        x, y, _ = self.sim.data.qpos[0:3]
        gx, gy, _ = self._tw.terrain_map.goal
        return float(math.hypot(gx - x, gy - y))

    def _out_of_arena(self) -> bool:
        x, y = self.sim.data.qpos[0:2]
        xmin, xmax, ymin, ymax = self._tw.terrain_map.extent_m
        m = 0.5
        return not (xmin + m <= x <= xmax - m and ymin + m <= y <= ymax - m)

    # ------------------------------------------------------------------ observation and info

    def _obs(self, roll_pitch: tuple[float, float]) -> tuple[np.ndarray, int]:
        """The observation (see the class docstring) and the terrain class under ``base_link``; ``roll_pitch``
        is ``sim.roll_pitch_rad`` of the current state."""
        sim = self.sim
        pos, _, lin, ang = sim.body_state()
        yaw = sim.yaw_rad
        gx, gy, _ = self._tw.terrain_map.goal
        bearing = math.atan2(gy - pos[1], gx - pos[0]) - yaw
        samples = self._sink.last(self._imu_per_action)
        heights, classes, here = self._patch_obs(pos, yaw)
        p2 = self._patch**2
        obs = np.empty(self.observation_space.shape, np.float32)  # filled in OBS_HEAD order, cast part by part
        obs[0:3] = math.cos(bearing), math.sin(bearing), self._distance  # 2 + 1
        obs[3:6] = lin[0], lin[1], ang[2]  # 3
        obs[6:8] = roll_pitch  # 2
        if len(samples):
            obs[8:14], obs[14:20] = samples[:, :6].mean(axis=0), samples[:, :6].std(axis=0)  # 6 + 6
        else:
            obs[8:20] = 0.0
        obs[20:22] = self._last_action  # 2
        if self._sensed is None:  # true heights, class ids
            obs[HEAD_SIZE : HEAD_SIZE + p2] = heights  # P^2
            obs[HEAD_SIZE + p2 : HEAD_SIZE + 2 * p2] = classes  # P^2
            end = HEAD_SIZE + 2 * p2
        else:  # P^2 sensed heights, P^2 known mask (with near2far: + P^2 predictions)
            pts = self._patch_points(pos, yaw)[:, :p2].reshape(2, self._patch, self._patch)
            terrain = self._sensed.observe(sim.data, sim.time_s, pts[0], pts[1], pos[2], lin[0])
            flat = np.concatenate([np.asarray(t, np.float32).ravel() for t in terrain])
            end = HEAD_SIZE + flat.size
            obs[HEAD_SIZE:end] = flat
        if self._include_window:
            w = self._sink.window()
            obs[end:] = 0.0 if w is None else w.ravel()  # 1600
        space = self.observation_space
        # clipped, then NaN -> 0 (0 lies inside every bound): what clipping np.nan_to_num(obs) gives
        np.clip(obs, space.low, space.high, out=obs)
        nan = np.isnan(obs)
        if nan.any():  # only a diverged state
            obs[nan] = 0.0
        return obs, here

    def _patch_grid(self) -> tuple[np.ndarray, np.ndarray]:
        """(P, P) forward and left offsets (m) of the patch points in the body frame."""
        p, c = self._patch, self._patch_m
        fwd = (np.arange(p) + 0.5) * c
        left = ((p - 1) / 2 - np.arange(p)) * c
        return np.meshgrid(fwd, left, indexing="ij")

    def _patch_points(self, pos: np.ndarray, yaw: float) -> np.ndarray:
        """(2, P^2 + 1) world x, y (m) of the patch points (row-major), then of ``pos`` itself."""
        f, lft = self._patch_offsets
        cy, sy = math.cos(yaw), math.sin(yaw)
        p2 = f.size
        pts = np.empty((2, p2 + 1))
        # x = pos_x + cy f - sy l, y = pos_y + sy f + cy l (= pos_y + sy f - (-cy) l, the same numbers)
        pts[:, :p2] = pos[:2, None] + np.array([[cy], [sy]]) * f.ravel() - np.array([[sy], [-cy]]) * lft.ravel()
        pts[:, p2] = pos[:2]
        return pts

    def _patch_obs(self, pos: np.ndarray, yaw: float) -> tuple[np.ndarray, np.ndarray, int]:
        """(P^2,) patch heights (m), (P^2,) float32 patch classes, and the class index under ``pos``."""
        pts = self._patch_points(pos, yaw)  # the patch points, then base_link
        hf = self._tw.heightfield
        cells = (pts - np.array([[hf.x0_m], [hf.y0_m]])) / hf.cell_m  # (col, row) coordinates
        if self._heights_out.dtype != hf.heights_m.dtype:
            self._heights_out = np.empty(pts.shape[1], hf.heights_m.dtype)
        h = map_coordinates(hf.heights_m, cells[::-1], output=self._heights_out, order=1, mode="nearest")
        classes = self._tw.terrain_map.class_at(pts[0], pts[1])
        return h[:-1] - h[-1], classes[:-1].astype(np.float32), int(classes[-1])

    def _info(self, terms: dict[str, float], cost: float, valid: bool, error: str, here: int | None = None) -> dict:
        """The step's info; ``here``: the terrain class under ``base_link`` if already known."""
        x, y = (float(v) for v in self.sim.data.qpos[0:2])
        cls = int(self._tw.terrain_map.class_at(x, y)) if here is None else here
        metrics = self.meter.info(self.sim.data) if not error else {k: 0.0 for k in METRIC_KEYS}
        info = {
            **terms,
            "cost": float(cost),
            "cost_valid": bool(valid),
            "x_position": x,
            "y_position": y,
            "distance_to_goal": self._distance,
            "time_s": self.sim.time_s,
            "yaw_rate_radps": float(self.sim.data.qvel[5]),
            "is_success": bool(self._distance <= self._goal_r),
            **{k: float(metrics[k]) for k in METRIC_KEYS},
            "terrain_class": cls,
            "terrain_name": self._tw.terrain_map.class_names[cls] if cls >= 0 else "",
            "physics_error": error,
        }
        if self._window_in_info:
            w = self._sink.window()
            info["imu_window"] = np.zeros(WINDOW_SPEC.shape, np.float32) if w is None else w
            info["imu_window_full"] = w is not None
        return info

    # ------------------------------------------------------------------ maps, recording, rendering

    def _switch_world(self, tw: TerrainWorld) -> None:
        if tw is self._tw:
            return
        self._tw = tw
        self.sim.reset(heightfield=tw.heightfield)
        m = self.sim.model
        if tw.world.marker is not None:
            _, _, _, yaw = tw.world.marker_pose
            bid = m.body("marker_board").id
            m.body_pos[bid] = tw.marker_position_m
            m.body_quat[bid] = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
        if tw.world.terrain_texture_png is not None and m.ntex:
            self._upload_texture(tw)

    def _upload_texture(self, tw: TerrainWorld) -> None:
        import cv2

        m = self.sim.model
        tid = m.texture("terrain_classes").id
        img = cv2.imdecode(np.frombuffer(tw.world.terrain_texture_png, np.uint8), cv2.IMREAD_COLOR)[:, :, ::-1]
        nch, adr = int(m.tex_nchannel[tid]), int(m.tex_adr[tid])
        size = int(m.tex_height[tid] * m.tex_width[tid] * nch)
        if img.shape[0] * img.shape[1] * 3 == m.tex_height[tid] * m.tex_width[tid] * 3 and nch >= 3:
            flat = np.concatenate([img, np.full(img.shape[:2] + (nch - 3,), 255, np.uint8)], axis=2).ravel()
            m.tex_data[adr : adr + size] = flat
            if self._renderer is not None:
                self._renderer.upload_texture(tid)
        if self._renderer is not None:
            self._renderer.upload_hfield(0)

    def _episode_recording(self) -> EpisodeRecording:
        tw = self._tw
        return EpisodeRecording(
            sink=self._sink.inner,
            marker=tw.world.marker,
            marker_position_m=tw.marker_position_m,
            window_end_ns=np.asarray(self._windows_t, np.int64),
            predicted=np.asarray(self._windows_pred, np.float64),
            camera_mount=tw.world.robot.camera_mount_record(),
        )

    def _chase_camera(self) -> mujoco.MjvCamera:
        cam = mujoco.MjvCamera()
        cam.type = mujoco.mjtCamera.mjCAMERA_TRACKING
        cam.trackbodyid = self._base_id
        cam.distance, cam.elevation = 5.0, -25.0
        cam.azimuth = math.degrees(self.sim.yaw_rad)
        return cam

    def _render_rgb(self) -> np.ndarray:
        if self._renderer is None:
            from stability_nav.envs.sensors import make_renderer

            w, h = self._size
            self._renderer, _ = make_renderer(self.sim.model, w, h)
            self._scene = mujoco.MjvOption()
            self._scene.geomgroup[:] = 0
            self._scene.geomgroup[1] = self._scene.geomgroup[3] = 1  # robot and terrain (not the label-camera set)
        self._renderer.update_scene(self.sim.data, camera=self._chase_camera(), scene_option=self._scene)
        return self._renderer.render()

    def _render_human(self) -> None:
        if self._viewer is None:
            import mujoco.viewer

            self._viewer = mujoco.viewer.launch_passive(self.sim.model, self.sim.data)
        self._viewer.sync()


__all__ = [
    "METRIC_KEYS",
    "OBS_HEAD",
    "OBS_HEAD_BOUNDS",
    "EpisodeRecording",
    "RoughTerrainNavEnv",
    "WindowSink",
    "observation_parts",
    "observation_size",
]
