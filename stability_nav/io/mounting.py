"""IMU mounting: the rotation taking IMU-frame vectors into the body frame (x forward, y left, z up).

``R = imu_to_body`` is a 3x3 proper rotation with ``v_body = R @ v_imu``; readers apply it to gyro and accel,
and turn the IMU's orientation ``q_world_imu`` into ``q_world_body = q_world_imu * R.T``. Ways to write it:

* **Axis mapping** ``"-z,-x,y"``: for body x, y, z in turn, the IMU axis (with sign) pointing the same way.
  ``"-z,-x,y"`` says body x = -IMU z, body y = -IMU x, body z = IMU y, i.e. the rows of ``R`` are
  ``(0,0,-1), (-1,0,0), (0,1,0)``. A mapping that is a mirror image (determinant -1) is refused.
  :data:`HUSKY_OUTDOOR_MOUNTING` is this mapping: in ``shared/testdata/rosbag/husky_outdoor_gps.bag`` the IMU
  reads gravity on +y, the yaw rate of the wheel odometry on +y (correlation 0.86), forward acceleration
  on -z (0.44 with d(v_x)/dt) and centripetal acceleration on -x (0.38 with v_x * w_z).
* **Roll, pitch, yaw** ``"rpy:90,0,-90"`` (degrees): the IMU frame's orientation in the body frame, as a URDF
  joint ``<origin rpy>`` gives it: ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``. ``"rpy:90,0,-90"`` equals
  ``"-z,-x,y"``; ``"rpy:90,0,0"`` equals ``"x,-z,y"``.
* **Gravity alignment** (CLI ``--imu-align auto``): :func:`gravity_alignment_rotation` estimates the smallest
  rotation that takes the mean measured specific force to +z. Yaw about gravity stays unobservable, so it only
  fixes roll and pitch: use it when the IMU's x axis already points forward.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from stability_nav.errors import ConfigError, RecordingError
from stability_nav.recording import ImuStream

_AXES = {"x": 0, "y": 1, "z": 2}

#: IMU mounting of the real Husky bag in ``shared/testdata/rosbag`` (see the module docstring).
HUSKY_OUTDOOR_MOUNTING = "-z,-x,y"

#: Mean specific force below this (m/s^2) carries no usable gravity direction.
MIN_GRAVITY_MPS2 = 1.0


def rotation_from_axes(spec: str) -> np.ndarray:
    """Rotation from an axis mapping like ``"x,-z,y"`` (see the module docstring).

    Returns:
        (3, 3) float64 rotation, IMU frame -> body frame.

    Raises:
        ConfigError: Malformed spec, an axis used twice, or a mirror image.
    """
    parts = [p.strip().lower() for p in spec.split(",")]
    rows = []
    for part in parts:
        sign, axis = (-1.0, part[1:]) if part.startswith("-") else (1.0, part.lstrip("+"))
        if axis not in _AXES:
            break
        row = np.zeros(3)
        row[_AXES[axis]] = sign
        rows.append(row)
    if len(parts) != 3 or len(rows) != 3:
        raise ConfigError(
            f"IMU axis mapping {spec!r} is malformed; write three signed IMU axes for body x,y,z, e.g. '-z,-x,y'"
        )
    R = np.array(rows)
    if round(abs(np.linalg.det(R))) != 1:
        raise ConfigError(f"IMU axis mapping {spec!r} uses an axis twice; use each of x, y, z once")
    if np.linalg.det(R) < 0:
        raise ConfigError(f"IMU axis mapping {spec!r} is a mirror image (left-handed); flip the sign of one axis")
    return R


def rotation_from_rpy(roll_deg: float, pitch_deg: float, yaw_deg: float) -> np.ndarray:
    """Rotation ``Rz(yaw) @ Ry(pitch) @ Rx(roll)`` from URDF-style roll, pitch, yaw in degrees.

    Returns:
        (3, 3) float64 rotation, IMU frame -> body frame.
    """
    from scipy.spatial.transform import Rotation  # scipy loads in ~0.3 s: only where a rotation is built

    return Rotation.from_euler("xyz", [roll_deg, pitch_deg, yaw_deg], degrees=True).as_matrix()


def parse_mounting(spec: str) -> np.ndarray:
    """Rotation from ``"x,-z,y"`` (axis mapping) or ``"rpy:R,P,Y"`` (degrees); see the module docstring.

    Raises:
        ConfigError: The text is neither form.
    """
    text = spec.strip()
    if text.lower().startswith("rpy:"):
        try:
            roll, pitch, yaw = (float(v) for v in text[4:].split(","))
        except ValueError as err:
            raise ConfigError(f"IMU mounting {spec!r} is malformed; write 'rpy:roll,pitch,yaw' in degrees") from err
        return rotation_from_rpy(roll, pitch, yaw)
    return rotation_from_axes(text)


def check_rotation(R: np.ndarray) -> np.ndarray:
    """Return ``R`` as a float64 (3, 3) array if it is a proper rotation (orthonormal, det +1).

    Raises:
        ConfigError: Wrong shape, not orthonormal, or a reflection.
    """
    R = np.asarray(R, dtype=np.float64)
    if R.shape != (3, 3):
        raise ConfigError(f"imu_to_body must be a (3, 3) rotation, found shape {R.shape}")
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise ConfigError(f"imu_to_body is not a proper rotation (orthonormal, det +1): {R.tolist()!r}")
    return R


def gravity_alignment_rotation(accel: np.ndarray) -> np.ndarray:
    """Smallest rotation taking the mean of ``accel`` to +z (the body's up axis).

    At rest an accelerometer reads +g along up, and over a whole drive the mean specific force is still
    gravity (the mean acceleration of a drive is (v_end - v_start) / duration, near zero), so passing either
    an at-rest segment or the whole stream works.

    Args:
        accel: (N, 3) or (3,) specific force in the IMU frame (m/s^2).

    Returns:
        (3, 3) rotation ``R`` with ``R @ mean(accel)`` along +z; roll and pitch only (no yaw about z).

    Raises:
        RecordingError: The mean is (near) zero: no gravity in the data (gravity-compensated accel?).
    """
    m = np.asarray(accel, dtype=np.float64).reshape(-1, 3).mean(axis=0)
    norm = float(np.linalg.norm(m))
    if not norm >= MIN_GRAVITY_MPS2:
        raise RecordingError(
            f"mean accel norm is {norm:.3f} m/s^2, too small to find gravity (need >= {MIN_GRAVITY_MPS2:g}); "
            "is the accel gravity-compensated? Give the mounting explicitly instead (e.g. 'x,-z,y')"
        )
    a = m / norm
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(a, z)
    s, c = float(np.linalg.norm(axis)), float(a @ z)
    if s < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(axis / s * np.arctan2(s, c)).as_matrix()


def rotate_imu(imu: ImuStream, imu_to_body: np.ndarray) -> ImuStream:
    """Express ``imu`` in the body frame: gyro and accel rotated, orientation re-based (module docstring)."""
    R = check_rotation(imu_to_body)
    orientation = imu.orientation
    if orientation is not None:
        from scipy.spatial.transform import Rotation

        orientation = (Rotation.from_quat(orientation) * Rotation.from_matrix(R.T)).as_quat()
    return dataclasses.replace(imu, gyro=imu.gyro @ R.T, accel=imu.accel @ R.T, orientation=orientation)
