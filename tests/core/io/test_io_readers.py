"""Dispatch of read_recording / list_topics on what the path is, and argument errors."""

from __future__ import annotations

import pytest

from stability_nav.errors import ConfigError, RecordingError
from stability_nav.io.readers import detect_kind, list_topics, read_recording
from stability_nav.topics import Topics


def test_detect_kind(make_bag, video_file, tmp_path):
    ros2 = make_bag("sqlite3")
    assert detect_kind(ros2) == "ros2" and detect_kind(ros2 / "metadata.yaml") == "ros2"
    assert detect_kind(next(ros2.glob("*.db3"))) == "ros2"
    assert detect_kind(make_bag("ros1")) == "ros1"
    assert detect_kind(video_file) == "video"
    (tmp_path / "imu_00.csv").write_text("time,wx,wy,wz,ax,ay,az\n")
    assert detect_kind(tmp_path / "imu_00.csv") == "csv"


def test_unknown_and_missing_paths(tmp_path):
    with pytest.raises(RecordingError, match=r"recording '.*nope.bag' does not exist"):
        read_recording(tmp_path / "nope.bag")
    other = tmp_path / "notes.txt"
    other.write_text("hello")
    with pytest.raises(RecordingError, match=r"is not a recording: expected a ROS 2 bag folder"):
        read_recording(other)
    empty = tmp_path / "empty_dir"
    empty.mkdir()
    with pytest.raises(RecordingError, match="is not a recording"):
        read_recording(empty)


def test_list_topics_needs_a_bag(video_file):
    with pytest.raises(RecordingError, match=r"is a video recording, which has no topics"):
        list_topics(video_file)


def test_require(make_bag):
    path = make_bag("mcap")
    with pytest.raises(ConfigError, match=r"unknown stream\(s\) \['wheels'\] in require"):
        read_recording(path, topics=Topics(gps=""), require=["wheels"])
    with pytest.raises(RecordingError, match=r"no velocity stream"):
        read_recording(path, topics=Topics(gps=""), require=["velocity"])
    rec = read_recording(path, topics=Topics(gps=""), require=["imu", "odom", "images", "camera_info"])
    assert rec.images is not None


def test_pose_source_fills_only_missing_streams(make_bag):
    main = make_bag("mcap", lambda topics, f: topics.pop("/odom"))
    pose = make_bag("ros1", lambda topics, f: topics["/imu/data"][1].pop())
    rec = read_recording(main, topics=Topics(gps=""), pose_source=pose)
    assert len(rec.imu.t_ns) == 200  # the main recording's IMU wins
    assert len(rec.odom.t_ns) == 50  # filled from the pose source
