"""Validation: NaN/inf, unsorted and duplicate stamps, empty streams (through bags and on streams)."""

from __future__ import annotations

import numpy as np
import pytest

from stability_nav.errors import RecordingError
from stability_nav.io.readers import read_recording
from stability_nav.io.validate import (
    RecordingWarning,
    check_finite,
    check_rate,
    check_stamps,
    check_stream,
    sort_stream,
)
from stability_nav.recording import ImuStream, VelocityStream
from stability_nav.topics import Topics
from tests.support.io_fixtures import T0

NO_GPS = Topics(gps="")


def _imu(t_ns, n=None):
    n = len(t_ns) if n is None else n
    return ImuStream(
        t_ns=np.asarray(t_ns, np.int64),
        gyro=np.arange(3 * n, dtype=float).reshape(n, 3),
        accel=np.zeros((n, 3)),
    )


@pytest.mark.parametrize("fmt", ["mcap", "ros1"])
def test_nan_imu_sample_in_bag(make_bag, fmt):
    def tweak(topics, f):
        for i in (7, 9, 30):
            topics["/imu/data"][1][i][1].linear_acceleration.y = float("nan")

    with pytest.raises(
        RecordingError,
        match=r"stream 'imu' has 3 of 200 samples with NaN/inf in 'accel', first at index 7 \(t = 0.035 s",
    ):
        read_recording(make_bag(fmt, tweak), topics=NO_GPS)


def test_inf_odom_sample_in_bag(make_bag):
    def tweak(topics, f):
        topics["/odom"][1][4][1].twist.twist.linear.x = float("inf")

    with pytest.raises(
        RecordingError, match=r"stream 'odom' has 1 of 50 samples with NaN/inf in 'linear', first at index 4"
    ):
        read_recording(make_bag("sqlite3", tweak), topics=NO_GPS)


def _swap_stamps(topics, f, i, j):
    msgs = topics["/imu/data"][1]
    mi, mj = msgs[i][1], msgs[j][1]
    mi.header.stamp, mj.header.stamp = mj.header.stamp, mi.header.stamp


@pytest.mark.parametrize("fmt", ["mcap", "sqlite3", "ros1"])
def test_unsorted_stamps_in_bag_refused_then_sorted(make_bag, fmt):
    path = make_bag(fmt, lambda topics, f: _swap_stamps(topics, f, 10, 11))
    with pytest.raises(
        RecordingError,
        match=r"not strictly increasing \(1 go backwards, 0 duplicates, first at index 11\).*--sort",
    ):
        read_recording(path, topics=NO_GPS)
    with pytest.warns(RecordingWarning, match="sorted 2 out-of-order samples and dropped 0"):
        rec = read_recording(path, topics=NO_GPS, sort=True)
    np.testing.assert_array_equal(rec.imu.t_ns, T0 + 5_000_000 * np.arange(200))
    np.testing.assert_allclose(rec.imu.gyro[10:12, 2], [0.311, 0.310])  # samples moved with their stamps


def test_duplicate_stamps_in_bag(make_bag):
    def tweak(topics, f):
        topics["/imu/data"][1][5][1].header.stamp = topics["/imu/data"][1][4][1].header.stamp

    path = make_bag("mcap", tweak)
    with pytest.raises(RecordingError, match=r"\(0 go backwards, 1 duplicates, first at index 5\)"):
        read_recording(path, topics=NO_GPS)
    with pytest.warns(RecordingWarning, match="dropped 1 with duplicate stamps"):
        assert len(read_recording(path, topics=NO_GPS, sort=True).imu.t_ns) == 199


def test_check_stamps_empty_and_custom_hint():
    with pytest.raises(RecordingError, match=r"src: stream 'imu' is empty"):
        check_stamps("imu", np.array([], np.int64), source="src")
    with pytest.raises(RecordingError, match="re-encode"):
        check_stamps("video", np.array([0, 0]), source="v.mp4", hint="re-encode")


def test_check_finite_names_field_and_first_index():
    v = VelocityStream(t_ns=np.arange(5) * 10**9, v_body=np.zeros((5, 2)))
    v.v_body[3, 1] = np.inf
    with pytest.raises(
        RecordingError,
        match=r"'velocity' has 1 of 5 samples with NaN/inf in 'v_body', first at index 3 \(t = 3.000 s",
    ):
        check_finite("velocity", v, source="x")


def test_check_stream_ok_and_sort_stable():
    imu = _imu([0, 10, 20])
    assert check_stream("imu", imu, source="s") is imu
    messy = _imu([0, 20, 10, 20])
    with pytest.warns(RecordingWarning):
        fixed = sort_stream("imu", messy, source="s")
    np.testing.assert_array_equal(fixed.t_ns, [0, 10, 20])
    np.testing.assert_array_equal(fixed.gyro[:, 0], [0, 6, 3])  # the first of the duplicates kept


def test_check_rate_message():
    check_rate("imu", 203.9, 200.0, source="s")
    with pytest.raises(
        RecordingError,
        match=r"runs at 204.10 Hz, expected 200 Hz \(±2%\); pass resample=True \(CLI --resample\)",
    ):
        check_rate("imu", 204.1, 200.0, source="s")
