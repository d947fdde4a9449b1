"""Resampling onto the uniform window-spec grid, and the IMU rate policy of read_recording."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from stability_nav.errors import RecordingError
from stability_nav.io.readers import read_recording
from stability_nav.io.resample import resample_imu, uniform_grid
from stability_nav.io.validate import RecordingWarning
from stability_nav.recording import ImuStream
from stability_nav.topics import Topics
from tests.support.io_fixtures import T0


def _linear_imu(t_ns, orientation=None):
    t = (t_ns - t_ns[0]) / 1e9
    gyro = np.column_stack([t, 2 * t, -t])
    accel = np.column_stack([np.zeros_like(t), np.ones_like(t), 9.81 + t])
    return ImuStream(t_ns=t_ns, gyro=gyro, accel=accel, orientation=orientation)


def test_uniform_grid_spans_without_passing_end():
    grid = uniform_grid(1_000, 1_000 + 1_000_000_000, 200.0)
    assert len(grid) == 201 and grid[0] == 1_000 and grid[-1] == 1_000 + 1_000_000_000
    np.testing.assert_array_equal(np.diff(grid), 5_000_000)
    assert uniform_grid(0, 12_000_000, 200.0).tolist() == [0, 5_000_000, 10_000_000]
    with pytest.raises(RecordingError, match="must be positive"):
        uniform_grid(0, 10, 0.0)


def test_resample_linear_exact_and_no_extrapolation():
    rng = np.random.default_rng(0)
    t_ns = T0 + np.cumsum(rng.integers(30_000_000, 37_000_000, 40))  # jittery ~30 Hz
    imu = _linear_imu(t_ns.astype(np.int64))
    out = resample_imu(imu, 200.0)
    assert out.rate_hz == pytest.approx(200.0)
    np.testing.assert_array_equal(np.diff(out.t_ns), 5_000_000)
    assert out.t_ns[0] == t_ns[0] and out.t_ns[-1] <= t_ns[-1] < out.t_ns[-1] + 5_000_000
    t = (out.t_ns - t_ns[0]) / 1e9
    np.testing.assert_allclose(out.gyro, np.column_stack([t, 2 * t, -t]), atol=1e-9)  # linear: exact
    np.testing.assert_allclose(out.accel[:, 2], 9.81 + t, atol=1e-9)
    assert out.orientation is None


def test_resample_slerps_orientation():
    t_ns = np.array([0, 100_000_000], np.int64)
    q = Rotation.from_euler("z", [[0], [90]], degrees=True).as_quat()
    out = resample_imu(_linear_imu(t_ns, orientation=q), 20.0)  # 0, 50, 100 ms
    np.testing.assert_allclose(Rotation.from_quat(out.orientation).as_euler("xyz", degrees=True)[:, 2], [0, 45, 90])


def test_resample_warns_about_gaps_and_needs_two_samples():
    t_ns = np.array([0, 5, 10, 15, 100, 105], np.int64) * 1_000_000
    with pytest.warns(RecordingWarning, match="1 gaps longer than 5 sample periods"):
        resample_imu(_linear_imu(t_ns), 200.0)
    with pytest.raises(RecordingError, match="cannot resample an IMU stream of 1 sample"):
        resample_imu(_linear_imu(t_ns[:1]), 200.0)


def _slow_imu(topics, f):
    """Replace the fixture IMU by 60 samples at 50 Hz."""
    msgs = [(T0 + i * 20_000_000, f.imu(T0 + i * 20_000_000, (0.1, 0.0, 0.0), (0.0, 0.0, 9.81))) for i in range(60)]
    topics["/imu/data"] = ("sensor_msgs/msg/Imu", msgs)


def test_rate_policy_refuses_then_resamples(make_bag):
    path = make_bag("mcap", _slow_imu)
    topics = Topics(gps="")
    with pytest.raises(RecordingError, match=r"stream 'imu' runs at 50.00 Hz, expected 200 Hz.*--resample"):
        read_recording(path, topics=topics)
    rec = read_recording(path, topics=topics, resample=True)
    assert rec.imu.rate_hz == pytest.approx(200.0) and len(rec.imu.t_ns) == 59 * 4 + 1
    assert read_recording(path, topics=topics, rate_hz=None).imu.rate_hz == pytest.approx(50.0)
    assert read_recording(path, topics=topics, rate_hz=50.0).imu.rate_hz == pytest.approx(50.0)
