"""Body velocity of a recording on its IMU stamps: the ``vx, vy`` channels of a window (paper Sec. IV-C).


Velocity sources (``velocity_source``):

* ``"gps"`` (the paper's): NavSatFix -> local ENU metres (:func:`stability_nav.geo.gps_to_enu` around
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
  reported in ````Windows.yaw_offset_rad````.
* ``"odom"``: the odometry twist (already body frame), linearly interpolated onto the IMU stamps.
* ``"wheel"``: ``Recording.velocity`` (body-frame ``(vx, vy)``, e.g. from wheel speeds), interpolated.

Odometry and wheel velocities are only interpolated between samples at most ``max_gap_s`` apart.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Protocol

import numpy as np
from scipy.ndimage import uniform_filter1d
from scipy.signal import savgol_filter

from stability_nav.errors import ConfigError, RecordingError
from stability_nav.geo import gps_to_enu
from stability_nav.io.trial_meta import TrialMeta
from stability_nav.recording import GpsStream, Recording
from stability_nav.topics import unread_topic_hint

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
            raise ConfigError(f"GpsVelocityConfig.smooth_s must be > 0 s, got {self.smooth_s!r}; use e.g. 1.0.")
        if not 1 <= self.polyorder <= 4:
            raise ConfigError(f"GpsVelocityConfig.polyorder must lie in [1, 4], got {self.polyorder!r}; use 2.")
        if not self.max_gap_s > 0:
            raise ConfigError(f"GpsVelocityConfig.max_gap_s must be > 0 s, got {self.max_gap_s!r}; use e.g. 1.0.")


class VelocitySettings(Protocol):
    """What the velocity sources read from :class:`~stability_nav.estimator.labels.windows.WindowConfig`."""

    max_gap_s: float
    gps: GpsVelocityConfig


@dataclass(frozen=True)
class BodyVelocity:
    """Body velocity, yaw and position on the IMU stamps (what :func:`velocity_on_imu` returns)."""

    v: np.ndarray  # (M, 2) m/s, NaN where unknown
    yaw: np.ndarray  # (M,) rad, NaN where unknown
    yaw_source: str
    yaw_offset_rad: float
    xy: np.ndarray  # (M, 2) ENU position (m), NaN where unknown


# --------------------------------------------------------------------------------------------------------
# Small numeric helpers
# --------------------------------------------------------------------------------------------------------


def seconds_since(t_ns: np.ndarray, t0_ns: int) -> np.ndarray:
    """(N,) int64 ns -> (N,) float64 seconds since ``t0_ns`` (exact to well below 1 us over days)."""
    return (np.asarray(t_ns, dtype=np.int64) - np.int64(t0_ns)).astype(np.float64) * 1e-9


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
    for lo, hi in zip(np.r_[0, breaks], np.r_[breaks, len(t_s)], strict=True):  # loop over pieces, not samples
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


def _orientation_yaw(recording: Recording, t_s: np.ndarray, t0_ns: int, max_gap: float) -> tuple[np.ndarray, str]:
    """Yaw (rad) on the IMU stamps from the IMU orientation, else the odometry orientation (rule 1-2)."""
    q = recording.imu.orientation
    if q is not None and len(q) == len(t_s):
        norm = np.linalg.norm(q, axis=1)
        if np.all(np.abs(norm - 1.0) < 0.05):
            return np.unwrap(quat_yaw(q)), "imu"
    odom = recording.odom
    if odom is not None and len(odom.t_ns) >= 2:
        yaw = np.unwrap(quat_yaw(odom.orientation))
        return interp_bounded(seconds_since(odom.t_ns, t0_ns), yaw, t_s, max_gap), "odom"
    return np.full(len(t_s), np.nan), "none"


def _gps_track(recording: Recording, t_s: np.ndarray, t0_ns: int, cfg: GpsVelocityConfig) -> tuple:
    """GPS ENU position (M, 2), velocity (M, 2) and course (M,) on the IMU stamps (NaN off the track)."""
    gps = recording.gps
    ok = np.isfinite(gps.lat_deg) & np.isfinite(gps.lon_deg) & np.isfinite(gps.alt_m)
    gps = GpsStream(gps.t_ns[ok], gps.lat_deg[ok], gps.lon_deg[ok], gps.alt_m[ok])
    if len(gps.t_ns) < 2:
        nan2 = np.full((len(t_s), 2), np.nan)
        return nan2, nan2, np.full(len(t_s), np.nan)
    enu = gps_to_enu(gps, TrialMeta.of(recording.metadata).geodetic_origin)
    t_grid, pos, vel = gps_velocity_enu(seconds_since(gps.t_ns, t0_ns), enu, cfg)
    course = _course_over_ground(vel, cfg.course_min_speed_mps)
    track = [interp_bounded(t_grid, a, t_s, cfg.max_gap_s) for a in (pos, vel, course)]
    return tuple(track)


def _rotate_to_body(v_enu: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """(M, 2) ENU (ve, vn) -> body (vx, vy) with yaw (M,) rad."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.column_stack([c * v_enu[:, 0] + s * v_enu[:, 1], -s * v_enu[:, 0] + c * v_enu[:, 1]])


def _has_gps(recording: Recording) -> bool:
    return recording.gps is not None and len(recording.gps.t_ns) >= 2


#: Velocity source -> (what a recording without it lacks, the ``Topics`` stream that carries it or None).
_SOURCE_NEEDS: dict[str, tuple[str, str | None]] = {
    "gps": ("GPS fixes", "gps"),
    "odom": ("odometry", "odom"),
    "wheel": ("wheel velocity stream (a BorealTC CSV run has one)", None),
}


def usable_velocity_sources(recording: Recording) -> list[str]:
    """The velocity sources of :data:`VELOCITY_SOURCES` that ``recording`` has data for (two samples or more)."""
    have = {
        "gps": _has_gps(recording),
        "odom": recording.odom is not None and len(recording.odom.t_ns) >= 2,
        "wheel": recording.velocity is not None and len(recording.velocity.t_ns) >= 2,
    }
    return [s for s in VELOCITY_SOURCES if have[s]]


def missing_velocity_source(recording: Recording, source: str) -> RecordingError:
    """The error for a recording that lacks velocity source ``source``, with the fixes that exist.

    First the topic option that reads the stream when the bag has a topic of its type that was not read
    (``--odom-topic /jackal_velocity_controller/odom``), then the other velocity sources the recording has;
    only what would work is suggested.
    """
    what, stream = _SOURCE_NEEDS[source]
    topics = getattr(recording, "topics", {})
    hint = unread_topic_hint(topics, stream) if stream and getattr(recording, stream) is None else ""
    others = [s for s in usable_velocity_sources(recording) if s != source]
    use = " or ".join(f"velocity_source={s!r} (CLI --velocity-source {s})" for s in others)
    text = f"Recording {recording.source!r} has no {what}"
    if hint:
        return RecordingError(f"{text}: {hint}" + (f"; or use {use}." if use else "."))
    if use:
        return RecordingError(f"{text}; use {use} instead.")
    return RecordingError(
        f"{text}, and no other velocity source either (GPS fixes, odometry or wheel velocity for velocity_source "
        f"{', '.join(map(repr, VELOCITY_SOURCES))}); record one of them."
    )


def _gps_pose(recording: Recording, t_s: np.ndarray, t0_ns: int, cfg: VelocitySettings) -> tuple:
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


def _velocity_from_gps(recording: Recording, t_s: np.ndarray, t0_ns: int, cfg: VelocitySettings) -> BodyVelocity:
    """Body velocity from GNSS fixes rotated by the yaw rule of the module docstring."""
    if not _has_gps(recording):
        raise missing_velocity_source(recording, "gps")
    xy, v_enu, yaw, src, offset = _gps_pose(recording, t_s, t0_ns, cfg)
    return BodyVelocity(_rotate_to_body(v_enu, yaw), yaw, src, offset, xy)


def _pose_without_gps_velocity(recording: Recording, t_s: np.ndarray, t0_ns: int, cfg: VelocitySettings) -> tuple:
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
            seconds_since(recording.odom.t_ns, t0_ns), recording.odom.position[:, :2], t_s, cfg.max_gap_s
        )
    return xy, yaw, src, 0.0


def _velocity_from_odom(recording: Recording, t_s: np.ndarray, t0_ns: int, cfg: VelocitySettings) -> BodyVelocity:
    """Body velocity from the odometry twist (already in the body frame)."""
    odom = recording.odom
    if odom is None or len(odom.t_ns) < 2:
        raise missing_velocity_source(recording, "odom")
    v = interp_bounded(seconds_since(odom.t_ns, t0_ns), odom.linear[:, :2], t_s, cfg.max_gap_s)
    xy, yaw, src, offset = _pose_without_gps_velocity(recording, t_s, t0_ns, cfg)
    return BodyVelocity(v, yaw, src, offset, xy)


def _velocity_from_wheel(recording: Recording, t_s: np.ndarray, t0_ns: int, cfg: VelocitySettings) -> BodyVelocity:
    """Body velocity from ``Recording.velocity`` (wheel speeds)."""
    vel = recording.velocity
    if vel is None or len(vel.t_ns) < 2:
        raise missing_velocity_source(recording, "wheel")
    v = interp_bounded(seconds_since(vel.t_ns, t0_ns), vel.v_body[:, :2], t_s, cfg.max_gap_s)
    xy, yaw, src, offset = _pose_without_gps_velocity(recording, t_s, t0_ns, cfg)
    return BodyVelocity(v, yaw, src, offset, xy)


_VELOCITY_FNS: dict[str, Callable[[Recording, np.ndarray, int, VelocitySettings], BodyVelocity]] = {
    "gps": _velocity_from_gps,
    "odom": _velocity_from_odom,
    "wheel": _velocity_from_wheel,
}


def check_velocity_source(name: str) -> None:
    """Raise ConfigError for a velocity source other than :data:`VELOCITY_SOURCES`."""
    if name not in _VELOCITY_FNS:
        raise ConfigError(f"Unknown velocity_source {name!r}; valid: {', '.join(VELOCITY_SOURCES)}.")


def velocity_on_imu(
    recording: Recording, t_s: np.ndarray, t0_ns: int, cfg: VelocitySettings, velocity_source: str = "gps"
) -> BodyVelocity:
    """Body velocity (M, 2), yaw (M,) and ENU position (M, 2) on the IMU stamps ``t_s`` (M,) s since ``t0_ns``.

    Raises:
        ConfigError: unknown ``velocity_source``.
        RecordingError: the recording lacks the stream the source needs.
    """
    check_velocity_source(velocity_source)
    return _VELOCITY_FNS[velocity_source](recording, t_s, t0_ns, cfg)
