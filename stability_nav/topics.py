"""Default topic names: those the simulator writes and the readers look for.

How a bag reader picks each stream's topic (:func:`stability_nav.io.bag.resolve_topics`):

* the topic of :class:`Topics` when the bag has it (its message type must be one of :data:`STREAM_MSGTYPES`);
* a default topic the bag lacks is replaced by the bag's **only** topic of the stream's message type, with a
  note naming both (``no /gps/fix in run.bag; reading the only sensor_msgs/msg/NavSatFix topic, /fix``);
  several such topics are an error listing them and the option that picks one (:data:`TOPIC_OPTIONS`);
* a topic named explicitly (a non-default name, or any name given through :meth:`Topics.named`, which the
  command line uses) is never replaced: when the bag lacks it, the error lists the bag's topics of that type;
* ``""`` skips the stream.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, field

#: Message types accepted per stream (``Topics`` field name -> types).
STREAM_MSGTYPES: dict[str, tuple[str, ...]] = {
    "imu": ("sensor_msgs/msg/Imu",),
    "gps": ("sensor_msgs/msg/NavSatFix",),
    "odom": ("nav_msgs/msg/Odometry",),
    "image": ("sensor_msgs/msg/CompressedImage", "sensor_msgs/msg/Image"),
    "camera_info": ("sensor_msgs/msg/CameraInfo",),
}

#: CLI option that sets each stream's topic (quoted in notes and error messages).
TOPIC_OPTIONS: dict[str, str] = {
    "imu": "--imu-topic",
    "gps": "--gps-topic",
    "odom": "--odom-topic",
    "image": "--image-topic",
    "camera_info": "--camera-info-topic",
}


@dataclass(frozen=True)
class Topics:
    """ROS topic names of a recording. Any field may be overridden for a real robot's bag.

    A default name the bag lacks is replaced by the bag's only topic of the stream's type (see the module
    docstring); a name that differs from the default, or a stream listed in ``explicit``, is never replaced.

    Attributes:
        explicit: ``Topics`` field names the user named (``Topics.named`` sets it), so that even a default
            name given on purpose is never replaced. Not part of :meth:`to_dict`, equality or hashing.
    """

    imu: str = "/imu/data"
    gps: str = "/gps/fix"
    odom: str = "/odom"
    image: str = "/camera/color/image_raw/compressed"
    camera_info: str = "/camera/color/camera_info"
    explicit: frozenset[str] = field(default=frozenset(), compare=False, repr=False)

    @classmethod
    def named(cls, **topics: str) -> Topics:
        """The default topics with ``topics`` set and marked explicit, e.g. ``Topics.named(gps="/gps/fix")``."""
        return cls(**topics, explicit=frozenset(topics))

    def to_dict(self) -> dict[str, str]:
        """Stream -> topic (``explicit`` left out)."""
        out = asdict(self)
        del out["explicit"]
        return out


DEFAULT_TOPICS = Topics()


def stream_types(stream: str) -> str:
    """``"sensor_msgs/msg/NavSatFix"``; ``"A or B"`` for a stream that accepts two types."""
    return " or ".join(STREAM_MSGTYPES[stream])


def topics_of_stream(available: Mapping[str, str], stream: str) -> list[str]:
    """Sorted topics of ``available`` (topic -> message type) whose type the stream ``stream`` reads."""
    return sorted(t for t, m in available.items() if m in STREAM_MSGTYPES[stream])


def unread_topic_hint(available: Mapping[str, str], stream: str) -> str:
    """How to read a stream that was not read although the recording has topics of its type; ``""`` if none.

    E.g. ``"its nav_msgs/msg/Odometry topic '/jackal_velocity_controller/odom' was not read
    (--odom-topic /jackal_velocity_controller/odom reads it)"``.
    """
    found = topics_of_stream(available, stream)
    option = TOPIC_OPTIONS[stream]
    if len(found) == 1:
        return f"its {available[found[0]]} topic {found[0]!r} was not read ({option} {found[0]} reads it)"
    if found:
        return f"its {stream_types(stream)} topics {', '.join(map(repr, found))} were not read ({option} picks one)"
    return ""
