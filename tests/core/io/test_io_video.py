"""Video files: container frame times, lazy frames, a separate pose/velocity source, corrupt files."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from stability_nav.errors import RecordingError
from stability_nav.io.readers import detect_kind, read_recording
from stability_nav.io.validate import RecordingWarning
from stability_nav.io.video import VideoImageSource
from stability_nav.topics import Topics
from tests.support.io_fixtures import BOREALTC, T0, require_shared

FRAME_MS = 50.0  # 20 fps fixture


def test_video_frames_and_container_times(video_file):
    rec = read_recording(video_file)
    assert detect_kind(video_file) == "video"
    assert rec.imu is None and rec.gps is None and len(rec.images) == 10
    np.testing.assert_array_equal(rec.images.stamps(), np.rint(np.arange(10) * FRAME_MS * 1e6).astype(np.int64))
    frames = list(rec.images.frames())
    assert [t for t, _ in frames] == list(rec.images.stamps())
    grey = [int(np.median(img)) for _, img in frames]
    assert frames[0][1].shape == (24, 32, 3) and frames[0][1].dtype == np.uint8
    np.testing.assert_allclose(grey, 20 * np.arange(10), atol=4)  # MJPG is lossy


def test_video_start_ns_shifts_stamps(video_file):
    src = VideoImageSource(video_file, start_ns=7_000)
    assert src.stamps()[0] == 7_000 and next(src.frames())[0] == 7_000
    rec = read_recording(video_file, video_start_ns=T0)
    assert rec.images.stamps()[1] == T0 + 50_000_000


def test_video_with_pose_bag(video_file, make_bag):
    bag = make_bag("mcap")
    with pytest.warns(RecordingWarning, match="assuming its first frame is at the pose source's first stamp"):
        rec = read_recording(video_file, pose_source=bag, topics=Topics(gps=""))
    assert rec.images.stamps()[0] == T0  # the bag's first stamp
    assert len(rec.imu.t_ns) == 200 and len(rec.odom.t_ns) == 50 and rec.camera_info is not None
    assert rec.source == str(video_file)


def test_video_with_pose_and_velocity_csv(video_file):
    run = require_shared(BOREALTC / "SNOW" / "imu_00.csv")
    rec = read_recording(video_file, pose_source=run, velocity_source=run, resample=True, video_start_ns=0)
    assert rec.imu.rate_hz == pytest.approx(200.0) and rec.velocity is not None


def test_velocity_source_from_odometry(make_bag):
    run = require_shared(BOREALTC / "ICE" / "imu_03.csv")
    bag = make_bag("ros1")
    with pytest.warns(RecordingWarning, match="GPS"):
        rec = read_recording(run, velocity_source=bag, resample=True)
    np.testing.assert_allclose(rec.velocity.v_body, [[0.5, 0.0]] * 50)


def test_require_missing_stream(video_file):
    with pytest.raises(RecordingError, match=r"no imu stream \(it has \['images'\]\).*pose_source"):
        read_recording(video_file, require=["imu"])


def test_corrupt_video(tmp_path, video_file):
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(b"\x00\x00\x00\x18ftypmp42" + b"garbage" * 100)
    with pytest.raises(RecordingError, match=r"cannot be opened as a video"):
        read_recording(bad)
    empty = tmp_path / "empty.avi"
    cv2.VideoWriter(str(empty), cv2.VideoWriter_fourcc(*"MJPG"), 20.0, (32, 24)).release()
    with pytest.raises(RecordingError, match=r"cannot be opened as a video|has no decodable video frame"):
        read_recording(empty)
    truncated = tmp_path / "truncated.avi"
    truncated.write_bytes(video_file.read_bytes()[:300])
    with pytest.raises(RecordingError) as info:
        read_recording(truncated)
    assert "\n" not in str(info.value)
