"""Driven paths of a field trial: the (v, w) command over time, and where the marker board stands to stay in view.

A :class:`PathSpec` is one of :data:`PATH_KINDS`:

* ``straight`` - the paper's trial: constant speed toward the board, stop short of it (driven by
  :mod:`stability_nav.envs.trial`'s distance rule, unchanged);
* ``arc`` - constant yaw rate ``yaw_rate_radps`` (up to the robot's limit, 0.5235 rad/s for Scout 2.0);
* ``s_curve`` - ``+yaw_rate_radps`` for the first half, ``-yaw_rate_radps`` for the second;
* ``slalom`` - ``yaw_rate_radps * sin(2 pi t / period_s)``;
* ``speed_steps`` - straight, the speed stepping through ``speed_factors`` times the trial's speed (clamped to
  the robot's limit), each held ``step_s``.

Changes of yaw rate are ramped at ``yaw_accel_radps2`` (the forward speed is ramped by the simulator's
acceleration limit). Curved paths are timed (``duration_s``), not ended by distance.

Keeping the marker in view. The camera looks ahead, its field of view is 90 deg wide and the heading of a
curved path turns, so a board placed ahead of the start leaves the image. :func:`place_board` puts the one
board of the trial where it stays deepest inside the field of view along the whole planned path: over a grid
of candidate positions around the kinematic path (commanded speed and yaw rate integrated, ramps included),
the board facing the path's centroid, it takes the nearest (the largest marker in the image: the smallest
farthest distance over the path) of the positions whose board edge stays :data:`MIN_MARGIN_DEG` inside the
image border (horizontal) over the whole path, at least ``min_distance_m`` from every camera position and
seen at no more than :data:`MAX_INCIDENCE_DEG` off the board's normal; where none keeps that margin, the one
with the widest margin. A path for which no position keeps a positive margin (too long a turn for one view) is
refused with a :class:`ConfigError` naming the heading change; shorten ``duration_s`` or lower the yaw rate.
One board with its one id keeps the C3 rule of Algorithm 1 (a jump counts only between two frames that see the
marker) as it is.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from stability_nav.errors import ConfigError

#: The path kinds.
PATH_KINDS: tuple[str, ...] = ("straight", "arc", "s_curve", "slalom", "speed_steps")

#: Largest angle (deg) between the board's normal and the line of sight that :func:`place_board` accepts.
MAX_INCIDENCE_DEG = 55.0

#: Step of the kinematic path integration (s).
PLAN_DT_S = 0.05


@dataclass(frozen=True)
class PathSpec:
    """A driven path (see the module docstring).

    Attributes:
        kind: One of :data:`PATH_KINDS`.
        yaw_rate_radps: Yaw rate of ``arc`` (signed: positive turns left), the peak of ``s_curve`` and
            ``slalom`` (rad/s); at most the robot's limit (checked by the trial).
        duration_s: Driving time of a curved path (s); None: :meth:`default_duration_s`.
        period_s: Slalom period (s).
        speed_factors: Speed levels of ``speed_steps`` as factors of the trial's speed.
        step_s: Hold time of each ``speed_steps`` level (s).
        yaw_accel_radps2: Ramp of the yaw-rate command (rad/s^2).
    """

    kind: str = "straight"
    yaw_rate_radps: float = 0.25
    duration_s: float | None = None
    period_s: float = 8.0
    speed_factors: tuple[float, ...] = (0.5, 1.0, 1.5, 1.0)
    step_s: float = 2.5
    yaw_accel_radps2: float = 0.5

    def __post_init__(self) -> None:
        if self.kind not in PATH_KINDS:
            raise ConfigError(f"Path kind {self.kind!r} is not known; use one of {', '.join(PATH_KINDS)}.")
        positive = {"period_s": self.period_s, "step_s": self.step_s, "yaw_accel_radps2": self.yaw_accel_radps2}
        if self.duration_s is not None:
            positive["duration_s"] = self.duration_s
        for name, value in positive.items():
            if not (np.isfinite(value) and value > 0):
                raise ConfigError(f"PathSpec.{name} = {value!r} must be a positive number.")
        if self.kind in ("arc", "s_curve", "slalom") and not abs(self.yaw_rate_radps) > 0:
            raise ConfigError(f"A {self.kind} needs a non-zero yaw rate (--yaw-rate), got {self.yaw_rate_radps!r}.")
        if not self.speed_factors or min(self.speed_factors) <= 0:
            raise ConfigError(f"PathSpec.speed_factors {self.speed_factors!r} must be positive factors.")

    @property
    def curved(self) -> bool:
        """False for ``straight`` (the paper's distance-ended trial), True for the timed paths."""
        return self.kind != "straight"

    @property
    def tag(self) -> str:
        """Short name for trial ids: ``arc0.50``, ``s_curve0.25``, ``slalom0.25``, ``speed_steps``."""
        if self.kind in ("straight", "speed_steps"):
            return self.kind
        return f"{self.kind}{self.yaw_rate_radps:+.2f}".replace("+", "")

    def default_duration_s(self) -> float:
        """Driving time when ``duration_s`` is None (s): an arc turns 1 rad (57 deg), at most 12 s; an S-curve
        turns 0.5 rad each way, at most 12 s; a slalom lasts one and a half periods; speed steps one hold per level."""
        w = abs(self.yaw_rate_radps)
        if self.kind == "arc":
            return float(min(12.0, 1.0 / w))
        if self.kind == "s_curve":
            return float(min(12.0, 2 * (0.5 / w + w / self.yaw_accel_radps2)))
        if self.kind == "slalom":
            return 1.5 * self.period_s
        if self.kind == "speed_steps":
            return self.step_s * len(self.speed_factors)
        return 0.0

    def drive_s(self) -> float:
        """Driving time (s) of a curved path."""
        return float(self.duration_s if self.duration_s is not None else self.default_duration_s())

    def yaw_target(self, t_s: np.ndarray) -> np.ndarray:
        """(N,) yaw-rate target (rad/s) at drive times ``t_s`` (N,) s, before the ramp."""
        t = np.asarray(t_s, np.float64)
        w, T = float(self.yaw_rate_radps), self.drive_s()
        inside = (t >= 0) & (t < T)
        if self.kind == "arc":
            out = np.full(t.shape, w)
        elif self.kind == "s_curve":
            out = np.where(t < T / 2, w, -w)
        elif self.kind == "slalom":
            out = w * np.sin(2 * np.pi * t / self.period_s)
        else:
            out = np.zeros(t.shape)
        return np.where(inside, out, 0.0)

    def speed_target(self, t_s: np.ndarray, speed_mps: float, vmax_mps: float) -> np.ndarray:
        """(N,) forward-speed target (m/s) at drive times ``t_s`` (N,) s: ``speed_mps`` while driving (the
        ``speed_steps`` levels for that kind, clamped to ``vmax_mps``), 0 outside."""
        t = np.asarray(t_s, np.float64)
        inside = (t >= 0) & (t < self.drive_s())
        if self.kind == "speed_steps":
            k = np.clip((t // self.step_s).astype(np.int64), 0, len(self.speed_factors) - 1)
            v = np.minimum(np.asarray(self.speed_factors)[k] * speed_mps, vmax_mps)
        else:
            v = np.full(t.shape, float(speed_mps))
        return np.where(inside, v, 0.0)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["speed_factors"] = list(self.speed_factors)
        d["duration_s"] = self.drive_s()
        return d


#: The curved part of the default training grid: arcs at four yaw rates up to the robot's limit (both senses),
#: two S-curves, two slaloms and speed steps; each keeps the board in view at 0.5, 1.0 and 1.5 m/s
#: (:func:`place_board`). ``stability-nav simulate --path curved`` records every one per terrain x speed x run.
CURVED_GRID: tuple[PathSpec, ...] = (
    PathSpec("arc", 0.15, duration_s=6.0),
    PathSpec("arc", 0.25),
    PathSpec("arc", -0.375),
    PathSpec("arc", -0.5),
    PathSpec("s_curve", 0.35),
    PathSpec("s_curve", -0.5),
    PathSpec("slalom", 0.3),
    PathSpec("slalom", 0.4, period_s=6.0),
    PathSpec("speed_steps"),
)


class YawRamp:
    """The yaw-rate command after the ramp: moves toward the target by at most ``accel * dt`` per step."""

    def __init__(self, accel_radps2: float, dt_s: float) -> None:
        self.step = float(accel_radps2) * float(dt_s)
        self.w = 0.0

    def __call__(self, target: float) -> float:
        self.w += min(max(float(target) - self.w, -self.step), self.step)
        return self.w


def plan(
    path: PathSpec, speed_mps: float, vmax_mps: float, accel_mps2: float, dt_s: float = PLAN_DT_S
) -> dict[str, np.ndarray]:
    """The kinematic path from the origin facing +x: commands with their ramps, integrated (unicycle).

    Returns:
        ``{"t", "v", "w", "x", "y", "yaw"}``, each (N,), over the drive and the stop after it (s, m/s, rad/s,
        m, m, rad).
    """
    T = path.drive_s()
    t = np.arange(0.0, T + 2 * vmax_mps / accel_mps2 + dt_s, dt_s)
    v_target = path.speed_target(t, speed_mps, vmax_mps)
    w_target = path.yaw_target(t)
    ramp = YawRamp(path.yaw_accel_radps2, dt_s)
    v, w = np.zeros_like(t), np.zeros_like(t)
    vi = 0.0
    for k in range(len(t)):
        vi += min(max(v_target[k] - vi, -accel_mps2 * dt_s), accel_mps2 * dt_s)
        v[k], w[k] = vi, ramp(w_target[k])
    yaw = np.concatenate([[0.0], np.cumsum(w[:-1] * dt_s)])
    x = np.concatenate([[0.0], np.cumsum(v[:-1] * np.cos(yaw[:-1]) * dt_s)])
    y = np.concatenate([[0.0], np.cumsum(v[:-1] * np.sin(yaw[:-1]) * dt_s)])
    return {"t": t, "v": v, "w": w, "x": x, "y": y, "yaw": yaw}


@dataclass(frozen=True)
class BoardPlacement:
    """Where the board of a curved trial stands.

    Attributes:
        x_m, y_m: Board centre on the ground (m, world frame, start at the origin facing +x).
        yaw_rad: Board yaw (rad): it faces ``yaw + pi``, toward a robot looking along ``yaw``.
        margin_deg: Smallest horizontal margin between the board's edge and the image border over the path
            (deg, planned).
        distance_range_m: Nearest and farthest camera-to-board distance over the path (m, planned).
    """

    x_m: float
    y_m: float
    yaw_rad: float
    margin_deg: float
    distance_range_m: tuple[float, float]


#: Field-of-view margin (deg) :func:`place_board` keeps where it can: the board's edge at least this far inside
#: the image border over the whole planned path, for the robot's deviations from it.
MIN_MARGIN_DEG = 8.0


def _margins(
    bx: np.ndarray,
    by: np.ndarray,
    cam: np.ndarray,
    yaw: np.ndarray,
    centroid: np.ndarray,
    half_fov: float,
    half_b: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per candidate (C,): smallest field-of-view margin (rad), largest incidence (rad), nearest and farthest
    distance (m)."""
    dx = bx[:, None] - cam[None, :, 0]
    dy = by[:, None] - cam[None, :, 1]
    dist = np.hypot(dx, dy)
    bearing = np.angle(np.exp(1j * (np.arctan2(dy, dx) - yaw[None, :])))
    margin = half_fov - np.abs(bearing) - np.arctan2(half_b, dist)
    normal = np.arctan2(centroid[1] - by, centroid[0] - bx)  # the board faces the path's centroid
    incidence = np.abs(np.angle(np.exp(1j * (np.arctan2(-dy, -dx) - normal[:, None]))))
    return margin.min(axis=1), incidence.max(axis=1), dist.min(axis=1), dist.max(axis=1)


def place_board(
    planned: dict[str, np.ndarray],
    *,
    camera_forward_m: float,
    half_fov_rad: float,
    board_m: float,
    min_distance_m: float,
    grid_m: float = 0.25,
    reach_m: float = 6.0,
) -> BoardPlacement:
    """The board position that stays deepest inside the camera's view along ``planned`` (see the module
    docstring).

    Args:
        planned: :func:`plan`'s result.
        camera_forward_m: Camera position ahead of ``base_link`` (m).
        half_fov_rad: Half the horizontal field of view (rad).
        board_m: Board side (m).
        min_distance_m: Least camera-to-board distance along the path (m).
        grid_m: Candidate spacing (m).
        reach_m: Candidates reach this far beyond the path's bounding box (m).

    Raises:
        ConfigError: No candidate keeps the board in view over the whole path.
    """
    yaw = planned["yaw"]
    cam = np.column_stack([planned["x"], planned["y"]]) + camera_forward_m * np.column_stack([np.cos(yaw), np.sin(yaw)])
    lo, hi = cam.min(axis=0) - reach_m, cam.max(axis=0) + reach_m
    lo, hi = np.floor(lo / grid_m) * grid_m, np.ceil(hi / grid_m) * grid_m  # on multiples of grid_m: y = 0 is one
    gx, gy = np.meshgrid(np.arange(lo[0], hi[0], grid_m), np.arange(lo[1], hi[1], grid_m), indexing="ij")
    bx, by = gx.ravel(), gy.ravel()
    centroid = cam.mean(axis=0)
    margin, incidence, near, far = _margins(bx, by, cam, yaw, centroid, half_fov_rad, board_m / 2)
    ok = (near >= min_distance_m) & (incidence <= np.radians(MAX_INCIDENCE_DEG)) & (margin > 0)
    inside = ok & (margin >= np.radians(MIN_MARGIN_DEG))
    # nearest (largest in the image) among those with the margin; else the widest margin there is
    offset = 1e-3 * np.abs(by - centroid[1])  # ties: nearest the path's centre line
    best = (
        int(np.argmin(np.where(inside, far + offset, np.inf)))
        if inside.any()
        else int(np.argmax(np.where(ok, margin, -1)))
    )
    if not ok[best]:
        turn = np.degrees(yaw.max() - yaw.min())
        raise ConfigError(
            f"No board position keeps the marker in view along this path (heading changes by {turn:.0f} deg, "
            f"field of view {np.degrees(2 * half_fov_rad):.0f} deg); shorten --duration or lower --yaw-rate."
        )
    x, y = float(bx[best]), float(by[best])
    d = np.hypot(cam[:, 0] - x, cam[:, 1] - y)
    facing = float(np.arctan2(centroid[1] - y, centroid[0] - x))
    return BoardPlacement(
        x_m=x,
        y_m=y,
        yaw_rad=float(np.angle(np.exp(1j * (facing + np.pi)))),
        margin_deg=float(np.degrees(margin[best])),
        distance_range_m=(float(d.min()), float(d.max())),
    )


__all__ = [
    "CURVED_GRID",
    "MAX_INCIDENCE_DEG",
    "MIN_MARGIN_DEG",
    "PATH_KINDS",
    "BoardPlacement",
    "PathSpec",
    "YawRamp",
    "place_board",
    "plan",
]
