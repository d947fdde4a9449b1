"""Fixture recordings for the io tests, written in ``tmp_path`` with rosbags' own writers and cv2.

(A module of its own, not ``conftest``, so that ``from tests.support.io_fixtures import ...`` cannot pick up another
folder's ``conftest``; ``conftest.py`` beside it registers the fixtures.)

``make_bag(fmt, tweak=None, trial_meta=None)`` writes a small bag (``fmt`` one of ``"mcap"``, ``"sqlite3"``,
``"ros1"``) with these topics (header stamps from ``T0``; receive time = header stamp + 1 ms):

| topic | type | messages |
|---|---|---|
| /imu/data | Imu | 200 at 200 Hz, gyro (0.1, -0.2, 0.3 + 0.001 i), accel (0, 0, 9.81), orientation identity |
| /gps/fix | NavSatFix | 10 at 10 Hz; #3 has status -1 (no fix), #6 NaN latitude |
| /odom | Odometry | 50 at 50 Hz, x = 0.5 t, twist (0.5, 0, 0) |
| /camera/color/image_raw/compressed | CompressedImage | 5 PNG frames of :data:`FRAME_BGR` (+ i on blue) |
| /camera/raw | Image | 3 frames of FRAME_BGR as rgb8 |
| /camera/color/camera_info | CameraInfo | 2, 32x24, fx = fy = 30 |

``tweak(topics, factory)`` may edit the ``{topic: (msgtype, [(t_ns, msg), ...])}`` dict before writing.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_typestore

SHARED = Path(__file__).resolve().parents[2] / ".." / "shared" / "testdata"
HUSKY_BAG = SHARED / "rosbag" / "husky_outdoor_gps.bag"
BOREALTC = SHARED / "borealtc"

T0 = 1_700_000_000_000_000_000
FRAME_BGR = np.zeros((24, 32, 3), np.uint8)
FRAME_BGR[..., 0], FRAME_BGR[..., 1], FRAME_BGR[..., 2] = 10, 100, 200
FRAME_BGR[:12, :16] = (250, 0, 30)
CAMERA_K = np.array([[30.0, 0, 16], [0, 30.0, 12], [0, 0, 1]])

Topics = dict[str, tuple[str, list[tuple[int, Any]]]]


class MsgFactory:
    """Builds messages of ROS 2 Humble or ROS 1 Noetic (header and CameraInfo differ)."""

    def __init__(self, ros1: bool) -> None:
        self.ros1 = ros1
        self.ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
        self.T = self.ts.types

    def header(self, t_ns: int, frame: str = "base_link") -> Any:
        stamp = self.T["builtin_interfaces/msg/Time"](sec=t_ns // 10**9, nanosec=t_ns % 10**9)
        extra = {"seq": 0} if self.ros1 else {}
        return self.T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame, **extra)

    def vec(self, x: float, y: float, z: float) -> Any:
        return self.T["geometry_msgs/msg/Vector3"](x=x, y=y, z=z)

    def quat(self, q: tuple = (0.0, 0.0, 0.0, 1.0)) -> Any:
        return self.T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3])

    def imu(self, t_ns: int, gyro: tuple, accel: tuple, q: tuple = (0.0, 0.0, 0.0, 1.0)) -> Any:
        return self.T["sensor_msgs/msg/Imu"](
            header=self.header(t_ns, "imu_link"),
            orientation=self.quat(q),
            orientation_covariance=np.zeros(9),
            angular_velocity=self.vec(*gyro),
            angular_velocity_covariance=np.zeros(9),
            linear_acceleration=self.vec(*accel),
            linear_acceleration_covariance=np.zeros(9),
        )

    def fix(self, t_ns: int, lat: float, lon: float, alt: float, status: int = 0) -> Any:
        return self.T["sensor_msgs/msg/NavSatFix"](
            header=self.header(t_ns, "gps"),
            status=self.T["sensor_msgs/msg/NavSatStatus"](status=status, service=1),
            latitude=lat,
            longitude=lon,
            altitude=alt,
            position_covariance=np.zeros(9),
            position_covariance_type=0,
        )

    def odom(self, t_ns: int, x: float, vx: float) -> Any:
        T = self.T
        pose = T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=x, y=0.0, z=0.0), orientation=self.quat()
        )
        twist = T["geometry_msgs/msg/Twist"](linear=self.vec(vx, 0.0, 0.0), angular=self.vec(0.0, 0.0, 0.1))
        return T["nav_msgs/msg/Odometry"](
            header=self.header(t_ns, "odom"),
            child_frame_id="base_link",
            pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=np.zeros(36)),
        )

    def compressed(self, t_ns: int, img: np.ndarray, fmt: str = "png") -> Any:
        ok, buf = cv2.imencode(f".{fmt}", img)
        assert ok
        return self.T["sensor_msgs/msg/CompressedImage"](
            header=self.header(t_ns, "camera"), format=fmt, data=buf.ravel()
        )

    def raw(self, t_ns: int, img: np.ndarray, encoding: str, pad: int = 0) -> Any:
        """sensor_msgs/Image of a BGR or grey image in ``encoding``, rows padded by ``pad`` bytes."""
        data = {"rgb8": lambda a: a[..., ::-1], "bgr8": lambda a: a, "mono8": lambda a: a}[encoding](img)
        h, w = img.shape[:2]
        rows = np.ascontiguousarray(data).reshape(h, -1)
        rows = np.hstack([rows, np.zeros((h, pad), np.uint8)])
        return self.T["sensor_msgs/msg/Image"](
            header=self.header(t_ns, "camera"),
            height=h,
            width=w,
            encoding=encoding,
            is_bigendian=0,
            step=rows.shape[1],
            data=rows.ravel(),
        )

    def camera_info(self, t_ns: int) -> Any:
        T = self.T
        up = str.upper if self.ros1 else str
        roi = T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
        arrays = {
            up("d"): np.array([0.1, 0.0, 0.0, 0.0, 0.0]),
            up("k"): CAMERA_K.ravel(),
            up("r"): np.eye(3).ravel(),
            up("p"): np.zeros(12),
        }
        return T["sensor_msgs/msg/CameraInfo"](
            header=self.header(t_ns, "camera"),
            height=24,
            width=32,
            distortion_model="plumb_bob",
            binning_x=0,
            binning_y=0,
            roi=roi,
            **arrays,
        )

    def serialize(self, msg: Any, msgtype: str) -> bytes:
        return bytes(self.ts.serialize_ros1(msg, msgtype) if self.ros1 else self.ts.serialize_cdr(msg, msgtype))


def sample_topics(f: MsgFactory) -> Topics:
    """The topics of the module docstring's table."""
    imu = [
        (T0 + i * 5_000_000, f.imu(T0 + i * 5_000_000, (0.1, -0.2, 0.3 + 0.001 * i), (0.0, 0.0, 9.81)))
        for i in range(200)
    ]
    fixes = []
    for i in range(10):
        t = T0 + i * 100_000_000
        lat = float("nan") if i == 6 else 42.0 + 1e-5 * i
        fixes.append((t, f.fix(t, lat, -71.0, 10.0, status=-1 if i == 3 else 0)))
    odom = [(T0 + i * 20_000_000, f.odom(T0 + i * 20_000_000, 0.5 * i * 0.02, 0.5)) for i in range(50)]
    frames = [(T0 + i * 100_000_000, f.compressed(T0 + i * 100_000_000, shifted(i))) for i in range(5)]
    raw = [(T0 + i * 100_000_000, f.raw(T0 + i * 100_000_000, FRAME_BGR, "rgb8")) for i in range(3)]
    info = [(T0 + i * 100_000_000, f.camera_info(T0 + i * 100_000_000)) for i in range(2)]
    return {
        "/imu/data": ("sensor_msgs/msg/Imu", imu),
        "/gps/fix": ("sensor_msgs/msg/NavSatFix", fixes),
        "/odom": ("nav_msgs/msg/Odometry", odom),
        "/camera/color/image_raw/compressed": ("sensor_msgs/msg/CompressedImage", frames),
        "/camera/raw": ("sensor_msgs/msg/Image", raw),
        "/camera/color/camera_info": ("sensor_msgs/msg/CameraInfo", info),
    }


def shifted(i: int) -> np.ndarray:
    """FRAME_BGR with ``i`` added to the blue channel (tells frames apart)."""
    img = FRAME_BGR.copy()
    img[..., 0] += i
    return img


def write_bag(path: Path, fmt: str, topics: Topics, f: MsgFactory) -> Path:
    """Write ``topics`` as a bag (``fmt`` mcap / sqlite3 / ros1), receive time = stamp + 1 ms."""
    writer = (
        Writer1(path)
        if fmt == "ros1"
        else Writer2(
            path,
            version=9,
            storage_plugin={"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}[fmt],
        )
    )
    with writer:
        conns = {topic: writer.add_connection(topic, msgtype, typestore=f.ts) for topic, (msgtype, _) in topics.items()}
        records = sorted(
            ((t + 1_000_000, topic, msg) for topic, (_, msgs) in topics.items() for t, msg in msgs),
            key=lambda r: r[0],
        )
        for recv, topic, msg in records:
            writer.write(conns[topic], recv, f.serialize(msg, topics[topic][0]))
    return path


@pytest.fixture
def make_bag(tmp_path: Path) -> Callable[..., Path]:
    """Factory writing the sample bag in ``tmp_path`` (see the module docstring)."""
    counter = iter(range(1000))

    def make(
        fmt: str, tweak: Callable[[Topics, MsgFactory], None] | None = None, trial_meta: dict | None = None
    ) -> Path:
        f = MsgFactory(ros1=fmt == "ros1")
        topics = sample_topics(f)
        if tweak is not None:
            tweak(topics, f)
        n = next(counter)
        path = write_bag(tmp_path / (f"bag{n}.bag" if fmt == "ros1" else f"bag{n}"), fmt, topics, f)
        if trial_meta is not None:
            (path / "trial.json").write_text(json.dumps({"schema_version": 1, **trial_meta}))
        return path

    return make


@pytest.fixture
def video_file(tmp_path: Path) -> Path:
    """A 10-frame 20 fps MJPG .avi, frame i filled with grey level 20 i."""
    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 20.0, (32, 24))
    assert writer.isOpened()
    for i in range(10):
        writer.write(np.full((24, 32, 3), 20 * i, np.uint8))
    writer.release()
    return path


def require_shared(path: Path) -> Path:
    """``path`` under ../shared/testdata, or skip the test when that data is absent."""
    if not path.exists():
        pytest.skip(f"real test data {path} not present (expected beside the project in ../shared/testdata)")
    return path
