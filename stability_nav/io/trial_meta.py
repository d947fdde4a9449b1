"""Trial metadata: one typed record, :class:`TrialMeta`, stored beside a simulated trial's bag as ``trial.json``.

The recorder (``stability_nav.envs.trial_bags``) builds it, :func:`write_trial_meta` writes it, and every reader
gets it back from :func:`read_trial_meta` as ``Recording.metadata``. JSON layout (``schema_version`` 1; all
lengths in m, angles in deg; keys of unset fields are left out)::

    {"schema_version": 1, "package_version": "0.1.0", "mujoco_version": "4.1.0", "trial_id": "dirt_1.0_r000",
     "terrain": {TerrainSpec fields}, "speed_mps": 1.0, "seed": 0, "run": 0,
     "marker": {"position_m": [x, y, z], "normal": [nx, ny, nz], "size_m": 1.0,
                "dictionary": "DICT_6X6_250", "id": 23},
     "robot": {RobotParams fields}, "start_pose": {"position_m": [...], "yaw_deg": 0.0},
     "geodetic_origin": {"lat_deg": ..., "lon_deg": ..., "alt_m": ...}, "world_frame": "ENU",
     "camera": {"width": 640, "height": 480, "K": [[...]], "rate_hz": 60.0},
     "rates_hz": {"imu": 200.0, "gps": 10.0, "odom": 50.0, "camera": 60.0},
     "topics": {Topics fields}, "noise": {"imu": {...}, "gps": {...}},
     "schedule": {"idle_s": ..., "drive_start_s": ..., "drive_end_s": ..., "stop_distance_m": ...},
     "summary": {TrialSummary fields}}

The world frame is ENU with its origin at ``geodetic_origin``; ``/odom`` poses are in that frame.

A :class:`TrialMeta` is also a read-only mapping over this JSON layout (``meta["marker"]["id"]``,
``meta.get("terrain")``), so code written against the plain dict keeps working; prefer the attributes.
A real robot's bag has no ``trial.json``: its metadata is the empty ``TrialMeta()`` (``== {}``).
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from stability_nav.errors import RecordingError
from stability_nav.marker import DEFAULT_DICTIONARY, DEFAULT_MARKER_ID, DEFAULT_MARKER_SIZE_M

TRIAL_META_FILE = "trial.json"
TRIAL_META_SCHEMA = 1


@dataclass(frozen=True)
class MarkerPlacement:
    """The marker board of a trial (JSON key ``"marker"``).

    Attributes:
        position_m: Marker centre in the world frame (m), or None when unknown (no distance scaling by position).
        normal: Unit normal of the board, pointing toward the start (world frame).
        size_m: Side of the black marker square (m).
        dictionary: ArUco dictionary name.
        marker_id: Marker id (JSON key ``"id"``).
    """

    position_m: tuple[float, float, float] | None = None
    normal: tuple[float, float, float] = (-1.0, 0.0, 0.0)
    size_m: float = DEFAULT_MARKER_SIZE_M
    dictionary: str = DEFAULT_DICTIONARY
    marker_id: int = DEFAULT_MARKER_ID


@dataclass(frozen=True)
class StartPose:
    """Start pose of ``base_link`` (JSON key ``"start_pose"``): position (m) and yaw (deg)."""

    position_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_deg: float = 0.0


@dataclass(frozen=True)
class GeodeticOrigin:
    """WGS-84 origin of the ENU world frame (JSON key ``"geodetic_origin"``)."""

    lat_deg: float
    lon_deg: float
    alt_m: float


@dataclass(frozen=True)
class CameraMeta:
    """The recorded camera stream (JSON key ``"camera"``): size (px), (3, 3) intrinsics ``K`` (px), rate (Hz) and
    exposure (s; 0 = sharp frames, what files without the key were rendered with)."""

    width: int
    height: int
    K: tuple[tuple[float, float, float], ...]
    rate_hz: float
    exposure_s: float = 0.0


@dataclass(frozen=True)
class Schedule:
    """When the trial drove (JSON key ``"schedule"``; s from the first recorded instant, m)."""

    idle_s: float
    drive_start_s: float
    drive_end_s: float
    stop_distance_m: float | None = None


#: Nested records by field name, and JSON key -> attribute renames inside them.
_RECORDS: dict[str, type] = {
    "marker": MarkerPlacement,
    "start_pose": StartPose,
    "geodetic_origin": GeodeticOrigin,
    "camera": CameraMeta,
    "schedule": Schedule,
}
_RENAMES: dict[type, dict[str, str]] = {MarkerPlacement: {"id": "marker_id"}}


def _tuples(value: Any) -> Any:
    return tuple(_tuples(v) for v in value) if isinstance(value, list | tuple) else value


def _lists(value: Any) -> Any:
    return [_lists(v) for v in value] if isinstance(value, list | tuple) else value


def _record_from(cls: type, raw: Any, where: str) -> Any:
    if not isinstance(raw, Mapping):
        raise RecordingError(f"{where}: must be a JSON object, got {type(raw).__name__}; re-run the trial.")
    renames = _RENAMES.get(cls, {})
    kw = {renames.get(k, k): _tuples(v) for k, v in raw.items()}
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(kw) - known)
    if unknown:
        raise RecordingError(f"{where}: unknown keys {unknown}; valid: {sorted(known)}.")
    try:
        return cls(**kw)
    except TypeError as err:
        raise RecordingError(f"{where}: {err}; re-run the trial.") from err


def _record_to(rec: Any) -> dict:
    back = {v: k for k, v in _RENAMES.get(type(rec), {}).items()}
    return {back.get(f.name, f.name): _lists(getattr(rec, f.name)) for f in fields(rec)}


@dataclass(frozen=True, eq=False)
class TrialMeta(Mapping):
    """What a simulated trial was (the ``trial.json`` record). Every field is optional (None = unknown).

    Attributes:
        schema_version: Schema of the file it came from (None for a record not read from a file).
        package_version: stability-nav version that recorded it.
        mujoco_version: MuJoCo version that simulated it (releases change the physics bit for bit; None in
            trials recorded before it was kept).
        trial_id: ``<terrain>_<speed>_r<run>``.
        terrain: ``TerrainSpec.to_dict()`` of the terrain class.
        speed_mps: Commanded forward speed (m/s).
        seed, run: Seed of the trial grid and run index.
        marker: The marker board, or None (no board).
        robot: ``RobotParams.to_dict()``.
        start_pose: Start pose of ``base_link``.
        geodetic_origin: WGS-84 origin of the ENU world frame.
        world_frame: Name of the world frame (``"ENU"``).
        camera: The camera stream, or None (no camera).
        rates_hz: Sensor rates by stream name (Hz).
        topics: ``Topics.to_dict()``.
        noise: ``{"imu": ImuNoise fields, "gps": GpsNoise fields}``.
        schedule: When the trial drove.
        summary: ``TrialSummary`` fields.
        extra: Keys of the file this schema does not know, kept as read.
    """

    schema_version: int | None = None
    package_version: str | None = None
    mujoco_version: str | None = None
    trial_id: str | None = None
    terrain: dict | None = None
    speed_mps: float | None = None
    seed: int | None = None
    run: int | None = None
    marker: MarkerPlacement | None = None
    robot: dict | None = None
    start_pose: StartPose | None = None
    geodetic_origin: GeodeticOrigin | None = None
    world_frame: str | None = None
    camera: CameraMeta | None = None
    rates_hz: dict[str, float] | None = None
    topics: dict | None = None
    noise: dict | None = None
    schedule: Schedule | None = None
    summary: dict | None = None
    extra: dict = field(default_factory=dict)

    @property
    def terrain_name(self) -> str | None:
        """Name of the terrain class, if known."""
        return (self.terrain or {}).get("name")

    def to_dict(self) -> dict[str, Any]:
        """The JSON layout (see the module docstring); unset fields are left out."""
        out: dict[str, Any] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "extra" or value is None:
                continue
            out[f.name] = _record_to(value) if f.name in _RECORDS else value
        return {**out, **self.extra}

    @classmethod
    def from_dict(cls, raw: Mapping[str, Any], where: str = "trial metadata") -> TrialMeta:
        """Parse the JSON layout; a missing ``schema_version`` is read as the current one (same layout).

        Raises:
            RecordingError: Not a mapping, an unknown schema version, or a malformed nested record.
        """
        if not isinstance(raw, Mapping):
            raise RecordingError(f"{where}: must be a JSON object, got {type(raw).__name__}; re-run the trial.")
        version = raw.get("schema_version", TRIAL_META_SCHEMA)
        if version != TRIAL_META_SCHEMA:
            raise RecordingError(
                f"{where} has schema {version!r}, expected {TRIAL_META_SCHEMA}; re-simulate with this version."
            )
        names = {f.name for f in fields(cls)} - {"extra"}
        kw: dict[str, Any] = {"schema_version": TRIAL_META_SCHEMA}
        for key, value in raw.items():
            if key in _RECORDS and value is not None:
                kw[key] = _record_from(_RECORDS[key], value, f"{where} {key!r}")
            elif key in names and key != "schema_version":
                kw[key] = value
        kw["extra"] = {k: v for k, v in raw.items() if k not in names}
        return cls(**kw)

    @classmethod
    def of(cls, metadata: Mapping[str, Any] | None, where: str = "recording metadata") -> TrialMeta:
        """``metadata`` as a :class:`TrialMeta` (itself when it is one; parsed from the JSON layout otherwise).

        Readers of ``Recording.metadata`` call this and then use the attributes, never string keys.
        """
        if isinstance(metadata, TrialMeta):
            return metadata
        return cls() if not metadata else cls.from_dict(metadata, where=where)

    def stamped(self) -> TrialMeta:
        """This record with the current ``schema_version`` (what :func:`write_trial_meta` writes)."""
        return replace(self, schema_version=TRIAL_META_SCHEMA)

    # Read-only mapping over the JSON layout.
    def __getitem__(self, key: str) -> Any:
        return self.to_dict()[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self.to_dict())

    def __len__(self) -> int:
        return len(self.to_dict())

    def __repr__(self) -> str:
        return f"TrialMeta({self.to_dict()!r})"


def write_trial_meta(bag_dir: str | Path, meta: TrialMeta) -> Path:
    """Write ``meta`` (with the current schema version) as ``bag_dir/trial.json`` and return its path."""
    path = Path(bag_dir) / TRIAL_META_FILE
    path.write_text(json.dumps(meta.stamped().to_dict(), indent=2))
    return path


def read_trial_meta(bag_dir: str | Path) -> TrialMeta:
    """The trial metadata of a bag folder; the empty ``TrialMeta()`` when it has none (a real robot's bag).

    Raises:
        RecordingError: ``trial.json`` is not valid JSON, has an unknown schema version or a malformed record.
    """
    path = Path(bag_dir) / TRIAL_META_FILE
    if not path.is_file():
        return TrialMeta()
    try:
        raw = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise RecordingError(f"Trial metadata {str(path)!r} is not valid JSON ({err.msg}); re-run the trial.") from err
    return TrialMeta.from_dict(raw, where=f"Trial metadata {str(path)!r}")


__all__ = [
    "TRIAL_META_FILE",
    "TRIAL_META_SCHEMA",
    "CameraMeta",
    "GeodeticOrigin",
    "MarkerPlacement",
    "Schedule",
    "StartPose",
    "TrialMeta",
    "read_trial_meta",
    "write_trial_meta",
]
