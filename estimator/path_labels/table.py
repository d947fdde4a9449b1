"""Per-window path labels of one drive: where the robot was, how fast, and what the estimator predicts.

:func:`label_drive` takes a :class:`~stability_nav.recording.Recording` (read from a bag / CSV run by
:func:`~stability_nav.io.readers.read_recording`, or made in memory by ``MemorySink().recording()`` for a
simulated drive), cuts it into the dataset's windows with
:func:`~stability_nav.estimator.labels.windows.make_windows` (same cutting, drops and body velocity), scores
every window with the estimator in batches and returns a :class:`PathLabels` table.

Pose convention. A window is 200 consecutive IMU samples; its instant is its **centre time**
``t_ns = (t_first + t_last) / 2`` (the mid-point of its first and last IMU stamps, 0.4975 s after the
first at 200 Hz), and its pose ``x, y, heading`` is the pose track linearly interpolated there (the heading
unwrapped before interpolating). ``speed`` is the window's mean planar body speed ``mean(sqrt(vx^2 + vy^2))``
(m/s) from the velocity source, ``instability`` the estimator's score in [0, 1].

Pose sources (``PathLabelConfig.pose_source``):

* ``"gps"``: the smoothed GNSS track of :mod:`~stability_nav.estimator.labels.velocity` (ENU metres around
  the recording's ``metadata["geodetic_origin"]``, else its first fix; or around ``origin`` when given, so
  several drives share one frame), heading by that module's yaw rule;
* ``"odom"``: the odometry position and orientation (the simulator's odometry is in its ENU world frame);
* ``"dead_reckoning"``: the body velocity rotated by the integrated ``gyro_z`` and integrated from (0, 0);
  only on request, for runs without any pose stream (BorealTC); drifts;
* ``"auto"`` (default): ``"gps"`` when the recording has fixes, else ``"odom"``; neither is an error.

``lat, lon`` are the ``x, y`` converted back to WGS-84 around the frame's origin (NaN in a frame without a
geodetic origin: odometry without trial metadata, dead reckoning). Windows whose centre lies outside the pose
track keep their row with NaN pose.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from stability_nav.errors import ConfigError, LabelError, ModelError, RecordingError
from stability_nav.estimator.labels.velocity import (
    VELOCITY_SOURCES,
    interp_bounded,
    quat_yaw,
    seconds_since,
    velocity_on_imu,
)
from stability_nav.estimator.labels.windows import WindowConfig, Windows, make_windows
from stability_nav.geo import Origin, enu_to_geodetic, geodetic_to_enu, parse_origin
from stability_nav.io.trial_meta import TrialMeta
from stability_nav.recording import Recording
from stability_nav.spec import WINDOW_SPEC, WINDOW_STRIDE
from stability_nav.topics import unread_topic_hint

#: Pose sources :class:`PathLabelConfig` accepts.
POSE_SOURCES: tuple[str, ...] = ("auto", "gps", "odom", "dead_reckoning")

#: Velocity sources of label-path (those of the window cutting).
PATH_VELOCITY_SOURCES: tuple[str, ...] = VELOCITY_SOURCES

#: Per-window columns: name -> printf format of the CSV. ``recording`` index of the drive in ``sources``,
#: ``t`` centre time (s, absolute: ``t_ns * 1e-9``), ``t_ns`` the same in integer ns, ``t_start_ns`` /
#: ``t_end_ns`` first and last IMU stamp, ``lat, lon`` (deg), ``x, y`` (m, ENU / odometry frame), ``heading``
#: (rad, counter-clockwise from +x = east, in [-pi, pi)), ``speed`` (m/s), ``instability`` in [0, 1],
#: ``c3`` raw window C3 (NaN where the camera gave no label), ``c3_norm`` = ``c3 / C3_max`` of the model.
COLUMNS: dict[str, str] = {
    "recording": "%d",
    "t": "%.6f",
    "t_ns": "%d",
    "t_start_ns": "%d",
    "t_end_ns": "%d",
    "lat": "%.9f",
    "lon": "%.9f",
    "x": "%.4f",
    "y": "%.4f",
    "heading": "%.5f",
    "speed": "%.4f",
    "instability": "%.6f",
    "c3": "%.6g",
    "c3_norm": "%.6g",
}

#: ``label_fn(recording, t_start_ns (N,), t_end_ns (N,)) -> (c3 (N,), coverage (N,))``, e.g. ``C3Labeller``.
C3Fn = Callable[[Recording, np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]


@dataclass(frozen=True)
class PathLabelConfig:
    """How a drive is labelled.

    Attributes:
        stride: IMU samples between window starts (default 100 = 0.5 s).
        velocity_source: Body velocity of the windows' ``vx, vy`` channels: ``"gps"``, ``"odom"`` or ``"wheel"``.
        pose_source: One of :data:`POSE_SOURCES` (see the module docstring).
        min_speed_mps: A drive whose fastest window is slower than this (m/s) ...
        min_travel_m: ... and whose pose never gets further than this (m) from its first pose never moved
            and is refused.
        track_rate_hz: Rate of the pose track kept for the grid footprints and the figure (Hz).
    """

    stride: int = WINDOW_STRIDE
    velocity_source: str = "gps"
    pose_source: str = "auto"
    min_speed_mps: float = 0.05
    min_travel_m: float = 0.5
    track_rate_hz: float = 20.0

    def __post_init__(self) -> None:
        WindowConfig(stride=self.stride)  # validates the stride
        if self.velocity_source not in PATH_VELOCITY_SOURCES:
            raise ConfigError(
                f"velocity source {self.velocity_source!r} is not known; use one of {', '.join(VELOCITY_SOURCES)}."
            )
        if self.pose_source not in POSE_SOURCES:
            raise ConfigError(f"pose source {self.pose_source!r} is not known; use one of {', '.join(POSE_SOURCES)}.")
        if not (self.track_rate_hz > 0 and np.isfinite(self.track_rate_hz)):
            raise ConfigError(f"track_rate_hz must be > 0 Hz, got {self.track_rate_hz!r}.")


@dataclass(frozen=True)
class PoseTrack:
    """A drive's pose track.

    Attributes:
        t_ns: (M,) int64 stamps (ns).
        xy: (M, 2) position (m), NaN where unknown.
        heading: (M,) unwrapped heading (rad), NaN where unknown.
    """

    t_ns: np.ndarray
    xy: np.ndarray
    heading: np.ndarray

    def at(self, t_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(xy (N, 2), heading (N,))`` linearly interpolated at ``t_ns`` (N,); NaN outside the track."""
        t0 = int(self.t_ns[0])
        src, dst = seconds_since(self.t_ns, t0), seconds_since(np.asarray(t_ns, np.int64), t0)
        gap = 4.0 * float(np.median(np.diff(src))) if len(src) > 1 else 0.0
        xy = interp_bounded(src, self.xy, dst, gap)
        heading = interp_bounded(src, self.heading, dst, gap)
        return xy, heading


@dataclass(frozen=True)
class PathLabels:
    """The per-window labels of one drive (see the module docstring for the pose convention).

    Attributes:
        columns: Column name (:data:`COLUMNS`) -> (N,) array.
        track: The pose track (at ``PathLabelConfig.track_rate_hz``) the poses were taken from.
        source: Where the recording came from.
        pose_source: ``"gps"``, ``"odom"`` or ``"dead_reckoning"``.
        origin: ``(lat, lon, alt)`` of the frame of ``x, y``, or None (no geodetic frame).
        velocity_source: The windows' velocity source.
        yaw_source: Where the heading came from (:class:`~stability_nav.estimator.labels.windows.Windows`).
        n_candidates: Windows that fit before drops; ``dropped``: dropped per reason.
        c3_note: Why there is no ``c3`` (no camera, marker not seen, ...), "" when there is.
    """

    columns: dict[str, np.ndarray]
    track: PoseTrack
    source: str
    pose_source: str
    origin: Origin | None
    velocity_source: str
    yaw_source: str
    n_candidates: int
    dropped: dict[str, int] = field(default_factory=dict)
    c3_note: str = ""

    def __len__(self) -> int:
        return len(self.columns["t_ns"])

    def summary(self) -> dict:
        """Counts and means for reports (JSON-ready)."""
        c = self.columns
        has_c3 = np.isfinite(c["c3"])
        return {
            "source": self.source,
            "windows": len(self),
            "candidates": self.n_candidates,
            "dropped": dict(self.dropped),
            "pose_source": self.pose_source,
            "velocity_source": self.velocity_source,
            "yaw_source": self.yaw_source,
            "origin": None if self.origin is None else list(self.origin),
            "duration_s": float((c["t_end_ns"].max() - c["t_start_ns"].min()) * 1e-9),
            "with_pose": int(np.isfinite(c["x"]).sum()),
            "with_c3": int(has_c3.sum()),
            "c3_note": self.c3_note,
            "speed_mean_mps": float(np.mean(c["speed"])),
            "instability_mean": float(np.mean(c["instability"])),
            "instability_max": float(np.max(c["instability"])),
        }


# --------------------------------------------------------------------------------------------------------
# Pose track
# --------------------------------------------------------------------------------------------------------


def recording_origin(recording: Recording) -> Origin | None:
    """The geodetic origin of a recording's ENU frame: ``metadata["geodetic_origin"]``, else its first finite
    fix (as :mod:`~stability_nav.estimator.labels.velocity` uses), else None."""
    meta = TrialMeta.of(recording.metadata).geodetic_origin
    if meta is not None:
        return parse_origin(meta)
    gps = recording.gps
    if gps is None:
        return None
    ok = np.flatnonzero(np.isfinite(gps.lat_deg) & np.isfinite(gps.lon_deg) & np.isfinite(gps.alt_m))
    return None if ok.size == 0 else (float(gps.lat_deg[ok[0]]), float(gps.lon_deg[ok[0]]), float(gps.alt_m[ok[0]]))


def _has(stream) -> bool:
    return stream is not None and len(stream.t_ns) >= 2


def resolve_pose_source(recording: Recording, pose_source: str) -> str:
    """The concrete pose source for ``"auto"``; a RecordingError when the recording lacks what it needs."""
    if pose_source == "auto":
        if _has(recording.gps):
            return "gps"
        if _has(recording.odom):
            return "odom"
        hints = "; ".join(h for h in (_topic_hint(recording, "gps"), _topic_hint(recording, "odom")) if h)
        fix = f"{hints}; or pass" if hints else "pass"
        raise RecordingError(
            f"Recording {recording.source!r} has no pose source (no GPS fixes, no odometry), so its windows "
            f"cannot be placed on a map: {fix} --pose-source dead_reckoning."
        )
    if pose_source in ("gps", "odom") and not _has(getattr(recording, pose_source)):
        other = "odom" if pose_source == "gps" else "gps"
        fixes = [_topic_hint(recording, pose_source)]
        fixes.append(f"or use --pose-source {other}" if _has(getattr(recording, other)) else "")
        raise RecordingError(
            f"Recording {recording.source!r} has no {pose_source} stream for --pose-source {pose_source}"
            + "".join(f"; {f}" for f in fixes if f)
            + "."
        )
    return pose_source


def _topic_hint(recording: Recording, stream: str) -> str:
    """The option that reads ``stream`` when it was not read but the bag has a topic of its type, else ``""``."""
    return unread_topic_hint(recording.topics, stream) if getattr(recording, stream) is None else ""


def _dead_reckoning(v_body: np.ndarray, gyro_z: np.ndarray, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(M, 2) position from (0, 0) and (M,) heading from 0: body velocity rotated by the integrated gyro_z."""
    dt = np.diff(t_s)
    heading = np.concatenate([[0.0], np.cumsum(0.5 * (gyro_z[1:] + gyro_z[:-1]) * dt)])
    c, s = np.cos(heading), np.sin(heading)
    v = np.nan_to_num(v_body)
    v_world = np.column_stack([c * v[:, 0] - s * v[:, 1], s * v[:, 0] + c * v[:, 1]])
    xy = np.vstack([[0.0, 0.0], np.cumsum(0.5 * (v_world[1:] + v_world[:-1]) * dt[:, None], axis=0)])
    return xy, heading


def reframe_enu(xy: np.ndarray, own: Origin | None, origin: Origin | None) -> np.ndarray:
    """ENU ``xy`` around ``own`` re-expressed around ``origin`` (unchanged when either is None or they match)."""
    if own is None or origin is None or tuple(own) == tuple(origin):
        return xy
    enu = np.column_stack([xy, np.zeros(len(xy))])
    lat, lon, alt = enu_to_geodetic(enu, own)
    return geodetic_to_enu(lat, lon, alt, origin)[:, :2]


def pose_track(
    recording: Recording, cfg: PathLabelConfig, origin: Origin | None = None
) -> tuple[PoseTrack, str, Origin | None]:
    """The pose track on the IMU stamps: ``(track, pose_source, frame origin)``.

    Args:
        recording: Needs an IMU and the pose source's stream.
        cfg: Pose and velocity sources.
        origin: Geodetic origin to express GPS poses in (several drives in one frame); None: the recording's.
    """
    source = resolve_pose_source(recording, cfg.pose_source)
    imu = recording.imu
    t_ns = np.asarray(imu.t_ns, np.int64)
    t0 = int(t_ns[0])
    t_s = seconds_since(t_ns, t0)
    wcfg = WindowConfig(stride=cfg.stride)
    if source == "odom":
        odom = recording.odom
        src_t = seconds_since(odom.t_ns, t0)
        xy = interp_bounded(src_t, odom.position[:, :2], t_s, wcfg.max_gap_s)
        heading = interp_bounded(src_t, np.unwrap(quat_yaw(odom.orientation)), t_s, wcfg.max_gap_s)
        geo = TrialMeta.of(recording.metadata).geodetic_origin
        return PoseTrack(t_ns, xy, heading), source, None if geo is None else parse_origin(geo)
    bv = velocity_on_imu(recording, t_s, t0, wcfg, cfg.velocity_source)
    if source == "dead_reckoning":
        xy, heading = _dead_reckoning(bv.v, imu.gyro[:, 2], t_s)
        return PoseTrack(t_ns, xy, heading), source, None
    own = recording_origin(recording)
    heading = np.where(np.isfinite(bv.yaw), bv.yaw, np.nan)
    return PoseTrack(t_ns, reframe_enu(bv.xy, own, origin), heading), source, origin or own


def _decimate(track: PoseTrack, rate_hz: float) -> PoseTrack:
    """Every k-th sample so the track runs at about ``rate_hz`` (the last sample kept)."""
    if len(track.t_ns) < 2:
        return track
    step = max(1, int(round(1e9 / rate_hz / float(np.median(np.diff(track.t_ns))))))
    idx = np.unique(np.r_[np.arange(0, len(track.t_ns), step), len(track.t_ns) - 1])
    return PoseTrack(track.t_ns[idx], track.xy[idx], track.heading[idx])


# --------------------------------------------------------------------------------------------------------
# Labelling
# --------------------------------------------------------------------------------------------------------


def _check_estimator(estimator) -> None:
    spec = getattr(estimator, "spec", WINDOW_SPEC)
    if spec != WINDOW_SPEC:
        raise ModelError(
            f"The model expects windows of {spec.length} samples at {spec.rate_hz:g} Hz on channels "
            f"{list(spec.channels)}, but path labels cut {WINDOW_SPEC.length} samples at "
            f"{WINDOW_SPEC.rate_hz:g} Hz on {list(WINDOW_SPEC.channels)}; use a checkpoint trained for that spec."
        )


def _check_moved(windows: Windows, track: PoseTrack, cfg: PathLabelConfig, source: str) -> None:
    fastest = float(np.max(windows.speed_abs)) if len(windows) else 0.0
    xy = track.xy[np.isfinite(track.xy).all(axis=1)]
    travel = float(np.max(np.hypot(*(xy - xy[0]).T))) if len(xy) else 0.0
    if fastest < cfg.min_speed_mps and travel < cfg.min_travel_m:
        raise LabelError(
            f"Recording {source!r} is an empty drive: the robot never moved (fastest window {fastest:.3f} m/s "
            f"< {cfg.min_speed_mps:g} m/s, furthest {travel:.2f} m < {cfg.min_travel_m:g} m from the start); "
            "label a recording in which it drives."
        )


def _c3_columns(recording: Recording, windows: Windows, c3_fn: C3Fn | None, c3_max) -> tuple[dict, str]:
    """``({"c3", "c3_norm"}, note)``: C3 where the camera saw the marker, NaN elsewhere and the reason."""
    nan = np.full(len(windows), np.nan)
    if c3_fn is None:
        return {"c3": nan, "c3_norm": nan}, "C3 not requested"
    if recording.images is None:
        return {"c3": nan, "c3_norm": nan}, "no camera images"
    try:
        c3, _ = c3_fn(recording, windows.t_start_ns, windows.t_end_ns)
    except (LabelError, ConfigError) as err:
        return {"c3": nan, "c3_norm": nan}, f"no C3 ({err})"
    c3 = np.asarray(c3, np.float64)
    norm = c3 / float(c3_max) if c3_max else nan
    return {"c3": c3, "c3_norm": norm}, ""


def label_drive(
    recording: Recording,
    estimator,
    cfg: PathLabelConfig | None = None,
    *,
    c3_fn: C3Fn | None = None,
    origin: Origin | None = None,
) -> PathLabels:
    """Label one drive: windows, their centre poses, speeds and predicted instability (and C3 where seen).

    Args:
        recording: A 200 Hz body-frame IMU plus the velocity and pose sources (a bag read with
            ``read_recording``, or ``MemorySink().recording()`` of a simulated drive; nothing is written).
        estimator: A :class:`~stability_nav.estimator.runtime.StabilityEstimator` (``predict((N, 8, 200)) ->
            (N,)``; the windows are scored in its batches).
        cfg: Sources, stride and the empty-drive thresholds.
        c3_fn: C3 labeller (e.g. :class:`~stability_nav.estimator.labels.c3.C3Labeller`) for the ``c3`` column,
            used when the recording has camera images; None: no C3.
        origin: Geodetic origin for GPS poses (see :func:`pose_track`).

    Returns:
        The labels (one row per kept window, in time order).

    Raises:
        RecordingError: no IMU, IMU not at 200 Hz (read with resample), no velocity or pose source.
        DatasetError: shorter than one window, or every window dropped.
        LabelError: the robot never moved.
        ModelError: a model whose window spec is not the windows'.
    """
    cfg = cfg or PathLabelConfig()
    _check_estimator(estimator)
    windows = make_windows(recording, WindowConfig(stride=cfg.stride), cfg.velocity_source)
    track, pose_source, frame_origin = pose_track(recording, cfg, origin)
    _check_moved(windows, track, cfg, recording.source)
    t_c = windows.t_start_ns + (windows.t_end_ns - windows.t_start_ns) // 2
    xy, heading = track.at(t_c)
    lat = lon = np.full(len(t_c), np.nan)
    if frame_origin is not None:
        lat, lon, _ = enu_to_geodetic(np.column_stack([xy, np.zeros(len(xy))]), frame_origin)
    c3, note = _c3_columns(recording, windows, c3_fn, getattr(estimator, "c3_max", None))
    columns = {
        "recording": np.zeros(len(t_c), np.int64),
        "t": t_c.astype(np.float64) * 1e-9,
        "t_ns": t_c,
        "t_start_ns": windows.t_start_ns,
        "t_end_ns": windows.t_end_ns,
        "lat": np.asarray(lat, np.float64),
        "lon": np.asarray(lon, np.float64),
        "x": xy[:, 0],
        "y": xy[:, 1],
        "heading": (heading + np.pi) % (2 * np.pi) - np.pi,
        "speed": windows.speed_abs.astype(np.float64),
        "instability": np.asarray(estimator.predict(windows.X), np.float64),
        **c3,
    }
    return PathLabels(
        columns=columns,
        track=_decimate(track, cfg.track_rate_hz),
        source=recording.source,
        pose_source=pose_source,
        origin=frame_origin,
        velocity_source=cfg.velocity_source,
        yaw_source=windows.yaw_source,
        n_candidates=windows.n_candidates,
        dropped=dict(windows.dropped),
        c3_note=note,
    )


def concat_columns(labels: Sequence[PathLabels]) -> dict[str, np.ndarray]:
    """The columns of several drives in one table, ``recording`` = the drive's index in ``labels``."""
    if not labels:
        raise LabelError("No drive was labelled; nothing to write.")
    out = {}
    for name in COLUMNS:
        parts = [lab.columns[name] if name != "recording" else np.full(len(lab), i) for i, lab in enumerate(labels)]
        out[name] = np.concatenate(parts)
    return out


def with_recording_index(labels: PathLabels, index: int) -> PathLabels:
    """A copy whose ``recording`` column is ``index``."""
    cols = {**labels.columns, "recording": np.full(len(labels), int(index), np.int64)}
    return dataclasses.replace(labels, columns=cols)


class DriveLabeller:
    """``label_fn(Recording) -> PathLabels`` of a simulated drive (odometry velocity and poses), the labelling
    function the closed loop is given.

    Args:
        estimator: ``"default"``, a checkpoint path or a StabilityEstimator (reused across drives).
        camera: Label the windows with the real C3 (:class:`~stability_nav.estimator.labels.c3.C3Labeller`) where
            the recording has camera frames; False: no C3 (``c3_note`` "camera off").
        c3: How the C3 is counted: ``"paper"`` (Algorithm 1) or ``"compensated"`` (the marker motion of deliberate
            steering taken out, :mod:`~stability_nav.estimator.labels.compensation`; the recording must say how its
            camera is mounted, as closed-loop camera drives do).

    Attributes:
        c3_max: The estimator's C3_max (what a predicted 1.0 stands for), or None.

    Raises:
        ConfigError: an unknown ``c3`` method.
    """

    def __init__(self, estimator="default", camera: bool = False, c3: str = "paper") -> None:
        from stability_nav.estimator.labels.compensation import check_c3_method
        from stability_nav.estimator.runtime import resolve_estimator

        self.c3 = check_c3_method(c3)
        self.estimator = resolve_estimator(estimator, num_threads=1)
        self.camera = bool(camera)
        self.c3_max = getattr(self.estimator, "c3_max", None)

    def __call__(self, recording: Recording) -> PathLabels:
        from stability_nav.estimator.labels.c3 import C3Labeller

        cfg = PathLabelConfig(velocity_source="odom", pose_source="odom")
        labels = label_drive(recording, self.estimator, cfg, c3_fn=C3Labeller(c3=self.c3) if self.camera else None)
        if not self.camera:
            labels = dataclasses.replace(labels, c3_note="camera off")
        return labels
