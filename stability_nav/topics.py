"""Default topic names: those the simulator writes and the readers look for."""

from __future__ import annotations

from dataclasses import asdict, dataclass


@dataclass(frozen=True)
class Topics:
    """ROS topic names of a recording. Any field may be overridden for a real robot's bag."""

    imu: str = "/imu/data"
    gps: str = "/gps/fix"
    odom: str = "/odom"
    image: str = "/camera/color/image_raw/compressed"
    camera_info: str = "/camera/color/camera_info"

    def to_dict(self) -> dict[str, str]:
        return asdict(self)


DEFAULT_TOPICS = Topics()
