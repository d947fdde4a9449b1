"""Windows: fixed-length 8 x 200 windows of IMU + body velocity cut from a recording (paper Sec. IV-C).

The IMU is the reference clock. A window is ``WINDOW_SPEC.length`` (200) *consecutive* IMU samples; its time
span runs from its first to its last IMU stamp. Windows start every ``WindowConfig.stride`` samples (default
100 = 0.5 s, i.e. 50 % overlap). The recording's IMU must already run at ``WINDOW_SPEC.rate_hz`` (200 Hz);
other rates are refused (resample when reading the recording).

Channels (``WINDOW_SPEC.channels``): ``gyro_x, gyro_y, gyro_z`` (rad/s), ``accel_x, accel_y, accel_z``
(m/s^2, gravity included), ``vx, vy`` (m/s, body frame: x forward, y left).
Channels 6-7, the body velocity, come from :mod:`~stability_nav.estimator.labels.velocity` (source
``velocity_source``: ``"gps"``, the paper's, ``"odom"`` or ``"wheel"``). Windows with an IMU dropout, NaN
samples or no velocity are dropped and counted per reason (:data:`DROP_REASONS`); outliers are flagged
separately by :func:`~stability_nav.estimator.labels.outliers.find_outliers`.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from stability_nav.errors import ConfigError, DatasetError, RecordingError
from stability_nav.estimator.labels.velocity import (
    GpsVelocityConfig,
    check_velocity_source,
    seconds_since,
    velocity_on_imu,
)
from stability_nav.recording import Recording
from stability_nav.spec import RATE_TOLERANCE, WINDOW_SPEC, WINDOW_STRIDE

#: Reasons :func:`make_windows` drops a candidate window for (a window may have several).
DROP_REASONS: tuple[str, ...] = ("imu_gap", "non_finite", "no_velocity")


@dataclass(frozen=True)
class WindowConfig:
    """How windows are cut. The window shape itself is :data:`stability_nav.spec.WINDOW_SPEC`.

    Attributes:
        stride: Samples between window starts (default :data:`~stability_nav.spec.WINDOW_STRIDE`, 100 = 0.5 s).
        rate_tol: Relative tolerance of the IMU's median rate against ``WINDOW_SPEC.rate_hz`` (default
            :data:`~stability_nav.spec.RATE_TOLERANCE`, 2 %, as the readers use); a window whose
            first-to-last span exceeds the nominal ``(length - 1) / rate_hz`` by more than this fraction
            contains an IMU dropout and is dropped (``"imu_gap"``).
        max_gap_s: Odometry / wheel samples further apart than this (s) are not interpolated between.
        gps: GPS velocity settings.
    """

    stride: int = WINDOW_STRIDE
    rate_tol: float = RATE_TOLERANCE
    max_gap_s: float = 0.5
    gps: GpsVelocityConfig = field(default_factory=GpsVelocityConfig)

    def __post_init__(self) -> None:
        if not (isinstance(self.stride, (int, np.integer)) and self.stride >= 1):
            raise ConfigError(f"WindowConfig.stride must be an integer >= 1 sample, got {self.stride!r}.")
        if not 0 < self.rate_tol < 1:
            raise ConfigError(
                f"WindowConfig.rate_tol must lie in (0, 1), got {self.rate_tol!r}; use e.g. {RATE_TOLERANCE}."
            )


@dataclass(frozen=True)
class Windows:
    """Dataframes cut from one recording, with per-window quantities for the outlier rules.

    Attributes:
        X: (N, 8, 200) float32 windows, channels in ``WINDOW_SPEC.channels`` order.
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


# --------------------------------------------------------------------------------------------------------
# Small numeric helpers
# --------------------------------------------------------------------------------------------------------


def _wrap(angle: np.ndarray) -> np.ndarray:
    """Wrap angles (rad) to [-pi, pi)."""
    return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi


def _window_sums(flags: np.ndarray, starts: np.ndarray, length: int) -> np.ndarray:
    """Number of True ``flags`` in each window ``[s, s + length)`` (prefix sums, no loop)."""
    c = np.concatenate([[0], np.cumsum(flags, dtype=np.int64)])
    return c[starts + length] - c[starts]


# --------------------------------------------------------------------------------------------------------
# Windows
# --------------------------------------------------------------------------------------------------------


def _check_imu(recording: Recording, rate_tol: float = RATE_TOLERANCE):
    """Return the recording's IMU stream, refusing a missing one or one not at ``WINDOW_SPEC.rate_hz``."""
    imu = recording.imu
    if imu is None or len(imu.t_ns) == 0:
        raise RecordingError(f"Recording {recording.source!r} has no IMU samples; windows need a 200 Hz IMU.")
    rate = imu.rate_hz
    if len(imu.t_ns) > 1 and abs(rate - WINDOW_SPEC.rate_hz) > rate_tol * WINDOW_SPEC.rate_hz:
        raise RecordingError(
            f"IMU of {recording.source!r} runs at {rate:.1f} Hz but windows need "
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


def _drop_flags(t_ns: np.ndarray, data: np.ndarray, starts: np.ndarray, rate_tol: float) -> dict[str, np.ndarray]:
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


def make_windows(recording: Recording, cfg: WindowConfig | None = None, velocity_source: str = "gps") -> Windows:
    """Cut a recording into windows.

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
    check_velocity_source(velocity_source)
    imu = _check_imu(recording, cfg.rate_tol)
    t_ns = np.asarray(imu.t_ns, dtype=np.int64)
    starts = _window_starts(recording, len(t_ns), cfg.stride)
    t0 = int(t_ns[0])
    t_s = seconds_since(t_ns, t0)
    bv = velocity_on_imu(recording, t_s, t0, cfg, velocity_source)
    data = np.column_stack([imu.gyro, imu.accel, bv.v]).astype(np.float64)  # (M, 8): channel order of CHANNELS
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


def body_velocity(recording: Recording, cfg: WindowConfig | None = None, velocity_source: str = "gps") -> tuple:
    """Body velocity on the IMU stamps, for inspection and for comparing sources.

    Returns:
        ``(v (M, 2) m/s, yaw (M,) rad, yaw_source)``; NaN where the source does not cover an IMU stamp.
    """
    cfg = cfg or WindowConfig()
    imu = _check_imu(recording)
    t0 = int(imu.t_ns[0])
    bv = velocity_on_imu(recording, seconds_since(imu.t_ns, t0), t0, cfg, velocity_source)
    return bv.v, bv.yaw, bv.yaw_source
