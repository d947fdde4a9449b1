"""The real Husky ROS 1 bag in ../shared/testdata/rosbag: IMU, odometry, GPS, rates, mounting, resampling."""

from __future__ import annotations

import numpy as np
import pytest

from stability_nav.errors import RecordingError
from stability_nav.io.mounting import HUSKY_OUTDOOR_MOUNTING, gravity_alignment_rotation
from stability_nav.io.readers import list_topics, read_recording
from stability_nav.topics import Topics
from tests.support.io_fixtures import HUSKY_BAG, require_shared

HUSKY_TOPICS = Topics(gps="/fix", odom="/husky_velocity_controller/odom")


@pytest.fixture(scope="module")
def husky():
    return read_recording(require_shared(HUSKY_BAG), topics=HUSKY_TOPICS, rate_hz=None)


def test_topics():
    assert list_topics(require_shared(HUSKY_BAG)) == {
        "/fix": "sensor_msgs/msg/NavSatFix",
        "/husky_velocity_controller/odom": "nav_msgs/msg/Odometry",
        "/imu/data": "sensor_msgs/msg/Imu",
    }


def test_counts_and_rates(husky):
    assert len(husky.imu.t_ns) == 11865 and len(husky.odom.t_ns) == 3952 and len(husky.gps.t_ns) == 989
    assert husky.imu.rate_hz == pytest.approx(30.0, rel=0.01)
    assert 1e9 / np.median(np.diff(husky.odom.t_ns)) == pytest.approx(10.0, rel=0.02)
    assert 1e9 / np.median(np.diff(husky.gps.t_ns)) == pytest.approx(2.5, rel=0.01)
    assert (husky.imu.t_ns[-1] - husky.imu.t_ns[0]) / 1e9 == pytest.approx(395, abs=1)
    np.testing.assert_allclose([husky.gps.lat_deg.mean(), husky.gps.lon_deg.mean()], [42.3765, -71.1474], atol=2e-3)
    assert husky.odom.linear[:, 0].mean() == pytest.approx(0.9, abs=0.1)
    assert husky.imu.orientation is not None and husky.images is None and husky.metadata == {}


def test_gravity_raw_on_plus_y(husky):
    mean = husky.imu.accel.mean(axis=0)
    assert mean[1] == pytest.approx(9.8, abs=0.2) and abs(mean[0]) < 0.5 and abs(mean[2]) < 0.5


@pytest.mark.parametrize("mounting", [HUSKY_OUTDOOR_MOUNTING, "auto"])
def test_gravity_on_plus_z_after_mounting(mounting):
    rec = read_recording(require_shared(HUSKY_BAG), topics=HUSKY_TOPICS, imu_to_body=mounting, rate_hz=None)
    mean = rec.imu.accel.mean(axis=0)
    assert mean[2] == pytest.approx(9.8, abs=0.2) and np.hypot(mean[0], mean[1]) < 0.5


def test_mounting_matches_wheel_odometry():
    """Body z gyro follows the odometry yaw rate; body x accel follows d(v_x)/dt."""
    rec = read_recording(
        require_shared(HUSKY_BAG), topics=HUSKY_TOPICS, imu_to_body=HUSKY_OUTDOOR_MOUNTING, rate_hz=None
    )
    t_imu, t_odom = rec.imu.t_ns.astype(float), rec.odom.t_ns.astype(float)
    gz = np.interp(t_odom, t_imu, rec.imu.gyro[:, 2])
    assert np.corrcoef(gz, rec.odom.angular[:, 2])[0, 1] > 0.8
    kernel = np.ones(10) / 10
    ax = np.convolve(np.interp(t_odom, t_imu, rec.imu.accel[:, 0]), kernel, "same")
    dv = np.convolve(np.gradient(rec.odom.linear[:, 0], t_odom / 1e9), kernel, "same")
    assert np.corrcoef(ax, dv)[0, 1] > 0.3


def test_auto_alignment_is_gravity_alignment_of_raw(husky):
    R = gravity_alignment_rotation(husky.imu.accel)
    np.testing.assert_allclose(R @ [0, 1, 0], [0, 0, 1], atol=0.05)


def test_30hz_refused_then_resampled_to_200hz():
    path = require_shared(HUSKY_BAG)
    with pytest.raises(RecordingError, match=r"runs at 30.01 Hz, expected 200 Hz.*resample=True \(CLI --resample\)"):
        read_recording(path, topics=HUSKY_TOPICS)
    rec = read_recording(path, topics=HUSKY_TOPICS, resample=True, imu_to_body=HUSKY_OUTDOOR_MOUNTING)
    assert rec.imu.rate_hz == pytest.approx(200.0)
    np.testing.assert_array_equal(np.diff(rec.imu.t_ns), 5_000_000)
    span = (rec.imu.t_ns[-1] - rec.imu.t_ns[0]) / 1e9
    assert len(rec.imu.t_ns) == pytest.approx(span * 200 + 1, abs=1)
    assert rec.imu.orientation.shape == (len(rec.imu.t_ns), 4)
    assert len(rec.gps.t_ns) == 989  # other streams keep their own rate
