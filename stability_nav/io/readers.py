"""One reader for every recording: :func:`read_recording` returns a validated, body-frame :class:`Recording`.

What ``path`` may be (checked in this order, see :func:`detect_kind`):

==========  ===============================================================================================
``ros2``    a ROS 2 bag folder (``metadata.yaml`` + sqlite3 ``.db3`` or ``.mcap``), a file inside one, or a
            bare ``.mcap`` / ``.db3`` file; ``trial.json`` in the folder becomes ``Recording.metadata``
``ros1``    a ROS 1 ``.bag`` file
``video``   ``.mp4`` / ``.avi`` / ``.mkv`` / ``.mov``: frames only; other streams from ``pose_source``
``csv``     a BorealTC-style run: ``imu_NN.csv`` (paired with ``pro_NN.csv`` beside it), ``pro_NN.csv``, or a
            folder with one run (see :mod:`stability_nav.io.csvlog`)
==========  ===============================================================================================

Then, in order: every sample stream is checked (non-empty, finite, strictly increasing stamps; see
:mod:`stability_nav.io.validate`), the IMU is rotated into the body frame (``imu_to_body``, see
:mod:`stability_nav.io.mounting`), and the IMU rate policy applies: a rate more than
:data:`~stability_nav.spec.RATE_TOLERANCE` (2 %) off ``rate_hz`` is refused unless ``resample=True``, which
interpolates it onto a uniform ``rate_hz`` grid (:mod:`stability_nav.io.resample`).

Any exception a back end (rosbags, OpenCV, the CSV parser) raises while reading becomes a one-line
:class:`~stability_nav.errors.RecordingError` naming the file ("not a readable ... recording"); a path that does
not exist raises :class:`~stability_nav.errors.RecordingNotFoundError` (also a ``FileNotFoundError``).
"""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Callable, Collection
from pathlib import Path

import numpy as np

from stability_nav.errors import ConfigError, RecordingError, RecordingNotFoundError, StabilityNavError
from stability_nav.io import bag
from stability_nav.io.csvlog import is_csv_run, read_csv_run
from stability_nav.io.mounting import gravity_alignment_rotation, parse_mounting, rotate_imu
from stability_nav.io.resample import resample_imu
from stability_nav.io.validate import RecordingWarning, check_rate, check_stream, one_line
from stability_nav.io.video import VIDEO_SUFFIXES, read_video
from stability_nav.recording import ImuStream, OdomStream, Recording, VelocityStream
from stability_nav.spec import WINDOW_SPEC
from stability_nav.topics import DEFAULT_TOPICS, Topics

#: Stream fields of :class:`Recording` (names accepted by ``require``).
RECORDING_STREAMS: tuple[str, ...] = ("imu", "gps", "odom", "velocity", "images", "camera_info")

#: Sample streams that are validated (the others are lazy or a single message).
SAMPLE_STREAMS: tuple[str, ...] = ("imu", "gps", "odom", "velocity")

#: Streams a ``pose_source`` fills in when the main recording lacks them.
POSE_STREAMS: tuple[str, ...] = ("imu", "gps", "odom", "velocity", "camera_info")

#: ``Recording`` field -> ``Topics`` field, for streams read from bag topics.
_TOPIC_FIELD = {"imu": "imu", "gps": "gps", "odom": "odom", "images": "image", "camera_info": "camera_info"}


@dataclasses.dataclass(frozen=True)
class _Request:
    """What one raw read needs: topics, the bag streams that must exist, the video's start time."""

    topics: Topics = DEFAULT_TOPICS
    required: frozenset[str] = frozenset()
    video_start_ns: int = 0


def _is_ros2(path: Path) -> bool:
    return (path.is_dir() and (path / "metadata.yaml").is_file()) or path.suffix in (".mcap", ".db3")


def _is_ros1(path: Path) -> bool:
    return path.is_file() and path.suffix == ".bag"


def bag_path(path: str | Path) -> Path | None:
    """The path :func:`read_recording` reads if ``path`` is a ROS 1 or ROS 2 bag, else None."""
    p = _normalize(Path(path))
    return p if p.exists() and (_is_ros2(p) or _is_ros1(p)) else None


def _is_video(path: Path) -> bool:
    return path.is_file() and path.suffix.lower() in VIDEO_SUFFIXES


#: Kind -> (test on the path, raw reader). Tried in this order.
_KINDS: dict[str, tuple[Callable[[Path], bool], Callable[[Path, _Request], Recording]]] = {
    "ros2": (_is_ros2, lambda p, r: bag.read_bag(p, topics=r.topics, required=r.required)),
    "ros1": (_is_ros1, lambda p, r: bag.read_bag(p, topics=r.topics, required=r.required)),
    "video": (_is_video, lambda p, r: read_video(p, start_ns=r.video_start_ns)),
    "csv": (is_csv_run, lambda p, r: read_csv_run(p)),
}


def _normalize(path: Path) -> Path:
    """A file inside a ROS 2 bag folder (``metadata.yaml``, ``*.mcap``, ``*.db3``) stands for the folder."""
    if path.is_file() and (path.name == "metadata.yaml" or path.suffix in (".mcap", ".db3")):
        if (path.parent / "metadata.yaml").is_file():
            return path.parent
    return path


def detect_kind(path: str | Path) -> str:
    """The kind of recording at ``path``: ``"ros2"``, ``"ros1"``, ``"video"`` or ``"csv"``.

    Raises:
        RecordingNotFoundError: ``path`` does not exist.
        RecordingError: ``path`` is none of these.
    """
    path = _normalize(Path(path))
    if not path.exists():
        raise RecordingNotFoundError(f"recording {str(path)!r} does not exist")
    for kind, (test, _) in _KINDS.items():
        if test(path):
            return kind
    raise RecordingError(
        f"{str(path)!r} is not a recording: expected a ROS 2 bag folder (with metadata.yaml), a ROS 1 .bag, "
        f"a video ({'/'.join(VIDEO_SUFFIXES)}) or a CSV run (imu_NN.csv with pro_NN.csv)"
    )


def list_topics(path: str | Path) -> dict[str, str]:
    """Topics of a ROS 1 or ROS 2 bag and their message types (``{"/imu/data": "sensor_msgs/msg/Imu"}``).

    Raises:
        RecordingError: Unreadable bag, or ``path`` is a video or CSV run (which have no topics).
    """
    path = _normalize(Path(path))
    kind = detect_kind(path)
    if kind not in ("ros1", "ros2"):
        raise RecordingError(f"{str(path)!r} is a {kind} recording, which has no topics; only bags have topics")
    return bag.list_topics(path)


def _read_raw(path: Path, request: _Request, sort: bool) -> Recording:
    """Read any kind of recording and validate its sample streams (IMU still in its own frame)."""
    path = _normalize(path)
    kind = detect_kind(path)
    try:
        rec = _KINDS[kind][1](path, request)
    except StabilityNavError:
        raise
    except Exception as err:  # a back end's own error on corrupt input: any type (OverflowError, cv2.error, ...)
        raise RecordingError(
            f"{str(path)!r} is not a readable {kind} recording ({type(err).__name__}: {one_line(err)}); "
            "check that the file is complete and not corrupt"
        ) from err
    checked = {
        name: check_stream(name, getattr(rec, name), source=rec.source, sort=sort)
        for name in SAMPLE_STREAMS
        if getattr(rec, name) is not None
    }
    return dataclasses.replace(rec, **checked)


def velocity_from_odom(odom: OdomStream) -> VelocityStream:
    """Body-frame planar velocity ``(vx, vy)`` from odometry's twist (already in the child/body frame)."""
    return VelocityStream(t_ns=odom.t_ns, v_body=odom.linear[:, :2].copy())


def _start_ns(rec: Recording) -> int:
    """Earliest stamp of any sample stream of ``rec``."""
    firsts = [int(getattr(rec, n).t_ns[0]) for n in SAMPLE_STREAMS if getattr(rec, n) is not None]
    if not firsts:
        raise RecordingError(f"{rec.source}: has no IMU, GPS, odometry or velocity stream to use as pose source")
    return min(firsts)


def _velocity_of(rec: Recording) -> VelocityStream:
    if rec.velocity is not None:
        return rec.velocity
    if rec.odom is not None:
        return velocity_from_odom(rec.odom)
    raise RecordingError(f"{rec.source}: velocity source has neither wheel velocity nor odometry")


def _mounting(imu_to_body: np.ndarray | str | None, imu: ImuStream) -> np.ndarray | None:
    """Rotation to apply: an array as given, ``"auto"`` from gravity, other text parsed (axis map or rpy)."""
    if imu_to_body is None:
        return None
    if isinstance(imu_to_body, str):
        if imu_to_body.strip().lower() == "auto":
            return gravity_alignment_rotation(imu.accel)
        return parse_mounting(imu_to_body)
    return np.asarray(imu_to_body, dtype=np.float64)


def _body_imu(imu: ImuStream, imu_to_body, rate_hz: float | None, resample: bool, source: str) -> ImuStream:
    """Rotate into the body frame, then check the rate or resample onto the ``rate_hz`` grid."""
    R = _mounting(imu_to_body, imu)
    if R is not None:
        imu = rotate_imu(imu, R)
    if rate_hz is None:
        return imu
    if resample:
        return resample_imu(imu, rate_hz, source=source)
    check_rate("imu", imu.rate_hz, rate_hz, source=source)
    return imu


def _check_require(rec: Recording, require: Collection[str]) -> None:
    unknown = sorted(set(require) - set(RECORDING_STREAMS))
    if unknown:
        raise ConfigError(f"unknown stream(s) {unknown!r} in require; use some of {list(RECORDING_STREAMS)!r}")
    missing = [name for name in require if getattr(rec, name) is None]
    if missing:
        have = [name for name in RECORDING_STREAMS if getattr(rec, name) is not None] or "none"
        raise RecordingError(
            f"{rec.source}: no {', '.join(missing)} stream (it has {have}); "
            "point at a recording that has it, or read it from a pose source (a bag or CSV run with the IMU, GPS "
            "and odometry: read_recording(pose_source=...), CLI --pose-source)"
        )


def read_recording(
    path: str | Path,
    *,
    topics: Topics = DEFAULT_TOPICS,
    imu_to_body: np.ndarray | str | None = None,
    resample: bool = False,
    rate_hz: float | None = WINDOW_SPEC.rate_hz,
    pose_source: str | Path | None = None,
    velocity_source: str | Path | None = None,
    require: Collection[str] = (),
    sort: bool = False,
    video_start_ns: int | None = None,
) -> Recording:
    """Read a bag, video or CSV run (see the module docstring) into a validated, body-frame Recording.

    Args:
        path: The recording.
        topics: Topic per stream for bags. A topic named explicitly (a non-default name, or
            ``Topics.named(...)``) must exist. A default topic the bag lacks is replaced by the bag's only topic
            of the stream's message type, with a note (a RecordingWarning); several such topics are an error;
            with none, the stream is left out (an error for a stream in ``require``). ``""`` skips a stream.
            See :mod:`stability_nav.topics`.
        imu_to_body: (3, 3) rotation IMU frame -> body frame, or text: an axis mapping ``"-z,-x,y"``,
            ``"rpy:90,0,-90"`` (degrees) or ``"auto"`` (align the mean accel with +z; roll and pitch only);
            None keeps the IMU frame. See :mod:`stability_nav.io.mounting`.
        resample: Interpolate the IMU onto a uniform ``rate_hz`` grid (always, when True); when False an IMU
            more than :data:`~stability_nav.spec.RATE_TOLERANCE` (2 %) off ``rate_hz`` is refused.
        rate_hz: IMU rate the caller needs (Hz); None skips the rate policy (native rate, e.g. for ``info``).
        pose_source: A bag or CSV run whose IMU, GPS, odometry, velocity and camera info fill in the streams
            ``path`` lacks (e.g. for a video).
        velocity_source: A bag or CSV run whose wheel velocity (or odometry twist) becomes ``velocity``.
        require: ``Recording`` stream names that must be present (``"imu"``, ``"images"``, ...).
        sort: Sort samples by stamp and drop duplicate stamps (with a warning) instead of refusing them.
        video_start_ns: Absolute time (ns) of a video's first frame. Default: the pose source's first stamp
            (with a warning, as the video holds no absolute time), or 0 without a pose source.

    Returns:
        The recording: IMU in the body frame at ``rate_hz``, every sample stream validated; images lazy.

    Raises:
        RecordingNotFoundError: ``path`` (or a pose / velocity source) does not exist.
        RecordingError: Unreadable or corrupt input (any back-end exception, with the file named), missing
            topic or stream, several candidate topics for a missing default one, NaN/inf samples or stamps,
            unsorted stamps, or an IMU rate off ``rate_hz`` without ``resample``.
        ConfigError: Malformed ``imu_to_body`` or unknown names in ``require``.
    """
    path = Path(path)
    secondary = dataclasses.replace(topics, image="")
    pose = _read_raw(Path(pose_source), _Request(secondary), sort) if pose_source is not None else None
    if video_start_ns is None:
        video_start_ns = _default_video_start(path, pose)
    required = frozenset(_TOPIC_FIELD[n] for n in require if n in _TOPIC_FIELD and pose is None)
    rec = _read_raw(path, _Request(topics, required, video_start_ns), sort)
    if pose is not None:
        filled = {n: getattr(pose, n) for n in POSE_STREAMS if getattr(rec, n) is None}
        rec = dataclasses.replace(rec, **filled, topics={**pose.topics, **rec.topics})
    if velocity_source is not None:
        vel = _read_raw(Path(velocity_source), _Request(dataclasses.replace(secondary, camera_info="")), sort)
        rec = dataclasses.replace(rec, velocity=_velocity_of(vel))
    if rec.imu is not None:
        rec = dataclasses.replace(rec, imu=_body_imu(rec.imu, imu_to_body, rate_hz, resample, rec.source))
    _check_require(rec, require)
    return rec


def _default_video_start(path: Path, pose: Recording | None) -> int:
    if pose is None or not _is_video(path):
        return 0
    start = _start_ns(pose)
    warnings.warn(
        f"{path}: a video holds no absolute time; assuming its first frame is at the pose source's "
        f"first stamp ({start} ns); pass video_start_ns to set it",
        RecordingWarning,
        stacklevel=3,
    )
    return start
