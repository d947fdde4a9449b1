"""Inputs of the ground-truth pipeline: which recordings a path stands for, how they are read, the marker.

A path given as input (to ``stability-nav label`` / ``dataset`` or :func:`expand_inputs`) is a recording that
:func:`~stability_nav.io.readers.read_recording` reads (ROS 2 bag folder, ``.mcap`` / ``.db3``, ROS 1 ``.bag``,
video, BorealTC CSV run), or a folder that holds recordings at any depth: a folder of ``stability-nav
simulate`` output folders is a folder of bags. See :func:`expand_one`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path

from stability_nav.errors import RecordingError, RecordingNotFoundError
from stability_nav.io.mounting import parse_mounting
from stability_nav.io.readers import read_recording
from stability_nav.io.video import VIDEO_SUFFIXES
from stability_nav.limits import check_setting
from stability_nav.recording import Recording
from stability_nav.spec import WINDOW_SPEC
from stability_nav.topics import DEFAULT_TOPICS, Topics

#: File suffixes that make a folder's child a recording (besides bag folders with ``metadata.yaml``).
RECORDING_SUFFIXES: tuple[str, ...] = (".bag", ".mcap", ".db3", *VIDEO_SUFFIXES)


@dataclasses.dataclass(frozen=True)
class ReadOptions:
    """How recordings are read (see :func:`~stability_nav.io.readers.read_recording`).

    Attributes:
        topics: Topic per stream (a default name the bag lacks falls back to the bag's only topic of the
            stream's type; see :mod:`stability_nav.topics`).
        imu_to_body: IMU mounting text, or None for the IMU's own frame.
        resample: Resample the IMU onto 200 Hz.
        sort: Sort samples by stamp instead of refusing unsorted ones.
    """

    topics: Topics = DEFAULT_TOPICS
    imu_to_body: str | None = None
    resample: bool = False
    sort: bool = False

    def check(self) -> None:
        """Raise ConfigError for a malformed ``imu_to_body`` (before any work)."""
        if self.imu_to_body is not None and self.imu_to_body.strip().lower() != "auto":
            parse_mounting(self.imu_to_body)

    def read(self, path: Path, require: Sequence[str], pose_source: Path | None = None) -> Recording:
        return read_recording(
            path,
            topics=self.topics,
            imu_to_body=self.imu_to_body,
            resample=self.resample,
            rate_hz=WINDOW_SPEC.rate_hz,
            pose_source=pose_source,
            require=require,
            sort=self.sort,
        )


@dataclasses.dataclass(frozen=True)
class MarkerOptions:
    """The tracked marker and the C3 variant; None fields come from the trial metadata.

    Attributes:
        dictionary, marker_id, marker_size_m: The marker (``--dictionary``, ``--marker-id``, ``--marker-size``).
        c3: ``"paper"`` (Algorithm 1) or ``"compensated"`` (steering-compensated,
            :mod:`~stability_nav.estimator.labels.compensation`).
        camera_mount: Camera mounting text for the compensated C3 (``--camera-mount``); None: trial metadata.
    """

    dictionary: str | None = None
    marker_id: int | None = None
    marker_size_m: float | None = None
    c3: str = "paper"
    camera_mount: str | None = None

    def check(self) -> None:
        """Raise ConfigError for an unknown dictionary or an id outside it (before any work)."""
        from stability_nav.estimator.labels.aruco import MarkerDetector  # OpenCV
        from stability_nav.marker import DEFAULT_DICTIONARY, get_dictionary

        if self.dictionary is not None:
            get_dictionary(self.dictionary)
        if self.marker_id is not None:
            MarkerDetector(self.dictionary or DEFAULT_DICTIONARY, self.marker_id)
        if self.marker_size_m is not None:
            check_setting("marker_size_m", self.marker_size_m, "marker_size")
        self.compensation()

    def compensation(self):
        """The :class:`~.compensation.Compensation` of ``c3="compensated"``, else None.

        Raises:
            ConfigError: Unknown ``c3`` method or malformed ``camera_mount``.
        """
        from stability_nav.estimator.labels.compensation import Compensation, check_c3_method

        check_c3_method(self.c3)
        return Compensation(camera_mount=self.camera_mount) if self.c3 == "compensated" else None

    def labeller(self, coverage_min: float):
        """The C3 labeller (a ``LabelFn``) for this marker; None fields come from each trial's metadata."""
        from stability_nav.estimator.labels.c3 import C3Labeller

        return C3Labeller(
            dictionary=self.dictionary,
            marker_id=self.marker_id,
            coverage_min=coverage_min,
            marker_size_m=self.marker_size_m,
            c3=self.c3,
            compensation=self.compensation(),
        )


def make_topics(**overrides: str | None) -> Topics:
    """Default topics with the given (non-None) overrides, e.g. ``make_topics(image="/cam")``.

    The overrides are the topics the user named (``Topics.named``): the readers never replace them, even when
    one is a default name (see :mod:`stability_nav.topics`).
    """
    return Topics.named(**{k: v for k, v in overrides.items() if v is not None})


def _is_bag_folder(path: Path) -> bool:
    return path.is_dir() and (path / "metadata.yaml").is_file()


def _csv_runs(folder: Path) -> list[Path]:
    return sorted(folder.glob("imu_*.csv"))


def _find_recordings(folder: Path) -> list[Path]:
    """Recordings at any depth below ``folder`` (sorted per level, hidden names skipped).

    A bag folder is one recording (not searched further); a folder with one ``imu_*.csv`` is one CSV run,
    with several it stands for those files; ``.bag`` / ``.mcap`` / ``.db3`` files and videos are recordings;
    any other folder is searched.
    """
    found: list[Path] = []
    for p in sorted(c for c in folder.iterdir() if not c.name.startswith(".")):
        if _is_bag_folder(p) or (p.is_file() and p.suffix in RECORDING_SUFFIXES):
            found.append(p)
        elif p.is_dir():
            runs = _csv_runs(p)
            found += [p] if len(runs) == 1 else runs or _find_recordings(p)
    return found


def expand_one(path: Path) -> list[Path]:
    """The recordings ``path`` stands for.

    A file, a bag folder (``metadata.yaml``) or a folder with one CSV run is itself; a folder with several
    ``imu_*.csv`` stands for those files; any other folder for the recordings found in it at any depth
    (bag folders, ``.bag`` / ``.mcap`` / ``.db3`` files, videos, CSV runs; hidden names skipped).

    Raises:
        RecordingError: ``path`` does not exist, or is a folder without recordings.
    """
    if not path.exists():
        raise RecordingNotFoundError(f"Input {str(path)!r} does not exist; check the path.")
    if path.is_file() or _is_bag_folder(path):
        return [path]
    runs = _csv_runs(path)
    if len(runs) == 1:
        return [path]
    found = runs or _find_recordings(path)
    if not found:
        raise RecordingError(
            f"Folder {str(path)!r} holds no recording (no bag folder, .bag, .mcap, video or imu_NN.csv at any "
            "depth); point at a recording or at the folder that holds them."
        )
    return found


def expand_inputs(paths: Sequence[Path]) -> list[Path]:
    """All recordings of ``paths`` (see :func:`expand_one`), in order, each once."""
    out: list[Path] = []
    for path in paths:
        out += [p for p in expand_one(Path(path)) if p not in out]
    return out


def input_stem(path: Path) -> str:
    """Output name of an input: its name less a recording suffix (``.bag``, ``.avi``, ...; but not the
    ``.5`` of ``dirt_1.5_r000``); for a file inside a bag folder, the folder's name."""
    if path.is_file() and (path.parent / "metadata.yaml").is_file():
        return path.parent.name
    return path.stem if path.suffix.lower() in (*RECORDING_SUFFIXES, ".csv") else path.name
