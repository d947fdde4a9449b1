"""``stability-nav label``, ``dataset`` and ``dataset-stats``: C3 labels and the labelled dataset.

Inputs (``INPUT...`` of ``label`` and ``dataset``), see :func:`expand_inputs`: recordings that
:func:`~stability_nav.io.readers.read_recording` reads (ROS 2 bag folders, ``.mcap`` / ``.db3``, ROS 1
``.bag``, videos, BorealTC CSV runs), or a folder holding several of them (e.g. the ``--out`` folder of
``stability-nav simulate``), which stands for the recordings one level inside it.

``label INPUT... --out OUT`` writes, per input, two CSV files (:data:`FRAME_COLUMNS`, :data:`WINDOW_COLUMNS`):

* ``OUT`` ending in ``.csv`` (one input only): ``OUT`` (one row per camera frame) and
  ``OUT`` with ``.csv`` replaced by ``.windows.csv`` (one row per window);
* any other ``OUT`` is a folder (created): ``OUT/<stem>.csv`` and ``OUT/<stem>.windows.csv`` with ``<stem>``
  the input's name (a bag folder's name, a file's name without suffix); stems must be unique.

Windows are the dataset's windows: 200 consecutive IMU samples every ``--stride`` samples when the input has
an IMU (200 Hz; ``--resample`` for other rates); without IMU (a video) the same 200-sample spans on a virtual
200 Hz clock that starts at the first frame, i.e. 0.995 s windows every ``stride / 200`` s. Windows whose
coverage (frames with a circle count / frames inside) is below ``--coverage-min`` get no C3 (``nan``,
``labelled`` 0, the reason in ``skip_reason``) and are counted in the printed summary, never scored 0.
Without robot positions (``/odom`` or GPS + trial metadata) and without camera intrinsics + marker size,
frames get scale 1 and the command prints a note saying the C3 is not distance-scaled.

``dataset INPUT... --out dataset.npz`` cuts, filters and labels every recording
(:func:`~stability_nav.estimator.labels.dataset.frames_from_recording` with
:class:`~stability_nav.estimator.labels.c3.C3Labeller`), normalises ``y = c3 / C3_max`` over all of them,
balances the speed levels of each terrain (``--balance``, the paper's default), prints a build report and
writes one ``.npz`` atomically (:func:`~stability_nav.estimator.labels.dataset.save_dataset`).

``dataset-stats dataset.npz`` prints the paper's Table I and writes the ground-truth figure
(``--figure``, default ``<dataset stem>_gt.png`` beside the dataset; replaced if present).

Bad input. Problems with the options or the output (unknown dictionary, ``--out`` exists without
``--overwrite``, clashing stems) stop the command before any work with one ``ERROR:`` line. A problem with
one recording (unreadable or corrupt bag/video, missing topic, NaN samples, unsorted stamps, marker never
seen, too short for one window, ...) is an ``ERROR:`` when it is the only input or with ``--strict``;
with several inputs it is printed as ``skipped <input>: <reason>`` and the others go on (``label`` writes
their files, ``dataset`` builds from them); if every input fails, it is an ``ERROR:``. Outputs are written
through temporary files renamed into place, so a failure never leaves a half-written file. Warnings of the
readers and the labeller are printed as ``note: ...`` lines; progress bars (per recording, and per frame
when recordings run one after another) go to stderr when it is a terminal.
"""

from __future__ import annotations

import dataclasses
import multiprocessing as mp
import os
import tempfile
import warnings
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Annotated, Any, Optional

import numpy as np
import typer
from stability_nav.estimator.labels.aruco import MarkerDetector
from stability_nav.marker import get_dictionary
from stability_nav.estimator.labels.c3 import (
    DEFAULT_COVERAGE_MIN,
    C3Labeller,
    FrameLabels,
    WindowC3,
    dataset_c3_max,
    label_recording,
    window_labels,
)
from stability_nav.estimator.labels.outliers import OUTLIER_RULES
from stability_nav.estimator.labels.velocity import VELOCITY_SOURCES
from stability_nav.estimator.labels.windows import DROP_REASONS, WindowConfig
from stability_nav.estimator.labels.dataset import (
    BalanceReport,
    Dataset,
    DatasetConfig,
    RecordingReport,
    balance_speeds,
    frames_from_recording,
    save_dataset,
)
from tqdm import tqdm

from stability_nav.errors import (
    ConfigError,
    DatasetError,
    OutputExistsError,
    RecordingError,
    StabilityNavError,
)
from stability_nav.io.bag import format_topics
from stability_nav.io.mounting import parse_mounting
from stability_nav.io.readers import detect_kind, list_topics, read_recording
from stability_nav.io.validate import one_line
from stability_nav.io.video import VIDEO_SUFFIXES
from stability_nav.recording import ImageSource, Recording
from stability_nav.spec import WINDOW_SPEC
from stability_nav.topics import DEFAULT_TOPICS, Topics

#: Per-frame CSV of ``label``: column -> printf format. ``t`` is seconds since the recording's first IMU
#: sample or camera frame (whichever is earlier), ``t_ns`` the absolute stamp; ``u, v`` marker centre (px),
#: ``detected`` 0/1, ``cc`` raw circles crossed, ``scale`` ``d_marker / d_max`` (1 when unscaled),
#: ``cc_scaled`` ``cc * scale`` (what windows sum), ``d_marker_m`` robot-to-marker distance (m). ``nan``
#: where a value does not exist (no marker, first frame, no distance).
FRAME_COLUMNS: dict[str, str] = {
    "t": "%.6f",
    "t_ns": "%d",
    "u": "%.3f",
    "v": "%.3f",
    "detected": "%d",
    "cc": "%.0f",
    "scale": "%.12g",
    "cc_scaled": "%.12g",
    "d_marker_m": "%.6g",
}

#: Per-window CSV of ``label``: ``t_start, t_end`` (s, same origin as the frames' ``t``) and ``*_ns``
#: (absolute, both ends inclusive), ``n_frames`` frames inside, ``coverage`` frames with a CC / frames,
#: ``c3`` unnormalised sum of ``cc_scaled`` (``nan`` when skipped), ``labelled`` 0/1, ``skip_reason``.
WINDOW_COLUMNS: dict[str, str] = {
    "window": "%d",
    "t_start": "%.6f",
    "t_end": "%.6f",
    "t_start_ns": "%d",
    "t_end_ns": "%d",
    "n_frames": "%d",
    "coverage": "%.6f",
    "c3": "%.12g",
    "labelled": "%d",
    "skip_reason": "%s",
}

#: Permissions of written CSV files (``mkstemp`` would leave them readable by the owner only).
READ_MODE = 0o644

#: Suffix of the per-window file beside a per-frame ``.csv``.
WINDOWS_SUFFIX = ".windows.csv"

#: File suffixes that make a folder's child a recording (besides bag folders with ``metadata.yaml``).
RECORDING_SUFFIXES: tuple[str, ...] = (".bag", ".mcap", ".db3", *VIDEO_SUFFIXES)

# ---------------------------------------------------------------------------------------------------------
# Shared option types (module level so typer resolves them from the string annotations)
# ---------------------------------------------------------------------------------------------------------

Inputs = Annotated[
    list[Path],
    typer.Argument(help="Recordings (bag folder, .bag, .mcap, video, CSV run) or folders of them."),
]
Dictionary = Annotated[
    Optional[str], typer.Option(help="ArUco dictionary; default: trial metadata, else DICT_6X6_250.")
]
MarkerId = Annotated[Optional[int], typer.Option(help="ArUco marker id; default: from the trial metadata.")]
MarkerSize = Annotated[
    Optional[float], typer.Option(help="Marker side (m) for PnP distances; default: trial metadata.")
]
ImageTopic = Annotated[Optional[str], typer.Option(help=f"Image topic (default {DEFAULT_TOPICS.image}).")]
ImuTopic = Annotated[
    Optional[str], typer.Option(help=f"IMU topic (default {DEFAULT_TOPICS.imu}); '' skips it.")
]
GpsTopic = Annotated[
    Optional[str], typer.Option(help=f"GPS topic (default {DEFAULT_TOPICS.gps}); '' skips it.")
]
OdomTopic = Annotated[
    Optional[str], typer.Option(help=f"Odometry topic (default {DEFAULT_TOPICS.odom}); '' skips it.")
]
CameraInfoTopic = Annotated[
    Optional[str],
    typer.Option(help=f"Camera info topic (default {DEFAULT_TOPICS.camera_info}); '' skips it."),
]
ImuToBody = Annotated[
    Optional[str], typer.Option(help="IMU mounting: axis map 'x,-z,y', 'rpy:90,0,0' (deg) or 'auto'.")
]
CoverageMin = Annotated[
    float, typer.Option(min=0.0, max=1.0, help="Least fraction of a window's frames with a circle count.")
]
Stride = Annotated[int, typer.Option(min=1, help="IMU samples between window starts (100 = 0.5 s).")]
Resample = Annotated[bool, typer.Option(help="Interpolate an IMU not at 200 Hz onto a 200 Hz grid.")]
Sort = Annotated[bool, typer.Option(help="Sort samples by stamp and drop duplicates instead of refusing.")]
Jobs = Annotated[int, typer.Option(min=1, help="Parallel processes (one recording each).")]
Strict = Annotated[bool, typer.Option(help="Fail when any input fails, instead of skipping it.")]
Overwrite = Annotated[bool, typer.Option(help="Replace output files that exist.")]


# ---------------------------------------------------------------------------------------------------------
# Options and per-input tasks (frozen dataclasses: they travel to worker processes)
# ---------------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class ReadOptions:
    """How recordings are read (see :func:`~stability_nav.io.readers.read_recording`).

    Attributes:
        topics: Topic per stream.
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
    """The tracked marker; None fields come from the trial metadata."""

    dictionary: str | None = None
    marker_id: int | None = None
    marker_size_m: float | None = None

    def check(self) -> None:
        """Raise ConfigError for an unknown dictionary or an id outside it (before any work)."""
        if self.dictionary is not None:
            get_dictionary(self.dictionary)
        if self.marker_id is not None:
            MarkerDetector(self.dictionary or "DICT_6X6_250", self.marker_id)
        if self.marker_size_m is not None and not (
            np.isfinite(self.marker_size_m) and self.marker_size_m > 0
        ):
            raise ConfigError(
                f"--marker-size {self.marker_size_m!r} m must be positive; pass the printed side."
            )


@dataclasses.dataclass(frozen=True)
class LabelTask:
    """One input of ``label`` and where its two CSV files go."""

    source: Path
    frames_csv: Path
    windows_csv: Path
    read: ReadOptions
    marker: MarkerOptions
    coverage_min: float = DEFAULT_COVERAGE_MIN
    stride: int = 100
    pose_source: Path | None = None


@dataclasses.dataclass(frozen=True)
class DatasetTask:
    """One input of ``dataset``."""

    source: Path
    read: ReadOptions
    marker: MarkerOptions
    cfg: DatasetConfig
    terrain: str | None = None
    speed_mps: float | None = None


@dataclasses.dataclass(frozen=True)
class TaskResult:
    """What a worker hands back: a value, or the error that stopped it, and the warnings it raised."""

    source: Path
    value: Any = None
    error: StabilityNavError | None = None
    notes: tuple[str, ...] = ()


# ---------------------------------------------------------------------------------------------------------
# Inputs and outputs
# ---------------------------------------------------------------------------------------------------------


def _child_recordings(folder: Path) -> list[Path]:
    kids = sorted(p for p in folder.iterdir() if not p.name.startswith("."))
    return [
        p
        for p in kids
        if (p.is_dir() and (p / "metadata.yaml").is_file())
        or (p.is_file() and p.suffix in RECORDING_SUFFIXES)
    ]


def expand_one(path: Path) -> list[Path]:
    """The recordings ``path`` stands for.

    A file, a bag folder (``metadata.yaml``) or a folder with one CSV run is itself; a folder with several
    ``imu_*.csv`` stands for those files; any other folder for the bag folders, ``.bag`` / ``.mcap`` /
    ``.db3`` files and videos directly inside it (hidden names skipped).

    Raises:
        RecordingError: ``path`` does not exist, or is a folder without recordings.
    """
    if not path.exists():
        raise RecordingError(f"Input {str(path)!r} does not exist; check the path.")
    if path.is_file() or (path / "metadata.yaml").is_file():
        return [path]
    runs = sorted(path.glob("imu_*.csv"))
    if len(runs) == 1:
        return [path]
    found = runs or _child_recordings(path)
    if not found:
        raise RecordingError(
            f"Folder {str(path)!r} holds no recording (no bag folder, .bag, .mcap, video or imu_NN.csv); "
            "point at a recording or at the folder that holds them."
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


def windows_csv_for(frames_csv: Path) -> Path:
    """``labels.csv`` -> ``labels.windows.csv``."""
    return frames_csv.with_name(frames_csv.name.removesuffix(".csv") + WINDOWS_SUFFIX)


def label_outputs(inputs: Sequence[Path], out: Path) -> list[tuple[Path, Path]]:
    """``(frames csv, windows csv)`` per input (see the module docstring).

    Raises:
        ConfigError: ``out`` names one ``.csv`` file for several inputs, or two inputs share a stem.
    """
    if out.suffix.lower() == ".csv":
        if len(inputs) != 1:
            raise ConfigError(
                f"--out {str(out)!r} names one CSV file but {len(inputs)} recordings were given; "
                "pass a folder as --out (one <stem>.csv per recording)."
            )
        return [(out, windows_csv_for(out))]
    if out.exists() and not out.is_dir():
        raise ConfigError(
            f"--out {str(out)!r} is a file but not a .csv; pass labels.csv (one input) or a folder."
        )
    stems = [input_stem(p) for p in inputs]
    dup = sorted({s for s in stems if stems.count(s) > 1})
    if dup:
        raise ConfigError(
            f"Inputs share the output name {dup[0]!r} (e.g. two folders with the same name); "
            "label them with separate --out folders."
        )
    return [(out / f"{s}.csv", out / f"{s}{WINDOWS_SUFFIX}") for s in stems]


def check_outputs(paths: Sequence[Path], overwrite: bool) -> None:
    """Raise OutputExistsError if any of ``paths`` exists and ``overwrite`` is False."""
    existing = [p for p in paths if p.exists()]
    if existing and not overwrite:
        raise OutputExistsError(
            f"Output {str(existing[0])!r} already exists ({len(existing)} of {len(paths)} outputs do); "
            "pass --overwrite to replace it or choose another --out."
        )


def make_topics(**overrides: str | None) -> Topics:
    """Default topics with the given (non-None) overrides, e.g. ``make_topics(image="/cam")``."""
    return dataclasses.replace(DEFAULT_TOPICS, **{k: v for k, v in overrides.items() if v is not None})


# ---------------------------------------------------------------------------------------------------------
# CSV output
# ---------------------------------------------------------------------------------------------------------


def csv_text(columns: dict[str, np.ndarray], formats: dict[str, str]) -> str:
    """CSV text (header + rows) of equally long (N,) columns, each printed with its printf format."""
    cells = [np.char.mod(formats[name], np.asarray(values)) for name, values in columns.items()]
    rows = [",".join(row) + "\n" for row in zip(*cells, strict=True)]
    return ",".join(columns) + "\n" + "".join(rows)


def write_texts_atomic(files: Sequence[tuple[Path, str]]) -> None:
    """Write every ``(path, text)`` to a temporary file beside it, then rename all into place.

    Raises:
        ConfigError: A file cannot be written (no permission, disk full, a folder in the way).
    """
    try:
        _write_texts(files)
    except OSError as err:
        raise ConfigError(
            f"Cannot write {str(files[0][0].parent)!r} ({type(err).__name__}: {one_line(err)}); "
            "choose another --out."
        ) from err


def _write_texts(files: Sequence[tuple[Path, str]]) -> None:
    done: list[tuple[str, Path]] = []
    try:
        for path, text in files:
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
            done.append((tmp, path))
            os.chmod(tmp, READ_MODE)
            with os.fdopen(fd, "w") as fh:
                fh.write(text)
        for tmp, path in done:
            os.replace(tmp, path)
    finally:
        for tmp, _ in done:
            Path(tmp).unlink(missing_ok=True)


def frame_table(labels: FrameLabels, t0_ns: int) -> dict[str, np.ndarray]:
    """The per-frame columns of :data:`FRAME_COLUMNS`, each (N,)."""
    return {
        "t": (labels.t_ns - t0_ns).astype(np.float64) * 1e-9,
        "t_ns": labels.t_ns,
        "u": labels.u,
        "v": labels.v,
        "detected": labels.detected.astype(np.int64),
        "cc": labels.cc,
        "scale": labels.scale,
        "cc_scaled": labels.cc_scaled,
        "d_marker_m": labels.d_marker_m,
    }


def window_table(res: WindowC3, t_start: np.ndarray, t_end: np.ndarray, t0_ns: int) -> dict[str, np.ndarray]:
    """The per-window columns of :data:`WINDOW_COLUMNS`, each (W,)."""
    reason = np.full(len(t_start), "", dtype=object)
    for s in res.skipped:
        reason[s.index] = s.reason.replace(",", ";")
    return {
        "window": np.arange(len(t_start)),
        "t_start": (t_start - t0_ns).astype(np.float64) * 1e-9,
        "t_end": (t_end - t0_ns).astype(np.float64) * 1e-9,
        "t_start_ns": t_start,
        "t_end_ns": t_end,
        "n_frames": res.n_frames,
        "coverage": res.coverage,
        "c3": res.c3,
        "labelled": np.isfinite(res.c3).astype(np.int64),
        "skip_reason": reason.astype(str),
    }


# ---------------------------------------------------------------------------------------------------------
# Windows and labelling of one input
# ---------------------------------------------------------------------------------------------------------


def window_clock(recording: Recording, frame_t_ns: np.ndarray) -> tuple[np.ndarray, str]:
    """Stamps (M,) int64 ns that windows count samples of: the IMU's, else a 200 Hz clock over the frames."""
    if recording.imu is not None:
        return np.asarray(recording.imu.t_ns, np.int64), "IMU"
    span_ns = int(frame_t_ns[-1] - frame_t_ns[0])
    n = int(span_ns * WINDOW_SPEC.rate_hz // 1e9) + 1
    step = np.arange(n, dtype=np.float64) * (1e9 / WINDOW_SPEC.rate_hz)
    return int(frame_t_ns[0]) + np.rint(step).astype(np.int64), "frame-time"


def label_windows(
    recording: Recording, frame_t_ns: np.ndarray, stride: int
) -> tuple[np.ndarray, np.ndarray, str]:
    """``(t_start_ns (W,), t_end_ns (W,), basis)`` of the windows of the module docstring.

    Raises:
        RecordingError: The recording is shorter than one window.
    """
    clock, basis = window_clock(recording, frame_t_ns)
    length = WINDOW_SPEC.length
    if len(clock) < length:
        span = (clock[-1] - clock[0]) * 1e-9 if len(clock) else 0.0
        raise RecordingError(
            f"{recording.source}: {basis} time spans {span:.2f} s ({len(clock)} samples at "
            f"{WINDOW_SPEC.rate_hz:g} Hz), too short for one window of {length} samples; "
            f"use a recording at least {WINDOW_SPEC.duration_s:g} s long."
        )
    starts = np.arange(0, len(clock) - length + 1, stride)
    return clock[starts], clock[starts + length - 1], basis


class TickingImages:
    """An :class:`~stability_nav.recording.ImageSource` that calls ``tick()`` after each frame it yields."""

    def __init__(self, inner: ImageSource, tick: Callable[[], None]) -> None:
        self._inner, self._tick = inner, tick

    def __len__(self) -> int:
        return len(self._inner)

    def stamps(self) -> np.ndarray:
        return self._inner.stamps()

    def frames(self) -> Iterator[tuple[int, np.ndarray]]:
        for item in self._inner.frames():
            yield item
            self._tick()


def _with_progress(recording: Recording, progress: FrameProgress | None) -> Recording:
    if progress is None or recording.images is None:
        return recording
    progress.start(Path(recording.source).name, len(recording.images))
    return dataclasses.replace(recording, images=TickingImages(recording.images, progress.tick))


def _skip_counts(res: WindowC3) -> str:
    """``"2 coverage below the threshold, 1 no camera frames"`` or ``"none"``."""
    no_frames = sum(1 for s in res.skipped if s.reason.startswith("no camera frames"))
    parts = [(len(res.skipped) - no_frames, "coverage below --coverage-min"), (no_frames, "no camera frames")]
    return ", ".join(f"{n} {why}" for n, why in parts if n) or "none"


def _label_summary(task: LabelTask, labels: FrameLabels, res: WindowC3, basis: str) -> str:
    n = len(labels.t_ns)
    dist = (
        f"scaled by distance from {labels.distance_source} (d_max {labels.d_max_m:.2f} m)"
        if labels.scaled
        else "scale 1 (not distance-scaled)"
    )
    return (
        f"{input_stem(task.source)}: {n} frames, marker in {int(labels.detected.sum())}, "
        f"{int(labels.valid.sum())} with a circle count; {dist}; {len(res.c3)} {basis} windows, "
        f"{len(res.skipped)} skipped ({_skip_counts(res)}) -> {task.frames_csv}, {task.windows_csv}"
    )


def label_one(task: LabelTask, progress: FrameProgress | None = None) -> str:
    """Label one input and write its two CSV files; returns the summary line.

    Raises:
        StabilityNavError: Any problem with the recording (see the module docstring).
    """
    rec = task.read.read(task.source, require=("images",), pose_source=task.pose_source)
    frame_t = np.asarray(rec.images.stamps(), np.int64)  # type: ignore[union-attr]
    t_start, t_end, basis = label_windows(rec, frame_t, task.stride)
    m = task.marker
    labels = label_recording(
        _with_progress(rec, progress),
        dictionary=m.dictionary,
        marker_id=m.marker_id,
        coverage_min=task.coverage_min,
        marker_size_m=m.marker_size_m,
    )
    res = window_labels(labels, t_start, t_end, task.coverage_min)
    t0 = int(min(frame_t[0], t_start[0]))
    write_texts_atomic(
        [
            (task.frames_csv, csv_text(frame_table(labels, t0), FRAME_COLUMNS)),
            (task.windows_csv, csv_text(window_table(res, t_start, t_end, t0), WINDOW_COLUMNS)),
        ]
    )
    return _label_summary(task, labels, res, basis)


def _require_images(rec: Recording, task: DatasetTask) -> None:
    if rec.images is not None:
        return
    kind = detect_kind(task.source)
    have = format_topics(list_topics(task.source)) if kind in ("ros1", "ros2") else f"a {kind} recording"
    raise RecordingError(
        f"{task.source}: no camera images on {task.read.topics.image!r} (it has {have}); C3 labels need the "
        "marker camera: pass --image-topic."
    )


def _require_terrain(rec: Recording, task: DatasetTask) -> None:
    if task.terrain is None and not (rec.metadata.get("terrain") or {}).get("name"):
        raise DatasetError(
            f"{task.source}: no trial metadata says the terrain; pass --terrain NAME (e.g. --terrain grass)."
        )


def dataset_part(task: DatasetTask, progress: FrameProgress | None = None) -> tuple[Dataset, RecordingReport]:
    """Windows, outlier removal and C3 labels of one recording (``y`` not yet normalised).

    Raises:
        StabilityNavError: Any problem with the recording (see the module docstring).
    """
    rec = task.read.read(task.source, require=("imu",))
    _require_images(rec, task)
    _require_terrain(rec, task)
    m = task.marker
    labeller = C3Labeller(
        dictionary=m.dictionary,
        marker_id=m.marker_id,
        coverage_min=task.cfg.coverage_min,
        marker_size_m=m.marker_size_m,
    )
    return frames_from_recording(
        _with_progress(rec, progress), labeller, task.cfg, terrain=task.terrain, speed_mps=task.speed_mps
    )


# ---------------------------------------------------------------------------------------------------------
# Running tasks: in order or over a process pool, with progress and collected warnings
# ---------------------------------------------------------------------------------------------------------


class FrameProgress:
    """A frame-level tqdm bar for sequential runs (one recording after another)."""

    def __init__(self) -> None:
        self._bar = tqdm(desc="frames", unit="frame", leave=False, disable=None)

    def start(self, name: str, n_frames: int) -> None:
        self._bar.reset(total=n_frames)
        self._bar.set_postfix_str(name)

    def tick(self) -> None:
        self._bar.update(1)

    def close(self) -> None:
        self._bar.close()


def run_task(fn: Callable[..., Any], task: Any, progress: FrameProgress | None = None) -> TaskResult:
    """Run ``fn(task, progress)``; a StabilityNavError and any warnings come back in the result."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            value, error = fn(task, progress), None
        except StabilityNavError as err:
            value, error = None, err
    notes = tuple(dict.fromkeys(one_line(w.message) for w in caught))
    return TaskResult(task.source, value, error, notes)


def run_tasks(fn: Callable[..., Any], tasks: Sequence[Any], jobs: int, desc: str) -> list[TaskResult]:
    """``run_task(fn, t)`` for every task, over ``jobs`` processes; results in task order."""
    results: list[TaskResult | None] = [None] * len(tasks)
    with tqdm(total=len(tasks), desc=desc, unit="recording", disable=None) as bar:
        if jobs <= 1 or len(tasks) <= 1:
            progress = FrameProgress()
            try:
                for i, task in enumerate(tasks):
                    results[i] = run_task(fn, task, progress)
                    bar.update(1)
            finally:
                progress.close()
        else:
            _run_pool(fn, tasks, jobs, results, bar)
    return [r for r in results if r is not None]


def _run_pool(fn: Callable[..., Any], tasks: Sequence[Any], jobs: int, results: list, bar: tqdm) -> None:
    pool = ProcessPoolExecutor(max_workers=min(jobs, len(tasks)), mp_context=mp.get_context("spawn"))
    try:
        futures = {pool.submit(run_task, fn, task): i for i, task in enumerate(tasks)}
        for fut in as_completed(futures):
            results[futures[fut]] = fut.result()
            bar.set_postfix_str(Path(results[futures[fut]].source).name)
            bar.update(1)
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def settle(results: Sequence[TaskResult], strict: bool, what: str) -> list[TaskResult]:
    """Print notes and skips; return the results that succeeded.

    Raises:
        StabilityNavError: The first failure with one input or ``strict``, or when every input failed.
    """
    failed = [r for r in results if r.error is not None]
    for r in results:
        for note in r.notes:
            print(f"note: {note}")
    if failed and (strict or len(results) == 1):
        raise failed[0].error  # type: ignore[misc]
    if failed and len(failed) == len(results):
        raise type(failed[0].error)(  # type: ignore[misc]
            f"None of the {len(results)} recordings could be {what}; the first: {failed[0].error}"
        )
    for r in failed:
        print(f"skipped {r.source}: {r.error}")
    return [r for r in results if r.error is None]


# ---------------------------------------------------------------------------------------------------------
# Commands
# ---------------------------------------------------------------------------------------------------------


def label(
    inputs: Inputs,
    out: Annotated[Path, typer.Option(help="labels.csv (one input) or a folder (<stem>.csv per input).")],
    dictionary: Dictionary = None,
    marker_id: MarkerId = None,
    marker_size: MarkerSize = None,
    pose_source: Annotated[
        Optional[Path], typer.Option(help="Bag/CSV run with odometry, GPS, IMU, camera info for a video.")
    ] = None,
    image_topic: ImageTopic = None,
    imu_topic: ImuTopic = None,
    gps_topic: GpsTopic = None,
    odom_topic: OdomTopic = None,
    camera_info_topic: CameraInfoTopic = None,
    imu_to_body: ImuToBody = None,
    coverage_min: CoverageMin = DEFAULT_COVERAGE_MIN,
    stride: Stride = 100,
    resample: Resample = False,
    sort: Sort = False,
    jobs: Jobs = 1,
    strict: Strict = False,
    overwrite: Overwrite = False,
) -> None:
    """Per-frame C3 table (marker centre, circles crossed, distance scale) and per-window C3 of recordings."""
    topics = make_topics(
        image=image_topic, imu=imu_topic, gps=gps_topic, odom=odom_topic, camera_info=camera_info_topic
    )
    read = ReadOptions(topics, imu_to_body, resample, sort)
    marker = MarkerOptions(dictionary, marker_id, marker_size)
    marker.check()
    read.check()
    sources = expand_inputs(inputs)
    pairs = label_outputs(sources, out)
    check_outputs([p for pair in pairs for p in pair], overwrite)
    tasks = [
        LabelTask(src, f, w, read, marker, coverage_min, stride, pose_source)
        for src, (f, w) in zip(sources, pairs, strict=True)
    ]
    done = settle(run_tasks(label_one, tasks, jobs, "label"), strict, "labelled")
    for r in done:
        print(r.value)
    print(f"labelled {len(done)} of {len(tasks)} recording(s)")


def _check_dataset_out(out: Path, overwrite: bool) -> None:
    if out.suffix.lower() != ".npz" or out.is_dir():
        raise ConfigError(f"--out {str(out)!r} must name an .npz file, e.g. --out dataset.npz.")
    check_outputs([out], overwrite)


def _save(data: Dataset, out: Path) -> None:
    try:
        save_dataset(data, out)
    except OSError as err:
        raise ConfigError(
            f"Cannot write {str(out)!r} ({type(err).__name__}: {one_line(err)}); choose another --out."
        ) from err


def _check_velocity_source(name: str) -> None:
    if name not in VELOCITY_SOURCES:
        raise ConfigError(
            f"--velocity-source {name!r} is not known; use one of {', '.join(VELOCITY_SOURCES)}."
        )


def format_build_report(reports: Sequence[RecordingReport]) -> str:
    """Plain-text table: per recording its candidate windows, drops per rule, unlabeled and kept windows."""
    rules = [*DROP_REASONS, *OUTLIER_RULES]
    head = ["recording", "terrain", "speed", "windows", *rules, "unlabeled", "kept"]
    rows = [
        [r.run_id, r.terrain, f"{r.speed_mps:g}", str(r.n_candidates)]
        + [str({**r.dropped, **r.outliers}.get(k, 0)) for k in rules]
        + [str(r.n_unlabeled), str(r.n_frames)]
        for r in reports
    ]
    widths = [max(len(row[i]) for row in [head, *rows]) for i in range(len(head))]
    lines = [
        "  ".join(
            c.ljust(w) if i < 2 else c.rjust(w) for i, (c, w) in enumerate(zip(row, widths, strict=True))
        )
        for row in [head, *rows]
    ]
    return "\n".join(lines)


def assemble_dataset(
    parts: Sequence[tuple[Dataset, RecordingReport]], balance: bool, seed: int
) -> tuple[Dataset, BalanceReport | None]:
    """Concatenate, normalise by the dataset-wide C3_max and (optionally) balance speeds per terrain."""
    data = Dataset.concat([p for p, _ in parts])
    data = data.with_c3_max(dataset_c3_max(p.c3 for p, _ in parts))
    if not balance:
        return data, None
    return balance_speeds(data, np.random.default_rng(seed))


def _dataset_metadata(
    parts: Sequence[tuple[Dataset, RecordingReport]],
    skipped: Sequence[TaskResult],
    cfg: DatasetConfig,
    config: dict,
    bal: BalanceReport | None,
) -> dict:
    """The npz's ``metadata``: per-recording build reports, skipped inputs, settings, balancing."""
    balance = (
        None if bal is None else {f"{t}_{s:g}": [n, bal.after[(t, s)]] for (t, s), n in bal.before.items()}
    )
    return {
        "build": [rep.to_dict() for _, rep in parts],
        "skipped": [{"source": str(r.source), "error": str(r.error)} for r in skipped],
        "velocity_source": cfg.velocity_source,
        "coverage_min": cfg.coverage_min,
        "config": {**config, "velocity_source": cfg.velocity_source, "coverage_min": cfg.coverage_min},
        "balance": balance,
    }


def dataset(
    inputs: Inputs,
    out: Annotated[Path, typer.Option(help="Dataset file (.npz), written atomically.")],
    balance: Annotated[
        bool, typer.Option(help="Equal frames per speed level within a terrain (paper).")
    ] = True,
    velocity_source: Annotated[
        str, typer.Option(help="Body velocity from gps (paper), odom or wheel.")
    ] = "gps",
    stride: Stride = 100,
    coverage_min: CoverageMin = 0.8,
    seed: Annotated[int, typer.Option(help="Seed of the speed balancing.")] = 0,
    terrain: Annotated[
        Optional[str], typer.Option(help="Terrain of recordings without trial metadata.")
    ] = None,
    speed: Annotated[
        Optional[float], typer.Option(help="Commanded speed (m/s) if metadata lacks it.")
    ] = None,
    dictionary: Dictionary = None,
    marker_id: MarkerId = None,
    marker_size: MarkerSize = None,
    image_topic: ImageTopic = None,
    imu_topic: ImuTopic = None,
    gps_topic: GpsTopic = None,
    odom_topic: OdomTopic = None,
    camera_info_topic: CameraInfoTopic = None,
    imu_to_body: ImuToBody = None,
    resample: Resample = False,
    sort: Sort = False,
    jobs: Jobs = 1,
    strict: Strict = False,
    overwrite: Overwrite = False,
) -> None:
    """Labelled dataset (8 x 200 dataframes, y = C3 / C3_max) from recordings, with a build report."""
    _check_velocity_source(velocity_source)
    topics = make_topics(
        image=image_topic, imu=imu_topic, gps=gps_topic, odom=odom_topic, camera_info=camera_info_topic
    )
    read = ReadOptions(topics, imu_to_body, resample, sort)
    marker = MarkerOptions(dictionary, marker_id, marker_size)
    marker.check()
    read.check()
    cfg = DatasetConfig(
        window=WindowConfig(stride=stride), velocity_source=velocity_source, coverage_min=coverage_min
    )
    sources = expand_inputs(inputs)
    _check_dataset_out(out, overwrite)
    tasks = [DatasetTask(src, read, marker, cfg, terrain, speed) for src in sources]
    results = run_tasks(dataset_part, tasks, jobs, "dataset")
    parts = [r.value for r in settle(results, strict, "turned into labelled frames")]
    data, bal = assemble_dataset(parts, balance, seed)
    config = {
        "inputs": [str(s) for s in sources],
        "stride": stride,
        "balance": balance,
        "seed": seed,
        "resample": resample,
        **dataclasses.asdict(read.topics),
        **dataclasses.asdict(marker),
    }
    skipped = [r for r in results if r.error is not None]
    data = dataclasses.replace(data, metadata=_dataset_metadata(parts, skipped, cfg, config, bal))
    _save(data, out)
    print(format_dataset_report(data, parts, bal, len(tasks), out))


def format_dataset_report(
    data: Dataset,
    parts: Sequence[tuple[Dataset, RecordingReport]],
    bal: BalanceReport | None,
    n: int,
    out: Path,
) -> str:
    """The build table, the balancing (before -> after per terrain_speed) and a closing total line."""
    lines = [format_build_report([rep for _, rep in parts])]
    if bal is not None:
        lines.append("balance (frames per terrain_speed before -> after):\n" + bal.summary())
    lines.append(
        f"wrote {len(data)} dataframes from {len(parts)} of {n} recording(s), terrains "
        f"{', '.join(data.terrains)}, C3_max {data.c3_max:.6g} -> {out}"
    )
    return "\n".join(lines)


def dataset_stats(
    path: Annotated[Path, typer.Argument(help="Dataset file (.npz) written by `stability-nav dataset`.")],
    figure: Annotated[
        Optional[Path],
        typer.Option(help="Ground-truth figure (.png); default <dataset stem>_gt.png beside it."),
    ] = None,
    markdown: Annotated[bool, typer.Option(help="Print Table I as Markdown instead of plain text.")] = False,
    test_terrain: Annotated[
        Optional[list[str]], typer.Option(help="Terrain held out for testing (Table I sections); repeatable.")
    ] = None,
) -> None:
    """Table I of the paper (ground-truth statistics per terrain and speed) and the ground-truth figure."""
    from stability_nav.estimator.labels.dataset import load_dataset
    from stability_nav.estimator.labels.stats import format_table1, plot_ground_truth, table1

    data = load_dataset(path)
    unknown = sorted(set(test_terrain or ()) - set(data.terrains))
    if unknown:
        raise ConfigError(
            f"--test-terrain {unknown[0]!r} is not in the dataset; "
            f"terrains present: {', '.join(data.terrains)}."
        )
    rows = table1(data)
    print(format_table1(rows, "markdown" if markdown else "text", test_terrains=test_terrain or ()), end="")
    fig = figure if figure is not None else path.with_name(f"{path.stem}_gt.png")
    plot_ground_truth(data, fig)
    print(
        f"{len(data)} dataframes, {len(data.terrains)} terrain(s), C3_max {data.c3_max:.6g}; figure -> {fig}"
    )


def register(app: typer.Typer) -> None:
    """Add ``label``, ``dataset`` and ``dataset-stats`` to the ``stability-nav`` app."""
    app.command("label")(label)
    app.command("dataset")(dataset)
    app.command("dataset-stats")(dataset_stats)
