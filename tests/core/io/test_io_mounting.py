"""IMU mounting rotations: axis mappings, roll/pitch/yaw, gravity alignment, applying them to a stream."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from stability_nav.errors import ConfigError, RecordingError
from stability_nav.io.mounting import (
    check_rotation,
    gravity_alignment_rotation,
    parse_mounting,
    rotate_imu,
    rotation_from_axes,
    rotation_from_rpy,
)
from stability_nav.io.readers import read_recording
from stability_nav.recording import ImuStream
from stability_nav.topics import Topics
from tests.support.io_fixtures import T0


def test_axis_mapping_rows_and_equivalent_rpy():
    R = rotation_from_axes("-z,-x,y")
    np.testing.assert_array_equal(R, [[0, 0, -1], [-1, 0, 0], [0, 1, 0]])
    np.testing.assert_allclose(R @ [0, 9.81, 0], [0, 0, 9.81])  # gravity on IMU +y -> body +z
    np.testing.assert_allclose(rotation_from_rpy(90, 0, -90), R, atol=1e-12)
    np.testing.assert_allclose(parse_mounting("rpy:90,0,-90"), R, atol=1e-12)
    np.testing.assert_allclose(parse_mounting(" x, -z, +y "), rotation_from_rpy(90, 0, 0), atol=1e-12)
    np.testing.assert_array_equal(parse_mounting("x,y,z"), np.eye(3))


@pytest.mark.parametrize(
    ("spec", "match"),
    [
        ("x,y", "malformed"),
        ("x,y,w", "malformed"),
        ("x,x,z", "uses an axis twice"),
        ("x,y,-z", "mirror image"),
        ("rpy:1,2", "rpy:roll,pitch,yaw"),
    ],
)
def test_bad_mapping(spec, match):
    with pytest.raises(ConfigError, match=match):
        parse_mounting(spec)


def test_check_rotation():
    with pytest.raises(ConfigError, match=r"\(3, 3\) rotation, found shape \(2, 2\)"):
        check_rotation(np.eye(2))
    with pytest.raises(ConfigError, match="not a proper rotation"):
        check_rotation(np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(ConfigError, match="not a proper rotation"):
        check_rotation(2 * np.eye(3))


@pytest.mark.parametrize("seed", range(5))
def test_gravity_alignment_takes_mean_to_plus_z(seed):
    rng = np.random.default_rng(seed)
    tilt = Rotation.random(random_state=seed).as_matrix()
    accel = (tilt @ [0, 0, 9.81]) + 0.3 * rng.standard_normal((500, 3))
    R = gravity_alignment_rotation(accel)
    check_rotation(R)
    m = R @ accel.mean(axis=0)
    np.testing.assert_allclose(m / np.linalg.norm(m), [0, 0, 1], atol=1e-12)
    # smallest rotation: its axis is horizontal (no yaw component)
    assert abs(Rotation.from_matrix(R).as_rotvec()[2]) < 1e-9


def test_gravity_alignment_edge_cases():
    np.testing.assert_allclose(gravity_alignment_rotation([0, 0, 9.8]), np.eye(3))
    np.testing.assert_allclose(gravity_alignment_rotation([0, 0, -9.8]) @ [0, 0, -9.8], [0, 0, 9.8])
    with pytest.raises(RecordingError, match="too small to find gravity"):
        gravity_alignment_rotation(np.zeros((10, 3)))


def test_rotate_imu_vectors_and_orientation():
    R = rotation_from_axes("-z,-x,y")
    # the body yawed by 0 and 30 deg; the IMU sits on it rotated: R_world_imu = R_world_body @ R_body_imu
    q_world_imu = Rotation.from_euler("z", [[0], [30]], degrees=True) * Rotation.from_matrix(R)
    imu = ImuStream(
        t_ns=np.array([0, 1]),
        gyro=np.array([[0, 1.0, 0], [0, 0, 1.0]]),
        accel=np.array([[0, 9.81, 0], [0, 9.81, 0]]),
        orientation=q_world_imu.as_quat(),
    )
    out = rotate_imu(imu, R)
    np.testing.assert_allclose(out.gyro, [[0, 0, 1.0], [-1.0, 0, 0]])
    np.testing.assert_allclose(out.accel, [[0, 0, 9.81]] * 2)
    yaw = Rotation.from_quat(out.orientation).as_euler("xyz", degrees=True)
    np.testing.assert_allclose(yaw, [[0, 0, 0], [0, 0, 30]], atol=1e-9)


def _gravity_on_y(topics, f):
    msgs = [(T0 + i * 5_000_000, f.imu(T0 + i * 5_000_000, (0.0, 0.2, 0.0), (0.1, 9.81, 0.0))) for i in range(200)]
    topics["/imu/data"] = ("sensor_msgs/msg/Imu", msgs)


@pytest.mark.parametrize("mounting", ["-z,-x,y", "rpy:90,0,-90", "matrix"])
def test_read_recording_applies_mounting(make_bag, mounting):
    path = make_bag("ros1", _gravity_on_y)
    imu_to_body = rotation_from_axes("-z,-x,y") if mounting == "matrix" else mounting
    rec = read_recording(path, topics=Topics(gps=""), imu_to_body=imu_to_body)
    np.testing.assert_allclose(rec.imu.accel[0], [0, -0.1, 9.81], atol=1e-12)
    np.testing.assert_allclose(rec.imu.gyro[0], [0, 0, 0.2], atol=1e-12)  # IMU +y yaw rate -> body yaw


def test_read_recording_auto_alignment(make_bag):
    rec = read_recording(make_bag("mcap", _gravity_on_y), topics=Topics(gps=""), imu_to_body="auto")
    m = rec.imu.accel.mean(axis=0)
    np.testing.assert_allclose(m / np.linalg.norm(m), [0, 0, 1], atol=1e-12)
    with pytest.raises(ConfigError, match="malformed"):
        read_recording(make_bag("mcap"), topics=Topics(gps=""), imu_to_body="sideways")
