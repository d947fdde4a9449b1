"""ROS 1 (``.bag``) and ROS 2 (folder with ``metadata.yaml``, sqlite3 or mcap) bags via ``rosbags.AnyReader``.

Streams and the message types each accepts (:data:`stability_nav.topics.STREAM_MSGTYPES`): ``imu``
sensor_msgs/Imu, ``gps`` sensor_msgs/NavSatFix, ``odom`` nav_msgs/Odometry, ``image`` sensor_msgs/CompressedImage
(JPEG/PNG, decoded with ``cv2.imdecode``) or sensor_msgs/Image (encodings in :data:`RAW_ENCODINGS`), ``camera_info``
sensor_msgs/CameraInfo (the first message).

Topics (:func:`resolve_topics`, the rules of :mod:`stability_nav.topics`): each stream reads its
:class:`~stability_nav.topics.Topics` topic; when a default name is not in the bag and exactly one topic of the
stream's type is, that one is read, with a note (``no /gps/fix in run.bag; reading the only
sensor_msgs/msg/NavSatFix topic, /fix (--gps-topic sets it)``); several candidates are an error listing them;
a topic named explicitly is never replaced.

Time: every sample is stamped with its ``header.stamp`` (the sensor's measurement time, which is what
aligns IMU, wheel and camera data); a message whose header stamp is 0 (publisher never set it) falls back
to the time the bag recorded it.

Types: ROS 1 bags carry their message definitions; ROS 2 bags written without them are read with the
``ROS2_HUMBLE`` typestore (:data:`DEFAULT_TYPESTORE`).

Camera frames are lazy: :class:`BagImageSource` re-reads the bag on each :meth:`~BagImageSource.frames`
call and decodes one frame at a time. The readers here return raw streams (IMU still in its own frame,
unvalidated); :func:`stability_nav.io.readers.read_recording` validates, rotates and resamples them.
"""

from __future__ import annotations

import functools
import warnings
from collections.abc import Callable, Collection, Iterator
from contextlib import contextmanager
from dataclasses import fields
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from stability_nav.errors import RecordingError, StabilityNavError
from stability_nav.io.trial_meta import read_trial_meta
from stability_nav.io.validate import RecordingWarning, check_stamps, one_line
from stability_nav.recording import CameraInfo, GpsStream, ImuStream, OdomStream, Recording
from stability_nav.topics import (  # noqa: F401 - STREAM_MSGTYPES, TOPIC_OPTIONS re-exported
    DEFAULT_TOPICS,
    STREAM_MSGTYPES,
    TOPIC_OPTIONS,
    Topics,
    stream_types,
    topics_of_stream,
)

#: Typestore for ROS 2 bags that carry no message definitions.
DEFAULT_TYPESTORE = Stores.ROS2_HUMBLE

#: sensor_msgs/Image encodings read: encoding -> (channels, cv2 conversion to BGR or None).
RAW_ENCODINGS: dict[str, tuple[int, int | None]] = {
    "bgr8": (3, None),
    "rgb8": (3, cv2.COLOR_RGB2BGR),
    "mono8": (1, None),
    "8uc1": (1, None),
    "8uc3": (3, None),
    "bgra8": (4, cv2.COLOR_BGRA2BGR),
    "rgba8": (4, cv2.COLOR_RGBA2BGR),
}


class _DefaultTypestore:
    """The :data:`DEFAULT_TYPESTORE` for ``AnyReader(default_typestore=...)``, built on first use.

    ``AnyReader`` reads a store's ``fielddefs`` only for a bag with no message definitions of its own (older
    ROS 2 bags); bags that carry them (ROS 1, mcap, rosbag2 since Iron) never build it, which saves importing
    rosbags' chain of ROS 2 distribution stores (about 70 ms of every command that reads a bag).
    """

    @functools.cached_property
    def fielddefs(self):
        return get_typestore(DEFAULT_TYPESTORE).fielddefs


@contextmanager
def open_bag(path: str | Path) -> Iterator[AnyReader]:
    """Open a bag with ``AnyReader``; any error while reading it becomes a one-line RecordingError.

    rosbags and the storage back ends under it raise assorted exceptions on corrupt input (``ReaderError``,
    ``struct.error``, ``sqlite3.Error``, ``OverflowError`` from a damaged length field, ...), so every
    ``Exception`` raised while the bag is open is reported as an unreadable bag, with the file named; the
    project's own errors (a missing topic, NaN samples, ...) pass through unchanged.
    """
    try:
        with AnyReader([Path(path)], default_typestore=_DefaultTypestore()) as reader:  # type: ignore[arg-type]
            yield reader
    except StabilityNavError:
        raise
    except Exception as err:  # corrupt input surfaces as any exception type (see docstring)
        raise RecordingError(
            f"{str(path)!r} is not a readable ROS bag ({type(err).__name__}: {one_line(err)}); "
            "check that the file is complete (a truncated or still-recording bag cannot be read)"
        ) from err


def _topic_types(reader: AnyReader) -> dict[str, str]:
    return {name: info.msgtype or "?" for name, info in reader.topics.items()}


def list_topics(path: str | Path) -> dict[str, str]:
    """Topics of a bag and their message types, e.g. ``{"/imu/data": "sensor_msgs/msg/Imu"}``."""
    with open_bag(path) as reader:
        return _topic_types(reader)


def format_topics(available: dict[str, str]) -> str:
    """``'/a' (type), '/b' (type)`` for error messages."""
    return ", ".join(f"{t!r} ({m})" for t, m in sorted(available.items())) or "no topics"


def explicit_streams(topics: Topics) -> set[str]:
    """Streams whose topic the user named: a name other than the default, or listed in ``topics.explicit``."""
    named = {f.name for f in fields(topics) if f.name in STREAM_MSGTYPES and getattr(topics, f.name)}
    return {n for n in named if n in topics.explicit or getattr(topics, n) != getattr(DEFAULT_TOPICS, n)}


def _choice(name: str) -> str:
    """How the user picks the topic of stream ``name``, for messages."""
    return f"{TOPIC_OPTIONS[name]} TOPIC (Topics({name}=...))"


def _check_type(available: dict[str, str], name: str, topic: str, source: str) -> None:
    if available[topic] not in STREAM_MSGTYPES[name]:
        raise RecordingError(
            f"{source}: topic {topic!r} is {available[topic]}, but the {name} stream needs {stream_types(name)}; "
            f"set {_choice(name)} to another topic"
        )


def _absent(name: str, topic: str, available: dict[str, str], source: str, required: bool) -> RecordingError:
    """The error for a topic the stream must read but the bag lacks (named explicitly, or required)."""
    found = topics_of_stream(available, name)
    if found:
        return RecordingError(
            f"{source}: the {name} topic {topic!r} is not in the bag, which has {stream_types(name)} "
            f"topic(s) {', '.join(map(repr, found))}; set {_choice(name)} to one of them"
        )
    option = TOPIC_OPTIONS[name]
    fix = f"this reading needs the {name} stream ({option} names its topic)" if required else f"{option} '' skips it"
    return RecordingError(
        f"{source}: the {name} topic {topic!r} is not in the bag, which has no {stream_types(name)} topic "
        f"(its topics: {format_topics(available)}); {fix}"
    )


def _stand_in(name: str, topic: str, available: dict[str, str], source: str, required: bool) -> str | None:
    """The bag's only topic of the stream's type, for a default ``topic`` the bag lacks (with a note).

    None when the bag has no such topic and the stream is optional.

    Raises:
        RecordingError: Several topics of the type (listing them), or none for a required stream.
    """
    found = topics_of_stream(available, name)
    if len(found) == 1:
        warnings.warn(
            f"no {topic} in {Path(source).name}; reading the only {available[found[0]]} topic, {found[0]} "
            f"({TOPIC_OPTIONS[name]} sets it)",
            RecordingWarning,
            stacklevel=4,
        )
        return found[0]
    if found:
        skip = "" if required else f", or {TOPIC_OPTIONS[name]} '' to read without it"
        raise RecordingError(
            f"{source}: no {name} topic {topic!r}, and the bag has several {stream_types(name)} topics: "
            f"{', '.join(map(repr, found))}; pick one with {_choice(name)}{skip}"
        )
    if required:
        raise _absent(name, topic, available, source, required)
    return None


def resolve_topics(available: dict[str, str], topics: Topics, required: Collection[str], source: str) -> dict[str, str]:
    """Pick the topic of each stream in the bag (the rules of :mod:`stability_nav.topics`).

    A stream whose topic is ``""`` is skipped. A topic the bag has is read (it must have the stream's type).
    A topic named explicitly (:func:`explicit_streams`) that the bag lacks is an error. A default topic the
    bag lacks is replaced by the bag's only topic of the stream's type, with a note (a
    :class:`~stability_nav.io.validate.RecordingWarning`); several such topics are an error; with none, the
    stream is left out, or it is an error when the stream is in ``required``.

    Returns:
        ``Topics`` field name -> topic, for the streams to read.

    Raises:
        RecordingError: A needed topic is missing (listing the bag's topics of its type and the option to
            set), has the wrong message type, or several topics could stand in for a missing default one.
    """
    explicit = explicit_streams(topics)
    chosen: dict[str, str] = {}
    for name in STREAM_MSGTYPES:
        topic = getattr(topics, name)
        if not topic:
            continue
        if topic in available:
            _check_type(available, name, topic, source)
            chosen[name] = topic
        elif name in explicit:
            raise _absent(name, topic, available, source, name in required)
        else:
            picked = _stand_in(name, topic, available, source, name in required)
            if picked is not None:
                chosen[name] = picked
    return chosen


def _stamp_ns(msg: Any, recv_ns: int) -> int:
    """Header stamp in ns, or the bag's receive time when the header stamp is 0."""
    stamp = msg.header.stamp
    return (stamp.sec * 1_000_000_000 + stamp.nanosec) or recv_ns


def _imu_row(m: Any) -> tuple[float, ...]:
    w, a, q = m.angular_velocity, m.linear_acceleration, m.orientation
    return (w.x, w.y, w.z, a.x, a.y, a.z, q.x, q.y, q.z, q.w, m.orientation_covariance[0])


def _gps_row(m: Any) -> tuple[float, ...]:
    return (m.status.status, m.latitude, m.longitude, m.altitude)


def _odom_row(m: Any) -> tuple[float, ...]:
    p, q = m.pose.pose.position, m.pose.pose.orientation
    v, w = m.twist.twist.linear, m.twist.twist.angular
    return (p.x, p.y, p.z, q.x, q.y, q.z, q.w, v.x, v.y, v.z, w.x, w.y, w.z)


def _build_imu(t_ns: np.ndarray, a: np.ndarray, source: str) -> ImuStream:
    """IMU from rows of :func:`_imu_row`. Orientation is kept only if every sample has a valid one."""
    q = a[:, 6:10]
    has_q = bool((a[:, 10] != -1).all() and (np.abs(np.linalg.norm(q, axis=1) - 1) < 0.1).all())
    return ImuStream(t_ns=t_ns, gyro=a[:, 0:3], accel=a[:, 3:6], orientation=q if has_q else None)


def _build_gps(t_ns: np.ndarray, a: np.ndarray, source: str) -> GpsStream:
    """GPS from rows of :func:`_gps_row`, dropping fixes with status < 0 (no fix) or NaN, with a warning."""
    keep = (a[:, 0] >= 0) & np.isfinite(a[:, 1:]).all(axis=1)
    n_drop = int((~keep).sum())
    if n_drop == len(keep):
        raise RecordingError(f"{source}: none of the {n_drop} GPS messages has a fix (status < 0 or NaN)")
    if n_drop:
        warnings.warn(
            f"{source}: dropped {n_drop} of {len(keep)} GPS messages without a fix (status < 0 or NaN)",
            RecordingWarning,
            stacklevel=3,
        )
    a = a[keep]
    return GpsStream(t_ns=t_ns[keep], lat_deg=a[:, 1], lon_deg=a[:, 2], alt_m=a[:, 3])


def _build_odom(t_ns: np.ndarray, a: np.ndarray, source: str) -> OdomStream:
    """Odometry from rows of :func:`_odom_row`; the twist stays in the child (body) frame, as in ROS."""
    return OdomStream(t_ns=t_ns, position=a[:, 0:3], orientation=a[:, 3:7], linear=a[:, 7:10], angular=a[:, 10:13])


#: Per stream: message -> row of floats, and (stamps, rows) -> stream.
_PARSERS: dict[str, tuple[Callable[[Any], tuple], Callable[[np.ndarray, np.ndarray, str], Any]]] = {
    "imu": (_imu_row, _build_imu),
    "gps": (_gps_row, _build_gps),
    "odom": (_odom_row, _build_odom),
}


def _read_streams(reader: AnyReader, chosen: dict[str, str], source: str) -> dict[str, Any]:
    """One pass over the bag for all chosen sample streams; arrays are built once per stream at the end."""
    stream_of = {chosen[n]: n for n in _PARSERS if n in chosen}
    conns = [c for c in reader.connections if c.topic in stream_of]
    stamps: dict[str, list[int]] = {t: [] for t in stream_of}
    rows: dict[str, list[tuple]] = {t: [] for t in stream_of}
    row_of = {t: _PARSERS[n][0] for t, n in stream_of.items()}
    for conn, recv_ns, raw in reader.messages(conns) if conns else ():
        msg = reader.deserialize(raw, conn.msgtype)
        stamps[conn.topic].append(_stamp_ns(msg, recv_ns))
        rows[conn.topic].append(row_of[conn.topic](msg))
    out = {}
    for topic, name in stream_of.items():
        if not rows[topic]:
            raise RecordingError(f"{source}: the {name} topic {topic!r} has no messages; record it or set it to ''")
        t_ns = np.array(stamps[topic], dtype=np.int64)
        out[name] = _PARSERS[name][1](t_ns, np.array(rows[topic], dtype=np.float64), f"{source} {topic}")
    return out


def _field(msg: Any, *names: str) -> Any:
    """First attribute of ``msg`` among ``names`` (ROS 1 CameraInfo says ``K``, ROS 2 ``k``)."""
    for name in names:
        if hasattr(msg, name):
            return getattr(msg, name)
    raise RecordingError(f"message {type(msg).__name__} has none of the fields {names!r}")


def _read_camera_info(reader: AnyReader, topic: str) -> CameraInfo | None:
    conns = [c for c in reader.connections if c.topic == topic]
    for conn, _, raw in reader.messages(conns):
        m = reader.deserialize(raw, conn.msgtype)
        K = np.asarray(_field(m, "k", "K"), dtype=np.float64).reshape(3, 3)
        return CameraInfo(width=int(m.width), height=int(m.height), K=K, D=np.asarray(_field(m, "d", "D"), float))
    return None


def read_bag(path: str | Path, *, topics: Topics = DEFAULT_TOPICS, required: Collection[str] = ()) -> Recording:
    """Read a ROS 1 or ROS 2 bag into a :class:`Recording` of raw streams (IMU in its own frame, unvalidated).

    Args:
        path: ``.bag`` file, ROS 2 bag folder, or a bare ``.mcap`` / ``.db3`` file.
        topics: Topic of each stream; ``""`` skips a stream. A default topic the bag lacks is replaced by the
            bag's only topic of that type (see :func:`resolve_topics`).
        required: ``Topics`` field names that must be present (besides those set explicitly).

    Returns:
        The recording; ``metadata`` holds the folder's ``trial.json`` (``{}`` when none), ``topics`` the
        bag's topics and their types.

    Raises:
        RecordingError: Unreadable bag, missing or mistyped topic, several candidates for a missing default
            topic, empty topic, or no GPS fix at all.
    """
    path = Path(path)
    source = str(path)
    with open_bag(path) as reader:
        available = _topic_types(reader)
        chosen = resolve_topics(available, topics, required, source)
        streams = _read_streams(reader, chosen, source)
        camera_info = _read_camera_info(reader, chosen["camera_info"]) if "camera_info" in chosen else None
        images = None
        if "image" in chosen:
            images = BagImageSource(path, chosen["image"], reader.topics[chosen["image"]].msgcount)
    meta = read_trial_meta(path) if path.is_dir() else {}
    return Recording(source=source, images=images, camera_info=camera_info, metadata=meta, topics=available, **streams)


def decode_compressed(msg: Any, grey: bool = False) -> np.ndarray:
    """Decode a sensor_msgs/CompressedImage (JPEG, PNG, ...) to BGR (H, W, 3) or grey (H, W) uint8.

    With ``grey``, a JPEG is decoded straight to its luma (H, W), what a marker detector works on: libjpeg
    skips the chroma upsampling and colour conversion, about 4x faster than a colour decode of a 640x480 frame.
    Other formats decode as they are.
    """
    jpeg = grey and any(tag in str(msg.format).lower() for tag in ("jpeg", "jpg"))
    img = cv2.imdecode(np.frombuffer(msg.data, dtype=np.uint8), cv2.IMREAD_GRAYSCALE if jpeg else cv2.IMREAD_UNCHANGED)
    if img is None:
        raise RecordingError(f"compressed image (format {msg.format!r}) cannot be decoded: corrupt data?")
    if img.dtype != np.uint8:
        raise RecordingError(f"compressed image (format {msg.format!r}) is {img.dtype}, only 8-bit images are read")
    return cv2.cvtColor(img, cv2.COLOR_BGRA2BGR) if img.ndim == 3 and img.shape[2] == 4 else img


def decode_raw(msg: Any, grey: bool = False) -> np.ndarray:
    """Convert a sensor_msgs/Image to BGR (H, W, 3) or grey (H, W) uint8 (``step`` row padding removed).

    ``grey`` is accepted for symmetry with :func:`decode_compressed` and changes nothing: a raw image costs
    nothing to decode.
    """
    enc = msg.encoding.lower()
    if enc not in RAW_ENCODINGS:
        raise RecordingError(f"image encoding {msg.encoding!r} is not supported; use one of {sorted(RAW_ENCODINGS)}")
    channels, conversion = RAW_ENCODINGS[enc]
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    data = np.frombuffer(msg.data, dtype=np.uint8)
    if step < w * channels or data.size < h * step:
        raise RecordingError(
            f"image data is {data.size} bytes, expected {h}x{step} for a {w}x{h} {msg.encoding!r} image"
        )
    img = data[: h * step].reshape(h, step)[:, : w * channels].reshape(h, w, channels)
    if conversion is not None:
        return cv2.cvtColor(img, conversion)
    return img[:, :, 0].copy() if channels == 1 else img.copy()


#: Decoder per image message type.
IMAGE_DECODERS: dict[str, Callable[[Any], np.ndarray]] = {
    "sensor_msgs/msg/CompressedImage": decode_compressed,
    "sensor_msgs/msg/Image": decode_raw,
}


class BagImageSource:
    """Lazy camera frames of one bag topic (an :class:`~stability_nav.recording.ImageSource`).

    Args:
        path: The bag.
        topic: Image topic (sensor_msgs/Image or CompressedImage).
        count: Number of messages on the topic (from the bag's index).
    """

    def __init__(self, path: str | Path, topic: str, count: int) -> None:
        self._path = Path(path)
        self._topic = topic
        self._count = int(count)
        self._stamps: np.ndarray | None = None

    def __len__(self) -> int:
        return self._count

    def __repr__(self) -> str:
        return f"BagImageSource({str(self._path)!r}, {self._topic!r}, {self._count} frames)"

    def _messages(self) -> Iterator[tuple[int, str, Any]]:
        with open_bag(self._path) as reader:
            conns = [c for c in reader.connections if c.topic == self._topic]
            for conn, recv_ns, raw in reader.messages(conns):
                msg = reader.deserialize(raw, conn.msgtype)
                yield _stamp_ns(msg, recv_ns), conn.msgtype, msg

    def stamps(self) -> np.ndarray:
        """(N,) int64 header stamps (ns), read without decoding any image; checked strictly increasing."""
        if self._stamps is None:
            t_ns = np.array([t for t, _, _ in self._messages()], dtype=np.int64)
            check_stamps(f"image {self._topic}", t_ns, source=str(self._path), hint="re-stamp the image topic")
            self._stamps = t_ns
        return self._stamps

    def frames(self) -> Iterator[tuple[int, np.ndarray]]:
        """Yield ``(t_ns, image)`` in bag order, decoding one frame at a time (BGR or grey uint8)."""
        for t_ns, decode in self.lazy_frames():
            yield t_ns, decode()

    def lazy_frames(self, grey: bool = False) -> Iterator[tuple[int, Callable[[], np.ndarray]]]:
        """Yield ``(t_ns, decode)`` in bag order: ``decode()`` returns the image (as :meth:`frames` yields it).

        The message is read and deserialised here; the decoding is left to whoever calls ``decode``, e.g. a
        worker thread (``cv2.imdecode`` releases the GIL), so frames decode in parallel. ``grey`` decodes JPEG
        frames straight to grey (:func:`decode_compressed`), for a marker detector.
        """
        for t_ns, msgtype, msg in self._messages():
            yield t_ns, functools.partial(self._decode, t_ns, IMAGE_DECODERS[msgtype], msg, grey)

    def _decode(self, t_ns: int, decoder: Callable[..., np.ndarray], msg: Any, grey: bool = False) -> np.ndarray:
        try:
            return decoder(msg, grey=True) if grey else decoder(msg)
        except RecordingError as err:
            raise RecordingError(f"{self._path}: {self._topic} frame at t = {t_ns} ns: {err}") from err
