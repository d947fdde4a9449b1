"""Dataframes: fixed-length 8 x 200 windows of IMU + body velocity cut from a recording (paper Sec. IV-C).

The IMU is the reference clock. A window is ``WINDOW_SPEC.length`` (200) *consecutive* IMU samples; its time
span runs from its first to its last IMU stamp. Windows start every ``WindowConfig.stride`` samples (default
100 = 0.5 s, i.e. 50 % overlap). The recording's IMU must already run at ``WINDOW_SPEC.rate_hz`` (200 Hz);
other rates are refused (resample when reading the recording).

Channels (``WINDOW_SPEC.channels``): ``gyro_x, gyro_y, gyro_z`` (rad/s), ``accel_x, accel_y, accel_z``
(m/s^2, gravity included), ``vx, vy`` (m/s, body frame: x forward, y left).

Velocity sources (``velocity_source``):

* ``"gps"`` (the paper's): NavSatFix -> local ENU metres (``pymap3d.geodetic2enu`` around
  ``metadata["geodetic_origin"]`` when present, else the first fix). The track is split where fixes are more
  than ``GpsVelocityConfig.max_gap_s`` apart; each piece is resampled onto a uniform grid at its median fix
  interval and differentiated with a Savitzky-Golay filter (``polyorder`` 2) whose window spans
  ``smooth_s`` seconds (default 1.0 s = 11 fixes at 10 Hz; never fewer than 5 fixes, so 2.0 s at 2.5 Hz).
  The ENU velocity is linearly interpolated onto the IMU stamps, never extrapolated: IMU samples outside a
  piece get no velocity and windows containing them are dropped and counted (``"no_velocity"``). It is
  rotated into the body frame, ``vx = cos(yaw) ve + sin(yaw) vn``, ``vy = -sin(yaw) ve + cos(yaw) vn``, with
  the yaw chosen by this rule (first that applies):

  1. the IMU orientation quaternion (x, y, z, w), when present and of unit norm;
  2. else the odometry orientation, interpolated onto the IMU stamps;
  3. else the GPS course over ground ``atan2(vn, ve)``, held at its last value while the GPS speed is below
     ``course_min_speed_mps`` (``vy`` is then ~0 by construction).

  With ``align_heading`` (default) the offset between the orientation yaw (rules 1-2) and the course over
  ground is estimated and removed: the circular mean of ``yaw - course`` over the samples where the GPS speed
  exceeds ``align_min_speed_mps``, taken in a moving window of ``align_window_s`` (default 30 s; None: one
  constant offset for the whole recording). This fixes orientations whose yaw is not ENU (odometry frames,
  magnetic north) and slow yaw drift, while the orientation keeps the heading's fast changes (a
  complementary filter). It assumes the robot mostly drives forward, as in the paper's trials. Where no
  window holds a moving sample the last offset is held. The circular mean of the applied offset is
  reported in ``Windows.yaw_offset_rad``.
* ``"odom"``: the odometry twist (already body frame), linearly interpolated onto the IMU stamps.
* ``"wheel"``: ``Recording.velocity`` (body-frame ``(vx, vy)``, e.g. from wheel speeds), interpolated.

Odometry and wheel velocities are only interpolated between samples at most ``WindowConfig.max_gap_s`` apart.

Outliers (paper: "boot-up, stationary periods, or when the robot is aligning with the ArUco marker") are
flagged by :func:`find_outliers` with the rules of :class:`OutlierConfig`; it returns a mask and per-rule
counts, it never drops silently.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Callable

import numpy as np
import pymap3d
from numpy.lib.stride_tricks import sliding_window_view
from scipy.ndimage import uniform_filter1d
from scipy.signal import savgol_filter

from stability_nav.errors import ConfigError, DatasetError, RecordingError
from stability_nav.recording import GpsStream, Recording
from stability_nav.spec import WINDOW_SPEC

#: Velocity sources :func:`make_windows` accepts.
VELOCITY_SOURCES: tuple[str, ...] = ("gps", "odom", "wheel")

#: Reasons :func:`make_windows` drops a candidate window for (a window may have several).
DROP_REASONS: tuple[str, ...] = ("imu_gap", "non_finite", "no_velocity")


@dataclass(frozen=True)
class GpsVelocityConfig:
    """How body velocity is derived from GNSS fixes.

    Attributes:
        smooth_s: Savitzky-Golay window length (s); rounded to an odd number of fixes, at least 5.
        polyorder: Savitzky-Golay polynomial order.
        max_gap_s: Fixes further apart than this (s) split the track; no velocity is given across the gap.
        course_min_speed_mps: Below this GPS speed (m/s) the course over ground is held at its last value.
        align_heading: Remove the offset between the orientation yaw and the course over ground.
        align_min_speed_mps: GPS speed (m/s) above which samples enter the heading-offset estimate.
        align_window_s: Moving window (s) of the heading-offset estimate; None for one constant offset.
    """

    smooth_s: float = 1.0
    polyorder: int = 2
    max_gap_s: float = 1.0
    course_min_speed_mps: float = 0.2
    align_heading: bool = True
    align_min_speed_mps: float = 0.3
    align_window_s: float | None = 30.0

    def __post_init__(self) -> None:
        if not self.smooth_s > 0:
            raise ConfigError(
                f"GpsVelocityConfig.smooth_s must be > 0 s, got {self.smooth_s!r}; use e.g. 1.0."
            )
        if not 1 <= self.polyorder <= 4:
            raise ConfigError(
                f"GpsVelocityConfig.polyorder must lie in [1, 4], got {self.polyorder!r}; use 2."
            )
        if not self.max_gap_s > 0:
            raise ConfigError(
                f"GpsVelocityConfig.max_gap_s must be > 0 s, got {self.max_gap_s!r}; use e.g. 1.0."
            )


@dataclass(frozen=True)
class WindowConfig:
    """How windows are cut. The window shape itself is :data:`stability_nav.spec.WINDOW_SPEC`.

    Attributes:
        stride: Samples between window starts (default 100 = 0.5 s at 200 Hz).
        rate_tol: Relative tolerance of the IMU's median rate against ``WINDOW_SPEC.rate_hz``; a window whose
            first-to-last span exceeds the nominal ``(length - 1) / rate_hz`` by more than this fraction
            contains an IMU dropout and is dropped (``"imu_gap"``).
        max_gap_s: Odometry / wheel samples further apart than this (s) are not interpolated between.
        gps: GPS velocity settings.
    """

    stride: int = 100
    rate_tol: float = 0.05
    max_gap_s: float = 0.5
    gps: GpsVelocityConfig = field(default_factory=GpsVelocityConfig)

    def __post_init__(self) -> None:
        if not (isinstance(self.stride, (int, np.integer)) and self.stride >= 1):
            raise ConfigError(f"WindowConfig.stride must be an integer >= 1 sample, got {self.stride!r}.")
        if not 0 < self.rate_tol < 1:
            raise ConfigError(
                f"WindowConfig.rate_tol must lie in (0, 1), got {self.rate_tol!r}; use e.g. 0.05."
            )


@dataclass(frozen=True)
class OutlierConfig:
    """Outlier rules (paper Sec. IV-C). Set a threshold to ``None`` to disable its rule.

    Attributes:
        boot_s: ``"boot"``: windows starting less than this many seconds after the first IMU sample.
        min_speed_mps: ``"stationary"``: windows whose mean planar speed ``|v|`` is below this (m/s).
        max_yaw_rate_radps: ``"alignment"``: windows whose ``|mean gyro_z|`` exceeds this (rad/s).
        max_heading_change_rad: ``"alignment"``: windows whose heading changes by more than this (rad)
            from first to last sample.
    """

    boot_s: float | None = 1.0
    min_speed_mps: float | None = 0.2
    max_yaw_rate_radps: float | None = 0.25
    max_heading_change_rad: float | None = 0.3

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if value is not None and not value >= 0:
                raise ConfigError(f"OutlierConfig.{f.name} must be >= 0 or None, got {value!r}.")


@dataclass(frozen=True)
class Windows:
    """Dataframes cut from one recording, with per-window quantities for the outlier rules.

    Attributes:
        X: (N, 8, 200) float32 dataframes, channels in ``WINDOW_SPEC.channels`` order.
        t_start_ns, t_end_ns: (N,) int64 first / last IMU stamp of each window (ns).
        pose: (N, 3) pose at window start: x, y in the local ENU frame (m; from GPS, else odometry, else
            NaN) and yaw (rad, ENU, counter-clockwise from east; NaN when no yaw source exists).
        speed: (N,) mean body vx (m/s).
        speed_abs: (N,) mean planar speed ``sqrt(vx^2 + vy^2)`` (m/s).
        yaw_rate: (N,) mean gyro_z (rad/s).
        heading_change: (N,) heading change first to last sample (rad): from the yaw when known, else the
            integrated gyro_z.
        imu_t0_ns: First IMU stamp of the recording (ns).
        velocity_source: ``"gps"``, ``"odom"`` or ``"wheel"``.
        yaw_source: ``"imu"``, ``"odom"``, ``"gps_course"`` or ``"none"``.
        yaw_offset_rad: Circular mean of the heading offset removed from the orientation yaw (rad; 0 when
            not aligned).
        n_candidates: Windows that fit in the recording before any drop.
        dropped: Candidate windows dropped per reason of :data:`DROP_REASONS` (a window may have several).
        source: Where the recording came from.
    """

    X: np.ndarray
    t_start_ns: np.ndarray
    t_end_ns: np.ndarray
    pose: np.ndarray
    speed: np.ndarray
    speed_abs: np.ndarray
    yaw_rate: np.ndarray
    heading_change: np.ndarray
    imu_t0_ns: int
    velocity_source: str
    yaw_source: str
    yaw_offset_rad: float
    n_candidates: int
    dropped: dict[str, int]
    source: str = ""

    def __len__(self) -> int:
        return int(self.X.shape[0])

    def subset(self, mask: np.ndarray) -> Windows:
        """Return the windows selected by a boolean mask or an index array (drop counts are kept)."""
        per_window = (
            "X",
            "t_start_ns",
            "t_end_ns",
            "pose",
            "speed",
            "speed_abs",
            "yaw_rate",
            "heading_change",
        )
        kw = {f.name: getattr(self, f.name) for f in fields(self)}
        kw.update({name: getattr(self, name)[mask] for name in per_window})
        return Windows(**kw)


@dataclass(frozen=True)
class OutlierReport:
    """Result of :func:`find_outliers`.

    Attributes:
        keep: (N,) bool, True for windows no rule flags.
        counts: Windows each rule flags (``"boot"``, ``"stationary"``, ``"alignment"``); a window may be
            flagged by several rules, so the counts may sum to more than ``n_dropped``.
    """

    keep: np.ndarray
    counts: dict[str, int]

    @property
    def n_total(self) -> int:
        return int(self.keep.size)

    @property
    def n_kept(self) -> int:
        return int(self.keep.sum())

    @property
    def n_dropped(self) -> int:
        return self.n_total - self.n_kept

    def summary(self) -> str:
        """One line: ``kept 12/20 (boot 2, stationary 6, alignment 1)``."""
        rules = ", ".join(f"{k} {v}" for k, v in self.counts.items())
        return f"kept {self.n_kept}/{self.n_total} ({rules})"


@dataclass(frozen=True)
class _BodyVelocity:
    """Body velocity and yaw on the IMU stamps (internal)."""

    v: np.ndarray  # (M, 2) m/s, NaN where unknown
    yaw: np.ndarray  # (M,) rad, NaN where unknown
    yaw_source: str
    yaw_offset_rad: float
    xy: np.ndarray  # (M, 2) ENU position (m), NaN where unknown


# --------------------------------------------------------------------------------------------------------
# Small numeric helpers
# --------------------------------------------------------------------------------------------------------


def _seconds(t_ns: np.ndarray, t0_ns: int) -> np.ndarray:
    """(N,) int64 ns -> (N,) float64 seconds since ``t0_ns`` (exact to well below 1 us over days)."""
    return (np.asarray(t_ns, dtype=np.int64) - np.int64(t0_ns)).astype(np.float64) * 1e-9


def _wrap(angle: np.ndarray) -> np.ndarray:
    """Wrap angles (rad) to [-pi, pi)."""
    return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi


def quat_yaw(q_xyzw: np.ndarray) -> np.ndarray:
    """Yaw (rad) of (N, 4) quaternions (x, y, z, w): rotation about z, counter-clockwise from the x axis."""
    x, y, z, w = np.asarray(q_xyzw, dtype=np.float64).T
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def interp_bounded(t_src: np.ndarray, values: np.ndarray, t_dst: np.ndarray, max_gap: float) -> np.ndarray:
    """Linear interpolation that never extrapolates nor bridges gaps.

    Args:
        t_src: (K,) increasing source times (s).
        values: (K,) or (K, D) source values.
        t_dst: (M,) query times (s).
        max_gap: Largest source interval (s) to interpolate across.

    Returns:
        (M,) or (M, D) float64 values; NaN outside ``[t_src[0], t_src[-1]]`` and inside larger gaps.
    """
    vals = np.asarray(values, dtype=np.float64)
    flat = vals.reshape(len(t_src), -1)
    out = np.full((len(t_dst), flat.shape[1]), np.nan)
    if len(t_src) >= 2:
        hi = np.clip(np.searchsorted(t_src, t_dst, side="right"), 1, len(t_src) - 1)
        lo = hi - 1
        span = t_src[hi] - t_src[lo]
        exact = (t_dst == t_src[lo]) | (t_dst == t_src[hi])
        ok = (t_dst >= t_src[0]) & (t_dst <= t_src[-1]) & (((span <= max_gap) & (span > 0)) | exact)
        w = np.where(ok, (t_dst - t_src[lo]) / np.where(span > 0, span, 1.0), 0.0)[:, None]
        out[ok] = ((1 - w) * flat[lo] + w * flat[hi])[ok]
    elif len(t_src) == 1:
        out[t_dst == t_src[0]] = flat[0]
    return out.reshape((len(t_dst),) + vals.shape[1:])


def _window_sums(flags: np.ndarray, starts: np.ndarray, length: int) -> np.ndarray:
    """Number of True ``flags`` in each window ``[s, s + length)`` (prefix sums, no loop)."""
    c = np.concatenate([[0], np.cumsum(flags, dtype=np.int64)])
    return c[starts + length] - c[starts]


def _forward_fill(values: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Replace invalid entries by the last valid one before them (the first valid one for leading ones)."""
    if not valid.any():
        return np.full_like(values, np.nan, dtype=np.float64)
    idx = np.where(valid, np.arange(len(values)), 0)
    idx = np.maximum.accumulate(idx)
    first = int(np.argmax(valid))
    idx[:first] = first
    return values[idx]


# --------------------------------------------------------------------------------------------------------
# GPS
# --------------------------------------------------------------------------------------------------------


def gps_to_enu(gps: GpsStream, origin: dict | None = None) -> np.ndarray:
    """Convert fixes to local ENU coordinates.

    Args:
        gps: The fixes.
        origin: ``{"lat_deg", "lon_deg", "alt_m"}``; default the first fix.

    Returns:
        (K, 3) east, north, up (m).
    """
    if origin is None:
        origin = {"lat_deg": gps.lat_deg[0], "lon_deg": gps.lon_deg[0], "alt_m": gps.alt_m[0]}
    try:
        lat0, lon0, alt0 = float(origin["lat_deg"]), float(origin["lon_deg"]), float(origin.get("alt_m", 0.0))
    except (KeyError, TypeError, ValueError) as err:
        raise RecordingError(
            f"metadata['geodetic_origin'] {origin!r} is malformed; "
            "it needs numeric 'lat_deg', 'lon_deg', 'alt_m'."
        ) from err
    e, n, u = pymap3d.geodetic2enu(
        np.asarray(gps.lat_deg, float),
        np.asarray(gps.lon_deg, float),
        np.asarray(gps.alt_m, float),
        lat0,
        lon0,
        alt0,
    )
    return np.column_stack([e, n, u])


def _savgol_length(dt: float, cfg: GpsVelocityConfig) -> int:
    """Odd Savitzky-Golay window (samples) spanning about ``cfg.smooth_s`` at interval ``dt`` (s)."""
    n = max(int(round(cfg.smooth_s / dt)), cfg.polyorder + 2, 5)
    return n + 1 - n % 2


def gps_velocity_enu(
    t_s: np.ndarray, enu: np.ndarray, cfg: GpsVelocityConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Smoothed ENU position and velocity on a uniform grid per gap-free piece of the track.

    Args:
        t_s: (K,) fix times (s), increasing.
        enu: (K, 3) ENU positions (m).
        cfg: Smoothing settings.

    Returns:
        ``(t_grid (G,) s, pos (G, 2) m, vel (G, 2) m/s)`` (east, north). Consecutive grid points of
        different pieces are more than ``cfg.max_gap_s`` apart, so :func:`interp_bounded` with that gap never
        bridges pieces. Pieces too short for the filter are left out.
    """
    breaks = np.flatnonzero(np.diff(t_s) > cfg.max_gap_s) + 1
    t_out, p_out, v_out = [], [], []
    for lo, hi in zip(
        np.r_[0, breaks], np.r_[breaks, len(t_s)], strict=True
    ):  # loop over pieces, not samples
        ts, xy = t_s[lo:hi], enu[lo:hi, :2]
        if len(ts) < 2:
            continue
        n_grid = int(round((ts[-1] - ts[0]) / float(np.median(np.diff(ts))))) + 1
        grid = np.linspace(ts[0], ts[-1], n_grid)  # spans the piece exactly, step ~ the median fix interval
        dt = float(grid[1] - grid[0])
        n_win = _savgol_length(dt, cfg)
        if n_grid < n_win:
            continue
        pos = np.column_stack([np.interp(grid, ts, xy[:, k]) for k in range(2)])
        t_out.append(grid)
        p_out.append(savgol_filter(pos, n_win, cfg.polyorder, axis=0, mode="interp"))
        v_out.append(savgol_filter(pos, n_win, cfg.polyorder, deriv=1, delta=dt, axis=0, mode="interp"))
    if not t_out:
        return np.zeros(0), np.zeros((0, 2)), np.zeros((0, 2))
    return np.concatenate(t_out), np.concatenate(p_out), np.concatenate(v_out)


def _course_over_ground(vel: np.ndarray, min_speed: float) -> np.ndarray:
    """(G,) unwrapped course ``atan2(vn, ve)`` (rad), held where the speed is below ``min_speed``."""
    course = np.arctan2(vel[:, 1], vel[:, 0])
    moving = np.hypot(vel[:, 0], vel[:, 1]) >= min_speed
    return np.unwrap(_forward_fill(course, moving)) if moving.any() else np.full(len(vel), np.nan)


def _heading_offset(
    yaw: np.ndarray, course: np.ndarray, gps_speed: np.ndarray, cfg: GpsVelocityConfig, rate_hz: float
) -> np.ndarray:
    """(M,) offset ``yaw - course`` (rad): circular mean over moving samples, constant or in a moving window.

    Samples are the IMU's (uniform at ``rate_hz``). All zeros when no sample moves faster than
    ``cfg.align_min_speed_mps``.
    """
    ok = np.isfinite(yaw) & np.isfinite(course) & (gps_speed > cfg.align_min_speed_mps)
    if not ok.any():
        return np.zeros(len(yaw))
    unit = np.where(ok, np.exp(1j * np.where(ok, yaw - course, 0.0)), 0.0)
    if cfg.align_window_s is None:
        return np.full(len(yaw), float(np.angle(unit.sum())))
    size = max(1, int(round(cfg.align_window_s * rate_hz)))
    re, im = (uniform_filter1d(part, size, mode="constant") for part in (unit.real, unit.imag))
    weight = uniform_filter1d(ok.astype(np.float64), size, mode="constant")
    return _forward_fill(np.arctan2(im, re), weight > 0.5 / size)


# --------------------------------------------------------------------------------------------------------
# Yaw and velocity on the IMU clock
# --------------------------------------------------------------------------------------------------------


def _orientation_yaw(
    recording: Recording, t_s: np.ndarray, t0_ns: int, max_gap: float
) -> tuple[np.ndarray, str]:
    """Yaw (rad) on the IMU stamps from the IMU orientation, else the odometry orientation (rule 1-2)."""
    q = recording.imu.orientation
    if q is not None and len(q) == len(t_s):
        norm = np.linalg.norm(q, axis=1)
        if np.all(np.abs(norm - 1.0) < 0.05):
            return np.unwrap(quat_yaw(q)), "imu"
    odom = recording.odom
    if odom is not None and len(odom.t_ns) >= 2:
        yaw = np.unwrap(quat_yaw(odom.orientation))
        return interp_bounded(_seconds(odom.t_ns, t0_ns), yaw, t_s, max_gap), "odom"
    return np.full(len(t_s), np.nan), "none"


def _gps_track(recording: Recording, t_s: np.ndarray, t0_ns: int, cfg: GpsVelocityConfig) -> tuple:
    """GPS ENU position (M, 2), velocity (M, 2) and course (M,) on the IMU stamps (NaN off the track)."""
    gps = recording.gps
    ok = np.isfinite(gps.lat_deg) & np.isfinite(gps.lon_deg) & np.isfinite(gps.alt_m)
    gps = GpsStream(gps.t_ns[ok], gps.lat_deg[ok], gps.lon_deg[ok], gps.alt_m[ok])
    if len(gps.t_ns) < 2:
        nan2 = np.full((len(t_s), 2), np.nan)
        return nan2, nan2, np.full(len(t_s), np.nan)
    enu = gps_to_enu(gps, recording.metadata.get("geodetic_origin"))
    t_grid, pos, vel = gps_velocity_enu(_seconds(gps.t_ns, t0_ns), enu, cfg)
    course = _course_over_ground(vel, cfg.course_min_speed_mps)
    track = [interp_bounded(t_grid, a, t_s, cfg.max_gap_s) for a in (pos, vel, course)]
    return tuple(track)


def _rotate_to_body(v_enu: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """(M, 2) ENU (ve, vn) -> body (vx, vy) with yaw (M,) rad."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.column_stack([c * v_enu[:, 0] + s * v_enu[:, 1], -s * v_enu[:, 0] + c * v_enu[:, 1]])


def _has_gps(recording: Recording) -> bool:
    return recording.gps is not None and len(recording.gps.t_ns) >= 2


def _gps_pose(recording: Recording, t_s: np.ndarray, t0_ns: int, cfg: WindowConfig) -> tuple:
    """GPS position (M, 2), ENU velocity (M, 2), yaw (M,), yaw source and heading offset on the IMU stamps.

    The yaw follows the rule of the module docstring (orientation, aligned to the course over ground when
    ``cfg.gps.align_heading``; else the course itself).
    """
    xy, v_enu, course = _gps_track(recording, t_s, t0_ns, cfg.gps)
    yaw, src = _orientation_yaw(recording, t_s, t0_ns, cfg.max_gap_s)
    offset = 0.0
    if src == "none":
        yaw, src = course, "gps_course"
    elif cfg.gps.align_heading:
        speed = np.hypot(v_enu[:, 0], v_enu[:, 1])
        offsets = _heading_offset(yaw, course, speed, cfg.gps, recording.imu.rate_hz)
        yaw = yaw - offsets
        offset = float(np.angle(np.exp(1j * offsets).mean()))
    return xy, v_enu, yaw, src, offset


def _velocity_from_gps(recording: Recording, t_s: np.ndarray, t0_ns: int, cfg: WindowConfig) -> _BodyVelocity:
    """Body velocity from GNSS fixes rotated by the yaw rule of the module docstring."""
    if not _has_gps(recording):
        raise RecordingError(
            f"Recording {recording.source!r} has no GPS fixes; use velocity_source='odom' or 'wheel' instead."
        )
    xy, v_enu, yaw, src, offset = _gps_pose(recording, t_s, t0_ns, cfg)
    return _BodyVelocity(_rotate_to_body(v_enu, yaw), yaw, src, offset, xy)


def _pose_without_gps_velocity(recording: Recording, t_s: np.ndarray, t0_ns: int, cfg: WindowConfig) -> tuple:
    """Position (M, 2), yaw (M,), yaw source and offset for the odom / wheel sources.

    Position and yaw come from the GPS track when there is one (as for ``"gps"``), else the odometry pose,
    else NaN (the yaw then from the IMU orientation when present).
    """
    if _has_gps(recording):
        xy, _, yaw, src, offset = _gps_pose(recording, t_s, t0_ns, cfg)
        return xy, yaw, src, offset
    yaw, src = _orientation_yaw(recording, t_s, t0_ns, cfg.max_gap_s)
    xy = np.full((len(t_s), 2), np.nan)
    if recording.odom is not None and len(recording.odom.t_ns) >= 2:
        xy = interp_bounded(
            _seconds(recording.odom.t_ns, t0_ns), recording.odom.position[:, :2], t_s, cfg.max_gap_s
        )
    return xy, yaw, src, 0.0


def _velocity_from_odom(
    recording: Recording, t_s: np.ndarray, t0_ns: int, cfg: WindowConfig
) -> _BodyVelocity:
    """Body velocity from the odometry twist (already in the body frame)."""
    odom = recording.odom
    if odom is None or len(odom.t_ns) < 2:
        raise RecordingError(
            f"Recording {recording.source!r} has no odometry; use velocity_source='gps' or 'wheel' instead."
        )
    v = interp_bounded(_seconds(odom.t_ns, t0_ns), odom.linear[:, :2], t_s, cfg.max_gap_s)
    xy, yaw, src, offset = _pose_without_gps_velocity(recording, t_s, t0_ns, cfg)
    return _BodyVelocity(v, yaw, src, offset, xy)


def _velocity_from_wheel(
    recording: Recording, t_s: np.ndarray, t0_ns: int, cfg: WindowConfig
) -> _BodyVelocity:
    """Body velocity from ``Recording.velocity`` (wheel speeds)."""
    vel = recording.velocity
    if vel is None or len(vel.t_ns) < 2:
        raise RecordingError(
            f"Recording {recording.source!r} has no wheel velocity stream; "
            "use velocity_source='gps' or 'odom'."
        )
    v = interp_bounded(_seconds(vel.t_ns, t0_ns), vel.v_body[:, :2], t_s, cfg.max_gap_s)
    xy, yaw, src, offset = _pose_without_gps_velocity(recording, t_s, t0_ns, cfg)
    return _BodyVelocity(v, yaw, src, offset, xy)


_VELOCITY_FNS: dict[str, Callable[[Recording, np.ndarray, int, WindowConfig], _BodyVelocity]] = {
    "gps": _velocity_from_gps,
    "odom": _velocity_from_odom,
    "wheel": _velocity_from_wheel,
}


def body_velocity(
    recording: Recording, cfg: WindowConfig | None = None, velocity_source: str = "gps"
) -> tuple:
    """Body velocity on the IMU stamps, for inspection and for comparing sources.

    Returns:
        ``(v (M, 2) m/s, yaw (M,) rad, yaw_source)``; NaN where the source does not cover an IMU stamp.
    """
    cfg = cfg or WindowConfig()
    imu = _check_imu(recording)
    if velocity_source not in _VELOCITY_FNS:
        raise ConfigError(
            f"Unknown velocity_source {velocity_source!r}; valid: {', '.join(VELOCITY_SOURCES)}."
        )
    t0 = int(imu.t_ns[0])
    bv = _VELOCITY_FNS[velocity_source](recording, _seconds(imu.t_ns, t0), t0, cfg)
    return bv.v, bv.yaw, bv.yaw_source


# --------------------------------------------------------------------------------------------------------
# Windows
# --------------------------------------------------------------------------------------------------------


def _check_imu(recording: Recording, rate_tol: float = 0.05):
    """Return the recording's IMU stream, refusing a missing one or one not at ``WINDOW_SPEC.rate_hz``."""
    imu = recording.imu
    if imu is None or len(imu.t_ns) == 0:
        raise RecordingError(
            f"Recording {recording.source!r} has no IMU samples; dataframes need a 200 Hz IMU."
        )
    rate = imu.rate_hz
    if len(imu.t_ns) > 1 and abs(rate - WINDOW_SPEC.rate_hz) > rate_tol * WINDOW_SPEC.rate_hz:
        raise RecordingError(
            f"IMU of {recording.source!r} runs at {rate:.1f} Hz but dataframes need "
            f"{WINDOW_SPEC.rate_hz:g} Hz; "
            f"resample it to {WINDOW_SPEC.rate_hz:g} Hz when reading (--resample)."
        )
    return imu


def _window_starts(recording: Recording, n: int, stride: int) -> np.ndarray:
    """Start indices of all candidate windows; DatasetError when not even one fits."""
    length = WINDOW_SPEC.length
    if n < length:
        raise DatasetError(
            f"Recording {recording.source!r} has {n} IMU samples ({n / WINDOW_SPEC.rate_hz:.2f} s), "
            "fewer than one "
            f"window of {length}; use a recording at least {WINDOW_SPEC.duration_s:g} s long."
        )
    return np.arange(0, n - length + 1, stride)


def _drop_flags(
    t_ns: np.ndarray, data: np.ndarray, starts: np.ndarray, rate_tol: float
) -> dict[str, np.ndarray]:
    """Per-reason (W,) bool flags of candidate windows to drop."""
    length = WINDOW_SPEC.length
    span_s = (t_ns[starts + length - 1] - t_ns[starts]).astype(np.float64) * 1e-9
    nominal = (length - 1) / WINDOW_SPEC.rate_hz
    imu_bad = ~np.isfinite(data[:, :6]).all(axis=1)
    vel_bad = ~np.isfinite(data[:, 6:]).all(axis=1)
    return {
        "imu_gap": span_s > nominal * (1.0 + rate_tol),
        "non_finite": _window_sums(imu_bad, starts, length) > 0,
        "no_velocity": _window_sums(vel_bad, starts, length) > 0,
    }


def _empty_windows_error(recording: Recording, n: int, counts: dict[str, int]) -> DatasetError:
    detail = ", ".join(f"{k} {v}" for k, v in counts.items() if v)
    return DatasetError(
        f"No usable window in {recording.source!r}: all {n} candidate windows were dropped ({detail}); "
        "check that the velocity source covers the IMU time span and the IMU has no gaps or NaN."
    )


def make_windows(
    recording: Recording, cfg: WindowConfig | None = None, velocity_source: str = "gps"
) -> Windows:
    """Cut a recording into dataframes.

    Args:
        recording: Recording with a 200 Hz body-frame IMU and the chosen velocity source.
        cfg: Window settings (default :class:`WindowConfig`).
        velocity_source: ``"gps"``, ``"odom"`` or ``"wheel"`` (see the module docstring).

    Returns:
        The windows that passed the drop checks (IMU dropouts, NaN, velocity coverage), with counts of the
        dropped ones in ``Windows.dropped``. Outliers are not removed here: see :func:`find_outliers`.

    Raises:
        ConfigError: unknown ``velocity_source``.
        RecordingError: no IMU, IMU not at 200 Hz, or the velocity source is missing.
        DatasetError: the recording is shorter than one window, or every window was dropped.
    """
    cfg = cfg or WindowConfig()
    if velocity_source not in _VELOCITY_FNS:
        raise ConfigError(
            f"Unknown velocity_source {velocity_source!r}; valid: {', '.join(VELOCITY_SOURCES)}."
        )
    imu = _check_imu(recording, cfg.rate_tol)
    t_ns = np.asarray(imu.t_ns, dtype=np.int64)
    starts = _window_starts(recording, len(t_ns), cfg.stride)
    t0 = int(t_ns[0])
    t_s = _seconds(t_ns, t0)
    bv = _VELOCITY_FNS[velocity_source](recording, t_s, t0, cfg)
    data = np.column_stack([imu.gyro, imu.accel, bv.v]).astype(
        np.float64
    )  # (M, 8): channel order of CHANNELS
    flags = _drop_flags(t_ns, data, starts, cfg.rate_tol)
    counts = {k: int(v.sum()) for k, v in flags.items()}
    good = ~np.logical_or.reduce(list(flags.values()))
    if not good.any():
        raise _empty_windows_error(recording, len(starts), counts)
    kept = starts[good]
    return _assemble(recording, t_ns, t_s, data, bv, kept, velocity_source, len(starts), counts)


def _assemble(recording, t_ns, t_s, data, bv, starts, velocity_source, n_candidates, counts) -> Windows:
    """Build :class:`Windows` from the kept start indices (vectorised over windows)."""
    length = WINDOW_SPEC.length
    views = sliding_window_view(data, length, axis=0)  # (M - L + 1, 8, L), no copy
    X = np.ascontiguousarray(views[starts], dtype=np.float32)
    last = starts + length - 1
    yaw = bv.yaw
    gyro_turn = np.concatenate([[0.0], np.cumsum(0.5 * (data[1:, 2] + data[:-1, 2]) * np.diff(t_s))])
    heading = np.where(
        np.isfinite(yaw[starts]) & np.isfinite(yaw[last]),
        _wrap(yaw[last] - yaw[starts]),
        gyro_turn[last] - gyro_turn[starts],
    )
    pose = np.column_stack([bv.xy[starts], _wrap(yaw[starts])])
    vx, vy = X[:, 6, :].astype(np.float64), X[:, 7, :].astype(np.float64)
    return Windows(
        X=X,
        t_start_ns=t_ns[starts].copy(),
        t_end_ns=t_ns[last].copy(),
        pose=pose,
        speed=vx.mean(axis=1),
        speed_abs=np.hypot(vx, vy).mean(axis=1),
        yaw_rate=X[:, 2, :].mean(axis=1, dtype=np.float64),
        heading_change=heading,
        imu_t0_ns=int(t_ns[0]),
        velocity_source=velocity_source,
        yaw_source=bv.yaw_source,
        yaw_offset_rad=bv.yaw_offset_rad,
        n_candidates=int(n_candidates),
        dropped=counts,
        source=recording.source,
    )


# --------------------------------------------------------------------------------------------------------
# Outliers
# --------------------------------------------------------------------------------------------------------


def _rule_boot(w: Windows, cfg: OutlierConfig) -> np.ndarray:
    if cfg.boot_s is None:
        return np.zeros(len(w), bool)
    return (w.t_start_ns - w.imu_t0_ns).astype(np.float64) * 1e-9 < cfg.boot_s


def _rule_stationary(w: Windows, cfg: OutlierConfig) -> np.ndarray:
    if cfg.min_speed_mps is None:
        return np.zeros(len(w), bool)
    return w.speed_abs < cfg.min_speed_mps


def _rule_alignment(w: Windows, cfg: OutlierConfig) -> np.ndarray:
    flag = np.zeros(len(w), bool)
    if cfg.max_yaw_rate_radps is not None:
        flag |= np.abs(w.yaw_rate) > cfg.max_yaw_rate_radps
    if cfg.max_heading_change_rad is not None:
        flag |= np.abs(w.heading_change) > cfg.max_heading_change_rad
    return flag


#: Outlier rules by name, applied in this order.
OUTLIER_RULES: dict[str, Callable[[Windows, OutlierConfig], np.ndarray]] = {
    "boot": _rule_boot,
    "stationary": _rule_stationary,
    "alignment": _rule_alignment,
}


def find_outliers(windows: Windows, cfg: OutlierConfig | None = None) -> OutlierReport:
    """Flag boot-up, stationary and alignment windows (rules of :class:`OutlierConfig`).

    Args:
        windows: Windows of one recording.
        cfg: Thresholds (default :class:`OutlierConfig`).

    Returns:
        The keep mask (N,) and the number of windows each rule flags.
    """
    cfg = cfg or OutlierConfig()
    flags = {name: rule(windows, cfg) for name, rule in OUTLIER_RULES.items()}
    drop = np.logical_or.reduce(list(flags.values())) if len(windows) else np.zeros(0, bool)
    return OutlierReport(keep=~drop, counts={k: int(v.sum()) for k, v in flags.items()})
