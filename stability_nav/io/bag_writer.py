"""Writing a simulated trial as a ROS 2 bag (rosbags, mcap storage) with standard message types.

Topics (``stability_nav.topics.Topics``): ``/imu/data`` sensor_msgs/Imu, ``/gps/fix`` sensor_msgs/NavSatFix,
``/odom`` nav_msgs/Odometry (ground truth), ``/camera/color/image_raw/compressed`` sensor_msgs/CompressedImage
(JPEG) and ``/camera/color/camera_info`` sensor_msgs/CameraInfo (one per frame, as camera drivers publish).
The bag is written into a hidden temporary folder and renamed into place only once complete, together with
its ``trial.json`` (:mod:`stability_nav.io.trial_meta`), so an interrupted write never leaves a bag behind.

:class:`BagSink` serialises and writes on a writer thread fed by a bounded queue, in the order the messages
arrive, so building CDR messages overlaps the simulation's GIL-free work (``mj_step``, rendering, JPEG
encoding) and the bag is the same, byte for byte, as one written in line.
"""

from __future__ import annotations

import os
import queue
import shutil
import threading
from collections.abc import Callable
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from stability_nav.io.images import encode_jpeg
from stability_nav.io.trial_meta import TrialMeta, write_trial_meta
from stability_nav.topics import DEFAULT_TOPICS, Topics

TYPESTORE = get_typestore(Stores.ROS2_HUMBLE)
_T = TYPESTORE.types

MSGTYPES: dict[str, str] = {
    "imu": "sensor_msgs/msg/Imu",
    "gps": "sensor_msgs/msg/NavSatFix",
    "odom": "nav_msgs/msg/Odometry",
    "image": "sensor_msgs/msg/CompressedImage",
    "camera_info": "sensor_msgs/msg/CameraInfo",
}

FRAMES = {
    "imu": "imu_link",
    "gps": "gps_link",
    "odom": "odom",
    "base": "base_link",
    "camera": "camera_color_optical_frame",
}


def _header(t_ns: int, frame: str):
    stamp = _T["builtin_interfaces/msg/Time"](sec=int(t_ns // 1_000_000_000), nanosec=int(t_ns % 1_000_000_000))
    return _T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)


def _vec3(v) -> object:
    return _T["geometry_msgs/msg/Vector3"](x=float(v[0]), y=float(v[1]), z=float(v[2]))


def _quat(q) -> object:
    return _T["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))


class BagSink:
    """A :class:`~stability_nav.envs.sim.SensorSink` that serialises messages into a rosbag2 Writer.

    Messages are queued (copied) and written by one writer thread in arrival order; :meth:`close` drains the
    queue and closes the bag. An error of the writer thread is raised by the next call (or :meth:`close`).

    Args:
        path: Bag folder to create (must not exist).
        topics: Topic names.
        imu_cov: (gyro_var, accel_var) for the Imu covariance diagonals.
        queue_size: Messages waiting at most for the writer (bounds memory: at 512 about 100 raw 640x480 frames
            from :meth:`image_rgb`, ~125 MB as 4-byte BGRA read-backs).
        threaded: Write on a writer thread (False: write in the caller's thread, the same bytes).
    """

    def __init__(
        self,
        path: str | Path,
        topics: Topics = DEFAULT_TOPICS,
        imu_cov: tuple[float, float] = (4e-6, 6.25e-4),
        *,
        queue_size: int = 512,
        threaded: bool = True,
    ) -> None:
        self._writer = Writer(Path(path), version=9, storage_plugin=StoragePlugin.MCAP)
        self._writer.open()
        self._conn = {
            k: self._writer.add_connection(getattr(topics, k), t, typestore=TYPESTORE) for k, t in MSGTYPES.items()
        }
        g, a = imu_cov
        self._gyro_cov = np.diag([g] * 3).ravel()
        self._accel_cov = np.diag([a] * 3).ravel()
        self._quat_cov = np.diag([1e-6] * 3).ravel()
        self._error: BaseException | None = None
        self._queue: queue.Queue[tuple[Callable[..., None], tuple] | None] | None = None
        self._thread: threading.Thread | None = None
        if threaded:
            self._queue = queue.Queue(maxsize=queue_size)
            self._thread = threading.Thread(target=self._drain, name="bag-writer", daemon=True)
            self._thread.start()

    # ------------------------------------------------------------------ queue

    def _put(self, fn: Callable[..., None], *args) -> None:
        if self._error is not None:
            raise self._error
        if self._queue is None:
            fn(*args)
        else:
            self._queue.put((fn, args))

    def _drain(self) -> None:
        assert self._queue is not None
        while (item := self._queue.get()) is not None:
            if self._error is None:  # after an error keep draining, so the producer never blocks
                fn, args = item
                try:
                    fn(*args)
                except BaseException as err:  # noqa: BLE001 - handed to the producer thread
                    self._error = err

    def close(self) -> None:
        """Write what is queued, close the bag; raises the writer thread's error, if any."""
        if self._thread is not None and self._queue is not None:
            self._queue.put(None)
            self._thread.join()
            self._thread = None
        self._writer.close()
        if self._error is not None:
            raise self._error

    # ------------------------------------------------------------------ SensorSink

    def imu(self, t_ns, gyro, accel, quat_xyzw) -> None:
        self._put(self._imu, int(t_ns), _copy(gyro), _copy(accel), _copy(quat_xyzw))

    def gps(self, t_ns, lat_deg, lon_deg, alt_m, cov) -> None:
        self._put(self._gps, int(t_ns), float(lat_deg), float(lon_deg), float(alt_m), _copy(cov))

    def odom(self, t_ns, pos, quat_xyzw, lin_body, ang_body) -> None:
        self._put(self._odom, int(t_ns), _copy(pos), _copy(quat_xyzw), _copy(lin_body), _copy(ang_body))

    def image(self, t_ns, jpeg, K, width, height) -> None:
        self._put(self._image, int(t_ns), bytes(jpeg), _copy(K), int(width), int(height))

    def image_rgb(self, t_ns, frame, jpeg_quality, K, width, height, prepare=None) -> None:
        """A rendered frame (the sink owns it): ``prepare(frame)`` (or ``frame`` itself when ``prepare`` is None),
        an (H, W, 3) uint8 RGB image, is JPEG-encoded on the writer thread, so developing, blurring and encoding
        overlap the simulation of the next frame (``cv2`` releases the GIL). ``prepare``: e.g. the label
        renderer's :meth:`~stability_nav.envs.sensors.RawFrame.develop`, then the exposure's motion blur."""
        self._put(self._image_rgb, int(t_ns), frame, int(jpeg_quality), _copy(K), int(width), int(height), prepare)

    # ------------------------------------------------------------------ serialisation (writer thread)

    def _write(self, key: str, t_ns: int, msg) -> None:
        self._writer.write(self._conn[key], t_ns, TYPESTORE.serialize_cdr(msg, MSGTYPES[key]))

    def _imu(self, t_ns, gyro, accel, quat_xyzw) -> None:
        msg = _T[MSGTYPES["imu"]](
            header=_header(t_ns, FRAMES["imu"]),
            orientation=_quat(quat_xyzw),
            orientation_covariance=self._quat_cov,
            angular_velocity=_vec3(gyro),
            angular_velocity_covariance=self._gyro_cov,
            linear_acceleration=_vec3(accel),
            linear_acceleration_covariance=self._accel_cov,
        )
        self._write("imu", t_ns, msg)

    def _gps(self, t_ns, lat_deg, lon_deg, alt_m, cov) -> None:
        fix_t = _T[MSGTYPES["gps"]]
        status = _T["sensor_msgs/msg/NavSatStatus"](status=2, service=1)  # GBAS (RTK) fix, GPS
        msg = fix_t(
            header=_header(t_ns, FRAMES["gps"]),
            status=status,
            latitude=lat_deg,
            longitude=lon_deg,
            altitude=alt_m,
            position_covariance=np.asarray(cov, dtype=np.float64),
            position_covariance_type=fix_t.COVARIANCE_TYPE_DIAGONAL_KNOWN,
        )
        self._write("gps", t_ns, msg)

    def _odom(self, t_ns, pos, quat_xyzw, lin_body, ang_body) -> None:
        pose = _T["geometry_msgs/msg/Pose"](
            position=_T["geometry_msgs/msg/Point"](x=float(pos[0]), y=float(pos[1]), z=float(pos[2])),
            orientation=_quat(quat_xyzw),
        )
        twist = _T["geometry_msgs/msg/Twist"](linear=_vec3(lin_body), angular=_vec3(ang_body))
        zero36 = np.zeros(36)
        msg = _T[MSGTYPES["odom"]](
            header=_header(t_ns, FRAMES["odom"]),
            child_frame_id=FRAMES["base"],
            pose=_T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=zero36),
            twist=_T["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=zero36),
        )
        self._write("odom", t_ns, msg)

    def _image_rgb(self, t_ns, frame, jpeg_quality, K, width, height, prepare) -> None:
        rgb = frame if prepare is None else prepare(frame)
        self._image(t_ns, encode_jpeg(rgb, jpeg_quality), K, width, height)

    def _image(self, t_ns, jpeg, K, width, height) -> None:
        header = _header(t_ns, FRAMES["camera"])
        msg = _T[MSGTYPES["image"]](header=header, format="jpeg", data=np.frombuffer(jpeg, dtype=np.uint8))
        self._write("image", t_ns, msg)
        K = np.asarray(K, dtype=np.float64)
        P = np.hstack([K, np.zeros((3, 1))]).ravel()
        roi = _T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
        info = _T[MSGTYPES["camera_info"]](
            header=header,
            height=int(height),
            width=int(width),
            distortion_model="plumb_bob",
            d=np.zeros(5),
            k=K.ravel(),
            r=np.eye(3).ravel(),
            p=P,
            binning_x=0,
            binning_y=0,
            roi=roi,
        )
        self._write("camera_info", t_ns, info)


def _copy(x) -> np.ndarray:
    """A float64 copy the writer thread owns (the caller may reuse its array)."""
    return np.array(x, dtype=np.float64)


PARTIAL_PREFIX = ".partial-"


def partial_path(final: Path) -> Path:
    """Where a bag is written before it is moved to ``final``: ``<parent>/.partial-<pid>/<name>``.

    The bag folder keeps its final name (rosbags names the storage file after it); only the hidden parent
    marks it unfinished.
    """
    return final.parent / f"{PARTIAL_PREFIX}{os.getpid()}" / final.name


def commit_bag(tmp: Path, final: Path, meta: TrialMeta) -> Path:
    """Add ``trial.json`` to a finished bag folder and move it into place atomically."""
    write_trial_meta(tmp, meta)
    if final.exists():
        shutil.rmtree(final)
    os.replace(tmp, final)
    return final


def discard_partial(tmp: Path) -> None:
    """Remove an unfinished bag folder (and its hidden parent when empty)."""
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        tmp.parent.rmdir()
    except OSError:
        pass
