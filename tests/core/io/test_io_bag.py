"""ROS 1 / ROS 2 (mcap, sqlite3) bags: round trip of every stream, topics, lazy images, corrupt files."""

from __future__ import annotations

import sqlite3
import struct

import numpy as np
import pytest

from stability_nav.errors import RecordingError
from stability_nav.io import bag as bagmod
from stability_nav.io.readers import list_topics, read_recording
from stability_nav.io.validate import RecordingWarning
from stability_nav.topics import Topics
from tests.support.io_fixtures import CAMERA_K, FRAME_BGR, T0, shifted

FORMATS = ["mcap", "sqlite3", "ros1"]


def _read(path, **kw):
    with pytest.warns(RecordingWarning, match="dropped 2 of 10 GPS"):
        return read_recording(path, **kw)


@pytest.mark.parametrize("fmt", FORMATS)
def test_round_trip_sample_streams(make_bag, fmt):
    path = make_bag(fmt)
    rec = _read(path)
    assert rec.imu.t_ns.dtype == np.int64
    np.testing.assert_array_equal(rec.imu.t_ns, T0 + 5_000_000 * np.arange(200))  # header stamps, not receive
    np.testing.assert_allclose(rec.imu.gyro[:, 2], 0.3 + 0.001 * np.arange(200))
    np.testing.assert_allclose(rec.imu.accel.mean(axis=0), [0, 0, 9.81])
    np.testing.assert_allclose(rec.imu.orientation, np.tile([0, 0, 0, 1.0], (200, 1)))
    assert rec.imu.rate_hz == pytest.approx(200.0)
    assert len(rec.gps.t_ns) == 8  # status -1 and NaN dropped
    assert not np.isin(T0 + np.array([3, 6]) * 100_000_000, rec.gps.t_ns).any()
    np.testing.assert_allclose(rec.gps.lat_deg[:3], 42.0 + 1e-5 * np.arange(3))
    assert len(rec.odom.t_ns) == 50
    np.testing.assert_allclose(rec.odom.linear[:, 0], 0.5)
    np.testing.assert_allclose(rec.odom.angular[:, 2], 0.1)
    np.testing.assert_allclose(rec.odom.orientation[0], [0, 0, 0, 1])
    assert rec.camera_info.width == 32 and rec.camera_info.height == 24
    np.testing.assert_allclose(rec.camera_info.K, CAMERA_K)
    np.testing.assert_allclose(rec.camera_info.D, [0.1, 0, 0, 0, 0])
    assert rec.velocity is None and rec.source == str(path)


@pytest.mark.parametrize("fmt", FORMATS)
def test_compressed_images_lazy_and_exact(make_bag, fmt, monkeypatch):
    rec = _read(make_bag(fmt))
    calls = []
    real = bagmod.IMAGE_DECODERS["sensor_msgs/msg/CompressedImage"]
    monkeypatch.setitem(bagmod.IMAGE_DECODERS, "sensor_msgs/msg/CompressedImage", lambda m: calls.append(1) or real(m))
    assert len(rec.images) == 5
    np.testing.assert_array_equal(rec.images.stamps(), T0 + 100_000_000 * np.arange(5))
    assert calls == []  # stamps without decoding
    frames = rec.images.frames()
    t, img = next(frames)
    assert len(calls) == 1  # one decode per frame taken
    assert t == T0
    np.testing.assert_array_equal(img, shifted(0))  # PNG: exact, BGR order
    rest = list(frames)
    assert [t for t, _ in rest] == list(T0 + 100_000_000 * np.arange(1, 5))
    np.testing.assert_array_equal(rest[-1][1], shifted(4))


def test_a_ros2_bag_without_message_definitions_is_read_with_the_humble_typestore(tmp_path):
    """Older rosbag2 bags (before Iron) carry no message definitions: their types come from ROS2_HUMBLE."""
    from rosbags.rosbag2 import Reader as Reader2
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as Writer2
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    imu_t = ts.types["sensor_msgs/msg/Imu"]
    path = tmp_path / "humble"
    with Writer2(path, version=8, storage_plugin=StoragePlugin.SQLITE3) as writer:
        conn = writer.add_connection("/imu/data", imu_t.__msgtype__, typestore=ts)
        for i in range(3):
            msg = imu_t(
                header=ts.types["std_msgs/msg/Header"](
                    stamp=ts.types["builtin_interfaces/msg/Time"](sec=1, nanosec=i * 5_000_000), frame_id="imu"
                ),
                orientation=ts.types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
                orientation_covariance=np.zeros(9),
                angular_velocity=ts.types["geometry_msgs/msg/Vector3"](x=0.1 * i, y=0.0, z=0.0),
                angular_velocity_covariance=np.zeros(9),
                linear_acceleration=ts.types["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=9.81),
                linear_acceleration_covariance=np.zeros(9),
            )
            writer.write(conn, 1_000_000_000 + i * 5_000_000, ts.serialize_cdr(msg, imu_t.__msgtype__))
    with sqlite3.connect(next(path.glob("*.db3"))) as db:  # as a Humble recorder writes it: no definitions
        db.execute("DELETE FROM message_definitions")
    with Reader2(path) as reader:
        assert all(c.msgdef.data == "" for c in reader.connections)
    rec = bagmod.read_bag(path, required=("imu",))
    np.testing.assert_allclose(rec.imu.gyro[:, 0], [0.0, 0.1, 0.2])


def test_lazy_frames_leave_the_decoding_to_the_caller(make_bag, monkeypatch):
    rec = _read(make_bag("mcap"))
    calls = []
    real = bagmod.IMAGE_DECODERS["sensor_msgs/msg/CompressedImage"]
    monkeypatch.setitem(bagmod.IMAGE_DECODERS, "sensor_msgs/msg/CompressedImage", lambda m: calls.append(1) or real(m))
    lazy = list(rec.images.lazy_frames())
    assert calls == [] and [t for t, _ in lazy] == list(T0 + 100_000_000 * np.arange(5))
    np.testing.assert_array_equal(lazy[4][1](), shifted(4))
    assert len(calls) == 1


@pytest.mark.parametrize("encoding", ["rgb8", "bgr8", "mono8"])
def test_raw_image_encodings(make_bag, encoding):
    grey = FRAME_BGR[..., 1].copy()

    def tweak(topics, f):
        img = grey if encoding == "mono8" else FRAME_BGR
        topics["/camera/raw"] = ("sensor_msgs/msg/Image", [(T0, f.raw(T0, img, encoding, pad=3))])

    rec = _read(make_bag("mcap", tweak), topics=Topics(image="/camera/raw"))
    [(t, img)] = list(rec.images.frames())
    np.testing.assert_array_equal(img, grey if encoding == "mono8" else FRAME_BGR)


def test_jpeg_compressed_decodes_close(make_bag):
    def tweak(topics, f):
        topics["/camera/color/image_raw/compressed"] = (
            "sensor_msgs/msg/CompressedImage",
            [(T0, f.compressed(T0, FRAME_BGR, "jpg"))],
        )

    rec = _read(make_bag("sqlite3", tweak))
    [(_, img)] = list(rec.images.frames())
    assert img.shape == FRAME_BGR.shape
    assert np.abs(img.astype(int) - FRAME_BGR).mean() < 8


def test_corrupt_compressed_frame_is_one_line_error(make_bag):
    def tweak(topics, f):
        msg = f.compressed(T0, FRAME_BGR)
        msg.data = np.frombuffer(b"not an image at all", np.uint8)
        topics["/camera/color/image_raw/compressed"] = ("sensor_msgs/msg/CompressedImage", [(T0, msg)])

    rec = _read(make_bag("mcap", tweak))
    with pytest.raises(RecordingError, match="cannot be decoded"):
        list(rec.images.frames())


def test_unsupported_encoding(make_bag):
    def tweak(topics, f):
        msg = f.raw(T0, FRAME_BGR, "bgr8")
        msg.encoding = "yuv422"
        topics["/camera/raw"] = ("sensor_msgs/msg/Image", [(T0, msg)])

    rec = _read(make_bag("mcap", tweak), topics=Topics(image="/camera/raw"))
    with pytest.raises(RecordingError, match="encoding 'yuv422' is not supported"):
        next(rec.images.frames())


def test_trial_meta_in_ros2_folder(make_bag):
    rec = _read(make_bag("mcap", trial_meta={"trial_id": "dirt_1.0_r000", "speed_mps": 1.0}))
    assert rec.metadata["trial_id"] == "dirt_1.0_r000" and rec.metadata["schema_version"] == 1
    assert _read(make_bag("sqlite3")).metadata == {}


def test_zero_header_stamp_falls_back_to_receive_time(make_bag):
    def tweak(topics, f):
        msgtype, msgs = topics["/odom"]
        t, msg = msgs[0]
        msg.header.stamp.sec, msg.header.stamp.nanosec = 0, 0
        msgs[0] = (t, msg)

    rec = _read(make_bag("ros1", tweak))
    assert rec.odom.t_ns[0] == T0 + 1_000_000  # receive time (stamp + 1 ms in the fixture)
    assert rec.odom.t_ns[1] == T0 + 20_000_000


@pytest.mark.parametrize("fmt", FORMATS)
def test_list_topics(make_bag, fmt):
    topics = list_topics(make_bag(fmt))
    assert topics["/imu/data"] == "sensor_msgs/msg/Imu"
    assert topics["/camera/raw"] == "sensor_msgs/msg/Image"
    assert len(topics) == 6


def test_explicit_missing_topic_lists_bag_topics(make_bag):
    path = make_bag("mcap")
    with pytest.raises(
        RecordingError,
        match=r"imu topic '/imu/other' is not in the bag, which has sensor_msgs/msg/Imu topic\(s\) '/imu/data'.*--imu",
    ):
        read_recording(path, topics=Topics(imu="/imu/other"))


def test_required_default_topic_missing(make_bag):
    path = make_bag("mcap", lambda topics, f: topics.pop("/odom"))
    with pytest.raises(RecordingError, match=r"odom topic '/odom' is not in the bag, which has no nav_msgs/.*--odom"):
        read_recording(path, require=["odom"])


@pytest.mark.filterwarnings("ignore:.*dropped 2 of 10 GPS")
def test_default_topic_missing_falls_back_to_the_only_topic_of_its_type(make_bag):
    def tweak(topics, f):
        topics["/fix"] = topics.pop("/gps/fix")

    path = make_bag("ros1", tweak)
    with pytest.warns(RecordingWarning, match=r"no /gps/fix in bag\d+\.bag; reading the only .*NavSatFix topic, /fix"):
        rec = read_recording(path)
    assert len(rec.gps.t_ns) == 8 and rec.imu is not None
    assert len(_read(path, topics=Topics(gps="/fix")).gps.t_ns) == 8


def test_empty_topic_string_skips_stream(make_bag):
    rec = read_recording(make_bag("mcap"), topics=Topics(gps="", image=""))
    assert rec.gps is None and rec.images is None and rec.odom is not None


def test_wrong_message_type(make_bag):
    with pytest.raises(
        RecordingError,
        match=r"'/odom' is nav_msgs/msg/Odometry, but the imu stream needs sensor_msgs/msg/Imu",
    ):
        read_recording(make_bag("mcap"), topics=Topics(imu="/odom"))


def test_topic_without_messages(make_bag):
    path = make_bag("mcap", lambda topics, f: topics.update({"/imu/data": ("sensor_msgs/msg/Imu", [])}))
    with pytest.raises(RecordingError, match=r"imu topic '/imu/data' has no messages"):
        read_recording(path)


def test_all_gps_without_fix(make_bag):
    def tweak(topics, f):
        topics["/gps/fix"] = ("sensor_msgs/msg/NavSatFix", [(T0, f.fix(T0, 1.0, 2.0, 3.0, status=-1))])

    with pytest.raises(RecordingError, match="none of the 1 GPS messages has a fix"):
        read_recording(make_bag("ros1", tweak))


def test_ros2_bag_without_type_definitions_uses_default_typestore(make_bag):
    path = make_bag("sqlite3")
    db = next(path.glob("*.db3"))
    with sqlite3.connect(db) as con:
        con.execute("DELETE FROM message_definitions")
    assert bagmod.DEFAULT_TYPESTORE.name == "ROS2_HUMBLE"
    rec = _read(path)
    assert len(rec.imu.t_ns) == 200 and len(rec.gps.t_ns) == 8


def test_file_inside_ros2_folder_and_bare_mcap(make_bag):
    path = make_bag("mcap")
    mcap = next(path.glob("*.mcap"))
    assert _read(mcap).metadata == {} and len(_read(path / "metadata.yaml").imu.t_ns) == 200
    bare = path.parent / "bare.mcap"
    bare.write_bytes(mcap.read_bytes())
    assert len(_read(bare).odom.t_ns) == 50


def _truncate(path, keep=0.5):
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])


@pytest.mark.parametrize(
    ("fmt", "damage"),
    [
        ("ros1", lambda p: p.write_bytes(b"#ROSBAG V2.0\n" + b"\x00garbage" * 50)),
        ("ros1", lambda p: p.write_bytes(b"not a bag")),
        ("ros1", _truncate),
        ("mcap", lambda p: next(p.glob("*.mcap")).write_bytes(b"\x89MCAP0\r\n" + b"junk" * 40)),
        ("mcap", lambda p: _truncate(next(p.glob("*.mcap")), 0.6)),
        ("sqlite3", lambda p: next(p.glob("*.db3")).write_bytes(b"garbage" * 100)),
        ("sqlite3", lambda p: (p / "metadata.yaml").write_text("rosbag2_bagfile_information: [unclosed")),
        ("sqlite3", lambda p: (p / "metadata.yaml").write_text("just: a mapping\n")),
    ],
)
@pytest.mark.filterwarnings("ignore::stability_nav.io.validate.RecordingWarning")
def test_corrupt_bag_is_one_line_recording_error(make_bag, fmt, damage):
    path = make_bag(fmt)
    damage(path)
    with pytest.raises(RecordingError) as info:
        rec = read_recording(path)
        list(rec.images.frames())  # a bag damaged past its samples fails when the frames are read
    assert "\n" not in str(info.value)
    assert str(path) in str(info.value) or path.name in str(info.value)


def _damage_message_length(path):
    """Overwrite the record length of one IMU message inside the mcap's chunk (a damaged middle)."""
    mcap = next(path.glob("*.mcap"))
    data = bytearray(mcap.read_bytes())
    log_time = T0 + 100 * 5_000_000 + 1_000_000  # receive time of IMU message 100
    # Message record: opcode 0x05, u64 length, u16 channel id, u32 sequence, u64 log_time, ...
    at = data.find(struct.pack("<Q", log_time)) - 4 - 2 - 8
    assert at > 0 and data[at - 1] == 0x05
    data[at : at + 8] = b"\xff" * 8
    mcap.write_bytes(bytes(data))


def test_damaged_mcap_middle_is_a_recording_error_naming_the_file(make_bag):
    """rosbags raises OverflowError here, an exception no reader lists: it must still be the project's error."""
    path = make_bag("mcap")
    _damage_message_length(path)
    with pytest.raises(RecordingError, match=r"is not a readable ROS bag \(OverflowError: ") as info:
        read_recording(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)
    assert isinstance(info.value.__cause__, OverflowError)


def test_any_back_end_exception_while_reading_becomes_a_recording_error(make_bag, monkeypatch):
    path = make_bag("mcap")

    def broken(self, *args, **kwargs):
        raise ZeroDivisionError("deep inside the storage plugin")

    monkeypatch.setattr(bagmod.AnyReader, "messages", broken)
    with pytest.raises(RecordingError, match=r"not a readable ROS bag \(ZeroDivisionError: deep inside"):
        read_recording(path)


def test_project_errors_raised_while_the_bag_is_open_pass_through(make_bag):
    """A missing topic is found while the bag is open; it keeps its own message (not 'not a readable bag')."""
    with pytest.raises(RecordingError, match=r"the imu topic '/nope' is not in the bag") as info:
        read_recording(make_bag("mcap"), topics=Topics(imu="/nope"))
    assert "not a readable" not in str(info.value)


def test_grey_decoding_reads_a_jpeg_as_its_luma_and_leaves_other_formats_as_they_are():
    from types import SimpleNamespace

    import cv2

    rng = np.random.default_rng(0)
    img = cv2.GaussianBlur(rng.integers(0, 255, (48, 64, 3), dtype=np.uint8), (5, 5), 0)
    jpeg = SimpleNamespace(format="rgb8; jpeg compressed bgr8", data=cv2.imencode(".jpg", img)[1].tobytes())
    grey = bagmod.decode_compressed(jpeg, grey=True)
    assert grey.shape == (48, 64) and grey.dtype == np.uint8
    np.testing.assert_array_equal(grey, cv2.imdecode(np.frombuffer(jpeg.data, np.uint8), cv2.IMREAD_GRAYSCALE))
    colour = bagmod.decode_compressed(jpeg)
    assert colour.shape == (48, 64, 3)  # luma of the JPEG, within rounding of the colour decode's grey
    assert np.abs(cv2.cvtColor(colour, cv2.COLOR_BGR2GRAY).astype(int) - grey).max() <= 2
    png = SimpleNamespace(format="png", data=cv2.imencode(".png", img)[1].tobytes())
    np.testing.assert_array_equal(bagmod.decode_compressed(png, grey=True), img)  # not a JPEG: as it is


def test_the_labeller_asks_the_bag_for_grey_frames(make_bag, monkeypatch):
    from stability_nav.estimator.labels.c3 import image_frames

    rec = _read(make_bag("mcap"))
    flags = []
    real = bagmod.IMAGE_DECODERS["sensor_msgs/msg/CompressedImage"]
    monkeypatch.setitem(
        bagmod.IMAGE_DECODERS, "sensor_msgs/msg/CompressedImage", lambda m, grey=False: flags.append(grey) or real(m)
    )
    _, decode = next(iter(image_frames(rec.images)))
    decode()
    assert flags == [True]
