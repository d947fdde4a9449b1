"""Closed loop: drive a planned path in MuJoCo on the same terrain map and measure what happened.

:func:`drive_plan` realises a :class:`~stability_nav.maps.TerrainMap` with
:func:`~stability_nav.envs.terrain_world.realise_map` (the surface of the map's seed, friction and contact softness
per patch through :class:`~stability_nav.envs.terrain_world.ContactSelector`), drives the waypoints of a
:class:`~stability_nav.planners.plan.PlanResult` with a pure-pursuit tracker (:class:`PathTracker`), records the
sensors in memory (:class:`~stability_nav.envs.sim.MemorySink`) and reports:

* time to the goal (first instant within ``goal_radius_m`` of the last waypoint) and whether it was reached;
* the estimator's predicted instability over the drive's 8 x 200 windows (stride ``WINDOW_STRIDE``, velocity
  channels from the simulated odometry, as the instability table was measured), through the path labeller
  :func:`~stability_nav.estimator.path_labels.table.label_drive`;
* physics metrics sampled at the control rate (10 Hz): SSM, FASM, ZMP margin, |LTR|
  (:class:`~stability_nav.envs.physics_metrics.StabilityMeter`) and the cross-track error to the path;
* with ``camera=True``: the paper's C3 of each window from the label camera, with an ArUco board behind the goal
  as in ``RoughTerrainNav-v0`` (:class:`~stability_nav.estimator.labels.c3.C3Labeller`: circles crossed by the
  marker centre between frames, distance-scaled by ``d_i / d_max`` of the drive, summed per window, windows with
  under 80 % of frames showing the marker get none). ``c3`` is that raw sum; ``c3_norm = c3 / C3_max`` with
  ``C3_max`` the shipped checkpoint's (the largest window C3 of its training data), i.e. the estimator's scale.
  The recording's metadata holds the board and the camera's mounting (``camera_mount``), so a labeller may count
  the steering-compensated C3 as well;
* with ``sensor`` (a :class:`~stability_nav.envs.range_sensor.RangeSensorConfig`): the range sensor scanning at
  its rate, every scan in a :class:`~stability_nav.elevation.HitLog` stamped on the recording's clock and in an
  elevation map over the terrain map's extent and cells (:attr:`DriveResult.hits`, :attr:`DriveResult.elevation`),
  as :func:`stability_nav.envs.sensed_drive.sensed_drive` senses.

Tracking (:class:`TrackerConfig`): the robot heads for the point ``L = lookahead_m + lookahead_gain_s * v`` ahead of
its projection on the path; the yaw rate is ``v * 2 sin(alpha) / L`` (pure pursuit), clamped to the robot's limit,
and the speed is the lowest of the waypoint speed limit, a braking cap that reaches the next lower limit and rest
at the goal with ``brake_fraction`` of the acceleration limit, and ``w_max / |curvature|`` (so tight corners slow
down instead of being cut). With a heading error above ``turn_in_place_rad`` it turns on the spot. The robot's own
command ramp (``RobotParams.max_linear_accel_mps2``) limits acceleration, as the plan's velocity profile does.

:func:`straight_plan` is the baseline: the straight start-goal line at the robot's top speed (1.5 m/s), with the
cost map's predicted instability integral at that speed.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from stability_nav.errors import ConfigError, PlanningError
from stability_nav.maps import TerrainMap
from stability_nav.planners.costmap import StabilityCostmap
from stability_nav.planners.plan import PlannerConfig, PlanResult
from stability_nav.recording import Recording
from stability_nav.robot import RobotParams

#: Keys of the physics samples of a drive (per control step), in :attr:`DriveResult.samples`.
SAMPLE_KEYS: tuple[str, ...] = (
    "t_s",
    "x",
    "y",
    "yaw",
    "speed",
    "ssm_m",
    "fasm_rad",
    "zmp_margin_m",
    "ltr",
    "n_support",
    "xte_m",
)

#: A window whose mean |yaw rate| (rad/s, from the 10 Hz samples over its 1 s) exceeds this counts as turning.
TURN_RATE_RADPS = 0.1

#: Label camera of camera drives (smaller than ``RoughTerrainNav-v0``'s; the board is the env's, ``GOAL_BOARD``).
CAMERA_SIZE_PX: tuple[int, int] = (424, 240)


@dataclass(frozen=True)
class TrackerConfig:
    """Pure-pursuit tracking and the drive's limits.

    Attributes:
        control_hz: Command and sampling rate (Hz); must divide the 600 Hz physics.
        contact_hz: Rate of the per-tyre terrain-class contact update (Hz); must divide the physics.
        lookahead_m: Lookahead distance at rest (m).
        lookahead_gain_s: Extra lookahead per m/s of speed (s).
        lookahead_max_m: Upper bound of the lookahead (m).
        goal_radius_m: Goal reached within this distance of the last waypoint (m).
        min_speed_mps: Speed floor while the braking cap approaches the goal (m/s), so the robot arrives.
        brake_fraction: Fraction of ``max_linear_accel_mps2`` the braking cap plans with (< 1 leaves margin for
            the command ramp's lag).
        turn_in_place_rad: Heading error (rad) above which the robot turns on the spot.
        max_time_s: Give up after this drive time (s); None = ``2.5 x`` the plan's expected time + 20 s.
        robot: Robot limits (top speed, yaw rate, acceleration).
    """

    control_hz: float = 10.0
    contact_hz: float = 100.0
    lookahead_m: float = 0.8
    lookahead_gain_s: float = 0.6
    lookahead_max_m: float = 3.0
    goal_radius_m: float = 0.5
    min_speed_mps: float = 0.2
    brake_fraction: float = 0.8
    turn_in_place_rad: float = math.radians(60.0)
    max_time_s: float | None = None
    robot: RobotParams = field(default_factory=RobotParams)

    def __post_init__(self) -> None:
        positive = ("control_hz", "contact_hz", "lookahead_m", "lookahead_max_m", "goal_radius_m", "min_speed_mps")
        for name in positive:
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ConfigError(f"TrackerConfig.{name} must be a finite number > 0, got {v!r}.")
        if not 0 < self.brake_fraction <= 1:
            raise ConfigError(f"TrackerConfig.brake_fraction must lie in (0, 1], got {self.brake_fraction!r}.")
        if self.max_time_s is not None and not (math.isfinite(self.max_time_s) and self.max_time_s > 0):
            raise ConfigError(f"TrackerConfig.max_time_s must be > 0 s or None, got {self.max_time_s!r}.")


class PathTracker:
    """Pure pursuit on a waypoint polyline with a speed law from the waypoint limits.

    Args:
        waypoints: (N, 4) rows x, y (m), yaw (rad), speed_limit (m/s, the limit until the next waypoint), N >= 2.
        cfg: Tracker settings.

    Raises:
        PlanningError: fewer than two distinct waypoints, or non-finite or non-positive limits.
    """

    def __init__(self, waypoints: np.ndarray, cfg: TrackerConfig | None = None) -> None:
        self.cfg = cfg or TrackerConfig()
        wp = np.asarray(waypoints, dtype=np.float64)
        if wp.ndim != 2 or wp.shape[1] != 4 or len(wp) < 2:
            raise PlanningError(f"Waypoints must be an (N >= 2, 4) array of x, y, yaw, speed_limit; got {wp.shape}.")
        seg = np.hypot(*np.diff(wp[:, :2], axis=0).T)
        keep = np.concatenate([[True], seg > 1e-6])
        wp, seg = wp[keep], seg[seg > 1e-6]
        if len(wp) < 2:
            raise PlanningError("Waypoints must span a path: all of them lie on one point.")
        robot = self.cfg.robot
        lim = np.minimum(wp[:, 3], robot.max_linear_speed_mps)
        if not np.all(np.isfinite(lim[:-1])) or np.any(lim[:-1] <= 0):
            raise PlanningError("Waypoint speed limits must be finite and > 0 m/s (an unsolved plan has none).")
        self.xy = wp[:, :2]
        self.s = np.concatenate([[0.0], np.cumsum(seg)])
        self.length_m = float(self.s[-1])
        self.seg_limit = lim[:-1]  # (N-1,) limit inside segment i
        # braking cap at the nodes: reach every lower limit ahead, and rest at the goal
        a = self.cfg.brake_fraction * robot.max_linear_accel_mps2
        node = np.empty(len(self.s))
        node[-1] = 0.0
        node[:-1] = self.seg_limit
        node[1:-1] = np.minimum(node[1:-1], self.seg_limit[:-1])
        for i in range(len(node) - 2, -1, -1):
            node[i] = min(node[i], math.sqrt(node[i + 1] ** 2 + 2 * a * seg[i]))
        self._node_cap, self._a = node, a
        self.progress_m = 0.0

    # ----- geometry
    def project(self, x: float, y: float) -> tuple[float, float]:
        """``(s, d)``: arc length (m) of the nearest path point within a window around the current progress, and
        the distance to it (m). Progress never moves back by more than 0.5 m."""
        lo = np.searchsorted(self.s, self.progress_m - 0.5, side="right") - 1
        hi = np.searchsorted(self.s, self.progress_m + self.cfg.lookahead_max_m + 2.0, side="right")
        lo, hi = max(int(lo), 0), min(max(int(hi), lo + 1), len(self.s) - 1)
        a, b = self.xy[lo:hi], self.xy[lo + 1 : hi + 1]
        ab = b - a
        L2 = np.einsum("ij,ij->i", ab, ab)
        t = np.clip(np.einsum("ij,ij->i", np.array([x, y]) - a, ab) / L2, 0.0, 1.0)
        p = a + t[:, None] * ab
        d = np.hypot(p[:, 0] - x, p[:, 1] - y)
        k = int(np.argmin(d))
        s = float(self.s[lo + k] + t[k] * math.sqrt(L2[k]))
        self.progress_m = max(self.progress_m, s)
        return s, float(d[k])

    def point_at(self, s: float) -> np.ndarray:
        """(2,) path point at arc length ``s`` (clamped to the path)."""
        s = min(max(s, 0.0), self.length_m)
        return np.array([np.interp(s, self.s, self.xy[:, 0]), np.interp(s, self.s, self.xy[:, 1])])

    def cross_track_m(self, x: float, y: float) -> float:
        """Distance (m) from a point to the whole path polyline."""
        a, b = self.xy[:-1], self.xy[1:]
        ab = b - a
        t = np.clip(np.einsum("ij,ij->i", np.array([x, y]) - a, ab) / np.einsum("ij,ij->i", ab, ab), 0.0, 1.0)
        p = a + t[:, None] * ab
        return float(np.min(np.hypot(p[:, 0] - x, p[:, 1] - y)))

    def speed_ref(self, s: float) -> float:
        """Speed law at arc length ``s`` (m/s): segment limit and the braking cap to the next node."""
        if s >= self.length_m:
            return 0.0
        i = min(int(np.searchsorted(self.s, s, side="right") - 1), len(self.seg_limit) - 1)
        i = max(i, 0)
        brake = math.sqrt(self._node_cap[i + 1] ** 2 + 2 * self._a * max(self.s[i + 1] - s, 0.0))
        return float(min(self.seg_limit[i], brake))

    # ----- control
    def command(self, x: float, y: float, yaw: float, v: float) -> tuple[float, float]:
        """``(v_cmd m/s, w_cmd rad/s)`` for the robot at ``(x, y, yaw)`` moving at forward speed ``v``."""
        cfg, robot = self.cfg, self.cfg.robot
        s, _ = self.project(x, y)
        ld = min(cfg.lookahead_m + cfg.lookahead_gain_s * max(v, 0.0), cfg.lookahead_max_m)
        target = self.point_at(s + ld)
        dx, dy = target[0] - x, target[1] - y
        dist = math.hypot(dx, dy)
        if dist < 1e-6:
            return 0.0, 0.0
        alpha = math.atan2(dy, dx) - yaw
        alpha = (alpha + math.pi) % (2 * math.pi) - math.pi
        w_max = robot.max_angular_speed_radps
        if abs(alpha) > cfg.turn_in_place_rad:
            return 0.0, math.copysign(w_max, alpha)
        kappa = 2.0 * math.sin(alpha) / max(dist, 1e-6)
        v_ref = self.speed_ref(s + max(v, 0.0) / cfg.control_hz)
        v_ref = max(v_ref, cfg.min_speed_mps)
        if abs(kappa) > 1e-9:
            v_ref = min(v_ref, w_max / abs(kappa))
        v_ref = min(v_ref, robot.max_linear_speed_mps)
        w = max(-w_max, min(w_max, v_ref * kappa))
        return v_ref, w


@dataclass
class DriveResult:
    """What one closed-loop drive measured.

    Attributes:
        reached: The robot came within ``goal_radius_m`` of the goal before the time limit.
        time_to_goal_s: Drive time to the goal (s); NaN when not reached.
        drive_time_s: Recorded drive time until the robot stopped or gave up (s).
        status: ``"reached"``, ``"timeout"`` or what diverged.
        planned_time_s: The plan's expected time (s).
        path_length_m: Length of the driven path (m, from the 10 Hz samples).
        samples: Per control step (:data:`SAMPLE_KEYS`): time (s), pose (m, rad), forward speed (m/s), SSM (m),
            FASM (rad), ZMP margin (m), LTR, tyres in contact, cross-track error to the planned path (m); (M,)
            arrays.
        window_t_s: (W,) window centre times (s since the drive started).
        predicted: (W,) the estimator's predicted instability of each window.
        c3: (W,) raw window C3 (NaN without camera or where the marker coverage is under 80 %).
        c3_norm: (W,) ``c3 / C3_max`` of the estimator's checkpoint (NaN if it has none).
        c3_max: The checkpoint's C3_max (None if unknown).
        c3_note: Why there is no C3 ("" when there is).
        n_frames: Camera frames recorded.
        seed: Seed of the sensor noise.
        wall_s: Wall time of the drive and its labelling (s).
        recording: The drive's sensor streams in memory (IMU, GNSS, odometry, camera frames when recorded), e.g.
            for :func:`stability_nav.estimator.path_labels.table.label_drive`; not part of :meth:`summary`.
        labels: What ``label_fn`` returned (e.g. the drive's ``PathLabels``), None without one.
        hits: The range scans of a drive with ``sensor``, else None.
        elevation: Its elevation map (``elevation``, ``elevation_count``; NaN unknown) over the terrain map, else
            None.
    """

    reached: bool
    time_to_goal_s: float
    drive_time_s: float
    status: str
    planned_time_s: float
    path_length_m: float
    samples: dict[str, np.ndarray]
    window_t_s: np.ndarray
    predicted: np.ndarray
    c3: np.ndarray
    c3_norm: np.ndarray
    c3_max: float | None
    c3_note: str
    n_frames: int
    seed: int
    wall_s: float = 0.0
    recording: Recording | None = field(default=None, repr=False, compare=False)
    labels: Any = field(default=None, repr=False, compare=False)
    hits: Any = field(default=None, repr=False, compare=False)
    elevation: Any = field(default=None, repr=False, compare=False)

    def window_yaw_rate(self) -> np.ndarray:
        """(W,) mean |yaw rate| (rad/s) of each window, from the 10 Hz samples within 0.5 s of its centre."""
        t, yaw = self.samples["t_s"], np.unwrap(self.samples["yaw"])
        if len(t) < 2 or len(self.window_t_s) == 0:
            return np.zeros(len(self.window_t_s))
        rate = np.abs(np.gradient(yaw, t))
        c = np.concatenate([[0.0], np.cumsum(rate)])
        lo = np.searchsorted(t, self.window_t_s - 0.5, side="left")
        hi = np.searchsorted(t, self.window_t_s + 0.5, side="right")
        return (c[hi] - c[lo]) / np.maximum(hi - lo, 1)

    def turning_windows(self) -> np.ndarray:
        """(W,) bool: windows whose mean |yaw rate| exceeds :data:`TURN_RATE_RADPS`."""
        return self.window_yaw_rate() > TURN_RATE_RADPS

    def summary(self) -> dict[str, float | bool | str | None]:
        """Scalar results: time, predicted instability (mean, max over windows; also over the straight and the
        turning windows, see :meth:`turning_windows`), C3 (raw and / C3_max: mean, max,
        labelled windows), physics metrics over the 10 Hz samples (min, 5th percentile and mean of SSM, FASM and
        ZMP margin; max, 95th percentile and mean of |LTR|; ``lifted_share``: share of samples with fewer than four
        tyres in contact), cross-track error (max, mean) and mean speed. NaN where nothing was measured."""
        s = self.samples
        c3_ok = np.isfinite(self.c3)

        def stat(fn, a):
            a = np.asarray(a, dtype=np.float64)
            a = a[np.isfinite(a)]
            return float(fn(a)) if a.size else float("nan")

        turning = self.turning_windows()
        return {
            "reached": self.reached,
            "status": self.status,
            "time_to_goal_s": self.time_to_goal_s,
            "planned_time_s": self.planned_time_s,
            "drive_time_s": self.drive_time_s,
            "path_length_m": self.path_length_m,
            "windows": int(len(self.predicted)),
            "predicted_mean": stat(np.mean, self.predicted),
            "predicted_max": stat(np.max, self.predicted),
            "turning_windows": int(turning.sum()),
            "predicted_mean_straight": stat(np.mean, self.predicted[~turning]),
            "predicted_max_straight": stat(np.max, self.predicted[~turning]),
            "predicted_mean_turning": stat(np.mean, self.predicted[turning]),
            "c3_windows": int(c3_ok.sum()),
            "c3_mean": stat(np.mean, self.c3),
            "c3_max": stat(np.max, self.c3),
            "c3_norm_mean": stat(np.mean, self.c3_norm),
            "c3_norm_max": stat(np.max, self.c3_norm),
            "c3_note": self.c3_note,
            "ssm_min_m": stat(np.min, s["ssm_m"]),
            "ssm_p5_m": stat(_p5, s["ssm_m"]),
            "fasm_p5_rad": stat(_p5, s["fasm_rad"]),
            "zmp_p5_m": stat(_p5, s["zmp_margin_m"]),
            "ltr_abs_p95": stat(_p95, np.abs(s["ltr"])),
            "ssm_mean_m": stat(np.mean, s["ssm_m"]),
            "fasm_min_rad": stat(np.min, s["fasm_rad"]),
            "fasm_mean_rad": stat(np.mean, s["fasm_rad"]),
            "zmp_min_m": stat(np.min, s["zmp_margin_m"]),
            "zmp_mean_m": stat(np.mean, s["zmp_margin_m"]),
            "ltr_abs_max": stat(np.max, np.abs(s["ltr"])),
            "ltr_abs_mean": stat(np.mean, np.abs(s["ltr"])),
            "lifted_share": stat(np.mean, s["n_support"] < 4),
            "xte_max_m": stat(np.max, s["xte_m"]),
            "xte_mean_m": stat(np.mean, s["xte_m"]),
            "mean_speed_mps": stat(np.mean, s["speed"]),
        }


def _p5(a: np.ndarray) -> float:
    return float(np.percentile(a, 5))


def _p95(a: np.ndarray) -> float:
    return float(np.percentile(a, 95))


def straight_plan(
    costmap: StabilityCostmap, start, goal, speed_mps: float | None = None, config: PlannerConfig | None = None
) -> PlanResult:
    """The baseline: the straight start-goal line at one speed (default the robot's top speed, 1.5 m/s).

    Waypoints every ``config.waypoint_spacing_m``, the acceleration-limited profile from rest to rest, and the cost
    map's predicted instability integral along the line at the cost-map speed level closest to ``speed_mps``
    from below (its top level, 1.5 m/s, by default).
    """
    from stability_nav.planners.field import CostField
    from stability_nav.planners.plan import parse_pose, result_from_path

    cfg = config or PlannerConfig()
    v = cfg.robot.max_linear_speed_mps if speed_mps is None else float(speed_mps)
    if not (math.isfinite(v) and 0 < v <= cfg.robot.max_linear_speed_mps):
        raise PlanningError(f"Baseline speed must lie in (0, {cfg.robot.max_linear_speed_mps:g}] m/s, got {v!r}.")
    (sx, sy, _), (gx, gy, _) = parse_pose(start, "Start"), parse_pose(goal, "Goal")
    levels = costmap.speeds_mps[costmap.speeds_mps <= v + 1e-9]
    if levels.size == 0:
        raise PlanningError(f"Baseline speed {v:g} m/s is below the cost map's lowest level {costmap.speeds_mps[0]:g}.")
    k = int(np.flatnonzero(costmap.speeds_mps == levels[-1])[0])
    one = StabilityCostmap(
        [v], np.nan_to_num(costmap.instability[k : k + 1], nan=1.0), costmap.resolution_m, costmap.origin_m
    )
    cf = CostField.from_costmap(one, 1.0, cfg.weight, "pessimistic")
    res = result_from_path(np.array([[sx, sy], [gx, gy]], np.float64), cf, cfg)
    return PlanResult(
        solved=True,
        planner="straight",
        status=f"straight line at {v:g} m/s",
        threshold=1.0,
        weight=cfg.weight,
        state_space="r2",
        **res,
    )


def realise_for_drive(tmap: TerrainMap, *, camera: bool = False, surface_seed: int | None = None):
    """The map as a MuJoCo world for :func:`drive_plan` (surface of ``surface_seed``, default the map's seed); with
    ``camera`` the 424 x 240 label camera and the env's ArUco board behind the goal
    (:data:`~stability_nav.envs.terrain_world.GOAL_BOARD`)."""
    from stability_nav.envs.terrain_world import GOAL_BOARD, realise_map
    from stability_nav.envs.world import CameraSpec

    seed = surface_seed if surface_seed is not None else (tmap.seed if tmap.seed is not None else 0)
    cam = CameraSpec(width=CAMERA_SIZE_PX[0], height=CAMERA_SIZE_PX[1])
    return realise_map(tmap, seed=seed, board=GOAL_BOARD if camera else None, camera=cam)


def _divisor(name: str, rate_hz: float, physics_hz: int) -> int:
    n = physics_hz / rate_hz
    if abs(n - round(n)) > 1e-6 or round(n) < 1:
        raise ConfigError(f"TrackerConfig.{name} must divide the {physics_hz} Hz physics rate, got {rate_hz!r}.")
    return int(round(n))


class _Sensing:
    """The range sensor of a drive: scans at its rate into a hit log and an elevation map of the terrain map."""

    def __init__(self, model, tmap: TerrainMap, config, seed: int) -> None:
        from stability_nav.elevation import HitLog
        from stability_nav.envs.range_sensor import ElevationMapper, RangeSensor

        rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5E]))
        self.sensor = RangeSensor(model, config, rng)
        self.hits = HitLog()
        self.mapper = ElevationMapper(tmap.origin_m, tmap.size_m, tmap.resolution_m, frame_id=tmap.frame_id)

    def __call__(self, sim) -> None:
        pts = self.sensor.scan_if_due(sim.data, sim.time_s)
        if pts is not None:
            self.hits.add(sim.t_ns, pts)
            self.mapper.integrate(pts)


def _run(sim, contacts, meter, tracker: PathTracker, cfg: TrackerConfig, max_time_s: float, sensing=None):
    """The control loop; returns (samples dict of lists, reached, time_to_goal_s, status)."""
    n_ctrl = _divisor("control_hz", cfg.control_hz, sim.steps_per_s)
    n_cont = math.gcd(n_ctrl, _divisor("contact_hz", cfg.contact_hz, sim.steps_per_s))
    goal = tracker.xy[-1]
    rows = {k: [] for k in SAMPLE_KEYS}
    reached, t_goal, status = False, float("nan"), "timeout"
    stop_at = None
    while True:
        pos, _, lin, _ = sim.body_state()
        x, y, yaw, v = float(pos[0]), float(pos[1]), sim.yaw_rad, float(lin[0])
        m = meter(sim.data)
        for k, val in zip(
            SAMPLE_KEYS,
            (
                sim.time_s,
                x,
                y,
                yaw,
                v,
                m.ssm_m,
                m.fasm_rad,
                m.zmp_margin_m,
                m.ltr,
                m.n_support,
                tracker.cross_track_m(x, y),
            ),
            strict=True,
        ):
            rows[k].append(val)
        if sensing is not None:
            sensing(sim)
        if not reached and math.hypot(goal[0] - x, goal[1] - y) <= cfg.goal_radius_m:
            reached, t_goal, status = True, sim.time_s, "reached"
            stop_at = sim.time_s + sim.applied_speed_mps / cfg.robot.max_linear_accel_mps2 + 0.25
        if reached:
            sim.command(0.0, 0.0)
            if sim.time_s >= stop_at:
                break
        elif sim.time_s >= max_time_s:
            break
        else:
            sim.command(*tracker.command(x, y, yaw, v))
        for _ in range(n_ctrl // n_cont):
            contacts.update(sim.data)
            sim.step(n_cont)
        if not (np.all(np.isfinite(sim.data.qpos)) and np.all(np.isfinite(sim.data.qvel))):
            return rows, False, float("nan"), f"physics diverged at t = {sim.time_s:.2f} s"
    return rows, reached, t_goal, status


def _label(recording, label_fn):
    """Windows of the drive through ``label_fn``: (t_s centre, predicted, c3, c3_norm, c3_max, note, labels)."""
    labels = label_fn(recording)
    c = labels.columns
    t_s = (c["t_ns"] - int(recording.imu.t_ns[0])) * 1e-9
    return t_s, c["instability"], c["c3"], c["c3_norm"], getattr(label_fn, "c3_max", None), labels.c3_note, labels


def _metadata(tw, camera: bool):
    """The recording's metadata: for a camera drive the board and the camera's mounting."""
    from stability_nav.envs.trial_bags import CAMERA_MOUNT_KEY
    from stability_nav.io.trial_meta import MarkerPlacement, TrialMeta

    if not camera:
        return TrialMeta()
    mk = tw.world.marker
    return TrialMeta(
        marker=MarkerPlacement(
            position_m=tw.marker_position_m,
            size_m=mk.size_m,
            dictionary=mk.dictionary,
            marker_id=mk.marker_id,
        ),
        extra={CAMERA_MOUNT_KEY: tw.world.robot.camera_mount_record()},
    )


def drive_plan(
    tmap: TerrainMap,
    plan_result: PlanResult,
    *,
    seed: int = 0,
    camera: bool = False,
    label_fn: Callable[[Recording], Any] | None = None,
    tracker: TrackerConfig | None = None,
    world=None,
    settle_s: float = 0.5,
    sensor=None,
) -> DriveResult:
    """Drive a planned path on the terrain map in MuJoCo and measure time, predicted instability, C3 and physics.

    Args:
        tmap: The map the plan was made on (start pose, classes).
        plan_result: A solved plan (:func:`~stability_nav.planners.plan.plan` or :func:`straight_plan`); its
            waypoints ``(N, 4)`` x, y, yaw, speed_limit are tracked from the map's start pose.
        seed: Seed of the sensor noise (IMU, GNSS); the same seed gives the same result.
        camera: Render the 60 Hz label camera (424 x 240, slow) with an ArUco board behind the goal and label the
            windows with the real C3.
        label_fn: The path labeller of the drive's recording, ``label_fn(Recording) -> PathLabels`` (columns
            ``t_ns``, ``instability``, ``c3``, ``c3_norm``; ``c3_note``; an optional ``c3_max`` attribute), e.g.
            :class:`~stability_nav.estimator.path_labels.table.DriveLabeller`; None: no predictions.
        tracker: Tracker settings (default :class:`TrackerConfig`).
        world: A :class:`~stability_nav.envs.terrain_world.TerrainWorld` of this map from :func:`realise_for_drive`
            (with a board if ``camera``), to reuse it across drives; None builds one.
        settle_s: Unrecorded settling at the start (s).
        sensor: A :class:`~stability_nav.envs.range_sensor.RangeSensorConfig`: scan the ground while driving
            (noise seeded from ``seed``; :attr:`DriveResult.hits`, :attr:`DriveResult.elevation`); None: no scans.

    Raises:
        PlanningError: an unsolved plan or waypoints without speed limits.
        ConfigError: rates that do not divide the physics, a world without the board for a camera drive.
    """
    import time

    from stability_nav.envs.physics_metrics import StabilityMeter
    from stability_nav.envs.sim import MemorySink, RobotSim
    from stability_nav.envs.terrain_world import ContactSelector

    t0 = time.perf_counter()
    if not plan_result.solved:
        raise PlanningError(f"Cannot drive an unsolved plan ({plan_result.status}); plan again or raise the budget.")
    cfg = tracker or TrackerConfig()
    path = PathTracker(plan_result.waypoints, cfg)
    tw = world if world is not None else realise_for_drive(tmap, camera=camera)
    if camera and tw.world.marker is None:
        raise ConfigError("A camera drive needs a world with the marker board: realise_for_drive(tmap, camera=True).")
    sink = MemorySink()
    sim = RobotSim(
        tw.world,
        seed=seed,
        heightfield=tw.heightfield,
        render=camera,
        sink=sink,
        start_xy_m=tw.start_xy_m,
        start_yaw_rad=tw.start_yaw_rad,
    )
    try:
        contacts = ContactSelector(sim.model, tw.terrain_map)
        contacts.update(sim.data)
        meter = StabilityMeter(sim.model, tw.world.robot)
        sensing = _Sensing(sim.model, tmap, sensor, seed) if sensor is not None else None
        sim.command(0.0, 0.0)
        sim.settle(settle_s)
        planned = plan_result.time_s if math.isfinite(plan_result.time_s) else path.length_m
        max_time = cfg.max_time_s if cfg.max_time_s is not None else 2.5 * planned + 20.0
        rows, reached, t_goal, status = _run(sim, contacts, meter, path, cfg, max_time, sensing)
    finally:
        sim.close()
    samples = {k: np.asarray(v, dtype=np.float64) for k, v in rows.items()}
    recording = sink.recording(
        source=f"closed-loop drive ({plan_result.planner}, seed {seed})", metadata=_metadata(tw, camera)
    )
    nan = np.zeros(0)
    window_t, pred, c3, c3n, c3_max, note, labels = nan, nan, nan, nan, None, "no estimator", None
    if label_fn is not None:
        window_t, pred, c3, c3n, c3_max, note, labels = _label(recording, label_fn)
    xy = np.column_stack([samples["x"], samples["y"]])
    return DriveResult(
        reached=reached,
        time_to_goal_s=t_goal,
        drive_time_s=float(samples["t_s"][-1]),
        status=status,
        planned_time_s=float(plan_result.time_s),
        path_length_m=float(np.sum(np.hypot(*np.diff(xy, axis=0).T))),
        samples=samples,
        window_t_s=np.asarray(window_t, np.float64),
        predicted=np.asarray(pred, np.float64),
        c3=np.asarray(c3, np.float64),
        c3_norm=np.asarray(c3n, np.float64),
        c3_max=None if c3_max is None else float(c3_max),
        c3_note=note,
        n_frames=len(sink.images),
        seed=int(seed),
        wall_s=time.perf_counter() - t0,
        recording=recording,
        labels=labels,
        hits=None if sensing is None else sensing.hits,
        elevation=None if sensing is None else sensing.mapper.grid(),
    )


__all__ = [
    "SAMPLE_KEYS",
    "TURN_RATE_RADPS",
    "DriveResult",
    "PathTracker",
    "TrackerConfig",
    "drive_plan",
    "realise_for_drive",
    "straight_plan",
]
