"""In-memory recording types shared by readers (``stability_nav.io``) and consumers (estimator).

All times are integer nanoseconds (``t_ns``, int64, strictly increasing after validation); all vectors are
in SI units. IMU vectors are already rotated into the robot body frame (x forward, y left, z up) by the
reader. Quaternions are ``(x, y, z, w)`` as in ROS messages.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from stability_nav.io.trial_meta import TrialMeta


@dataclass(frozen=True)
class ImuStream:
    """IMU samples.

    Attributes:
        t_ns: (N,) int64 stamps (ns).
        gyro: (N, 3) angular rate in the body frame (rad/s).
        accel: (N, 3) specific force in the body frame, gravity included (m/s^2; +9.81 on z at rest).
        orientation: (N, 4) orientation quaternion (x, y, z, w) or None.
    """

    t_ns: np.ndarray
    gyro: np.ndarray
    accel: np.ndarray
    orientation: np.ndarray | None = None

    @property
    def rate_hz(self) -> float:
        """Median sample rate (Hz)."""
        return float(1e9 / np.median(np.diff(self.t_ns))) if len(self.t_ns) > 1 else 0.0


@dataclass(frozen=True)
class GpsStream:
    """GNSS fixes (sensor_msgs/NavSatFix).

    Attributes:
        t_ns: (N,) int64 stamps (ns).
        lat_deg, lon_deg: (N,) WGS-84 latitude / longitude (deg).
        alt_m: (N,) ellipsoidal altitude (m).
    """

    t_ns: np.ndarray
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    alt_m: np.ndarray


@dataclass(frozen=True)
class OdomStream:
    """Odometry (nav_msgs/Odometry): pose in the world/odom frame, twist in the body (child) frame.

    Attributes:
        t_ns: (N,) int64 stamps (ns).
        position: (N, 3) m.
        orientation: (N, 4) quaternion (x, y, z, w).
        linear: (N, 3) body-frame linear velocity (m/s).
        angular: (N, 3) body-frame angular velocity (rad/s).
    """

    t_ns: np.ndarray
    position: np.ndarray
    orientation: np.ndarray
    linear: np.ndarray
    angular: np.ndarray


@dataclass(frozen=True)
class VelocityStream:
    """Body-frame planar velocity from another source (e.g. wheel speeds).

    Attributes:
        t_ns: (N,) int64 stamps (ns).
        v_body: (N, 2) body-frame (vx, vy) in m/s.
    """

    t_ns: np.ndarray
    v_body: np.ndarray


@dataclass(frozen=True)
class CameraInfo:
    """Pinhole intrinsics (sensor_msgs/CameraInfo).

    Attributes:
        width, height: Image size (px).
        K: (3, 3) camera matrix (px).
        D: (k,) distortion coefficients (plumb_bob order).
    """

    width: int
    height: int
    K: np.ndarray
    D: np.ndarray = field(default_factory=lambda: np.zeros(5))


class ImageSource(Protocol):
    """Lazily decoded camera frames, in time order."""

    def __len__(self) -> int: ...

    def frames(self) -> Iterator[tuple[int, np.ndarray]]:
        """Yield ``(t_ns, image)`` with image a (H, W, 3) uint8 BGR or (H, W) uint8 grey array."""
        ...

    def stamps(self) -> np.ndarray:
        """(N,) int64 frame stamps (ns) without decoding."""
        ...


@dataclass
class Recording:
    """Everything one recording holds that the pipeline uses. Any stream may be missing (None).

    Attributes:
        source: Path or description of where it came from.
        imu: IMU stream (body frame).
        gps: GNSS fixes.
        odom: Odometry.
        velocity: Body velocity from another source (wheels).
        images: Camera frames.
        camera_info: Camera intrinsics.
        metadata: Trial metadata: the :class:`~stability_nav.io.trial_meta.TrialMeta` of a simulated trial
            (``trial.json``), empty (``== {}``) when the recording has none. A plain mapping with the same
            JSON layout is accepted too.
        topics: Topics of the bag it was read from and their message types (``{"/fix":
            "sensor_msgs/msg/NavSatFix", ...}``), read or not; empty for a video or CSV run. Error messages use
            it to name the option that reads a stream left out.
    """

    source: str
    imu: ImuStream | None = None
    gps: GpsStream | None = None
    odom: OdomStream | None = None
    velocity: VelocityStream | None = None
    images: ImageSource | None = None
    camera_info: CameraInfo | None = None
    metadata: Mapping[str, Any] = field(default_factory=TrialMeta)
    topics: Mapping[str, str] = field(default_factory=dict)
