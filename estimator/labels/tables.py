"""The per-frame and per-window C3 tables of ``stability-nav label`` (:func:`label_one`).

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
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from stability_nav.errors import ConfigError, RecordingError
from stability_nav.estimator.labels.c3 import (
    FrameDetections,
    FrameLabels,
    WindowC3,
    detect_frames,
    image_frames,
    label_recording,
    recording_detector,
    window_labels,
)
from stability_nav.estimator.labels.inputs import MarkerOptions, ReadOptions, input_stem
from stability_nav.estimator.labels.tasks import FrameProgress, Log, run_tasks, settle, with_progress
from stability_nav.io.atomic import atomic_write_texts
from stability_nav.io.bag import read_bag
from stability_nav.io.readers import bag_path
from stability_nav.io.validate import one_line
from stability_nav.limits import check_setting
from stability_nav.recording import Recording
from stability_nav.spec import COVERAGE_MIN, WINDOW_SPEC, WINDOW_STRIDE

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

#: Suffix of the per-window file beside a per-frame ``.csv``.
WINDOWS_SUFFIX = ".windows.csv"


@dataclasses.dataclass(frozen=True)
class LabelTask:
    """One input of ``label`` and where its two CSV files go."""

    source: Path
    frames_csv: Path
    windows_csv: Path
    read: ReadOptions
    marker: MarkerOptions
    coverage_min: float = COVERAGE_MIN
    stride: int = WINDOW_STRIDE
    pose_source: Path | None = None

    def __post_init__(self) -> None:
        check_setting("LabelTask.coverage_min", self.coverage_min, "coverage_min")
        check_setting("LabelTask.stride", self.stride, "stride")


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
        raise ConfigError(f"--out {str(out)!r} is a file but not a .csv; pass labels.csv (one input) or a folder.")
    stems = [input_stem(p) for p in inputs]
    dup = sorted({s for s in stems if stems.count(s) > 1})
    if dup:
        raise ConfigError(
            f"Inputs share the output name {dup[0]!r} (e.g. two folders with the same name); "
            "label them with separate --out folders."
        )
    return [(out / f"{s}.csv", out / f"{s}{WINDOWS_SUFFIX}") for s in stems]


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
        atomic_write_texts(files)
    except OSError as err:
        raise ConfigError(
            f"Cannot write {str(files[0][0].parent)!r} ({type(err).__name__}: {one_line(err)}); choose another --out."
        ) from err


def frame_table(labels: FrameLabels, t0_ns: int) -> dict[str, np.ndarray]:
    """The per-frame columns of :data:`FRAME_COLUMNS`, each (N,)."""
    table = {"t": (labels.t_ns - t0_ns).astype(np.float64) * 1e-9, **labels.columns()}
    return {**table, "detected": labels.detected.astype(np.int64), "d_marker_m": labels.d_marker_m}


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


def window_clock(recording: Recording, frame_t_ns: np.ndarray | None) -> tuple[np.ndarray, str]:
    """Stamps (M,) int64 ns that windows count samples of: the IMU's, else a 200 Hz clock over the frames
    (``frame_t_ns`` (N,) ns, needed only when the recording has no IMU)."""
    if recording.imu is not None:
        return np.asarray(recording.imu.t_ns, np.int64), "IMU"
    if frame_t_ns is None:
        raise ValueError("window_clock needs the frame stamps of a recording without IMU.")
    span_ns = int(frame_t_ns[-1] - frame_t_ns[0])
    n = int(span_ns * WINDOW_SPEC.rate_hz // 1e9) + 1
    step = np.arange(n, dtype=np.float64) * (1e9 / WINDOW_SPEC.rate_hz)
    return int(frame_t_ns[0]) + np.rint(step).astype(np.int64), "frame-time"


def label_windows(
    recording: Recording, frame_t_ns: np.ndarray | None, stride: int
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
    if labels.c3_method != "paper":
        dist += f"; {labels.c3_method} C3"
    return (
        f"{input_stem(task.source)}: {n} frames, marker in {int(labels.detected.sum())}, "
        f"{int(labels.valid.sum())} with a circle count; {dist}; {len(res.c3)} {basis} windows, "
        f"{len(res.skipped)} skipped ({_skip_counts(res)}) -> {task.frames_csv}, {task.windows_csv}"
    )


def _detect_early(task: LabelTask, progress: FrameProgress | None) -> FrameDetections | None:
    """Detect the marker in a bag's frames while :func:`label_one` reads its other streams (the detection runs
    in C on worker threads, the stream reading in Python on this one's caller).

    Reads the image topic alone. Returns None when that fails in any way: the full read then reports the
    problem (or the frames are detected after it, as without this head start).
    """
    try:
        topics = dataclasses.replace(task.read.topics, imu="", gps="", odom="", camera_info="")
        images = read_bag(bag_path(task.source), topics=topics, required=("image",))  # type: ignore[arg-type]
        detector = recording_detector(images, task.marker.dictionary, task.marker.marker_id)
        return detect_frames(image_frames(with_progress(images, progress).images), detector)
    except Exception:  # noqa: BLE001 - the full read and labelling raise the real error, once
        return None


def label_one(task: LabelTask, progress: FrameProgress | None = None) -> str:
    """Label one input and write its two CSV files; returns the summary line.

    Raises:
        StabilityNavError: Any problem with the recording (see the module docstring).
    """
    m = task.marker
    with ThreadPoolExecutor(1, thread_name_prefix="early-detection") as pool:
        early = pool.submit(_detect_early, task, progress) if bag_path(task.source) is not None else None
        rec = task.read.read(task.source, require=("images",), pose_source=task.pose_source)
        detections = early.result() if early is not None else None
    # windows on the IMU clock need no frame stamps: the image topic is then read once, by the labelling
    frame_t = None if rec.imu is not None else np.asarray(rec.images.stamps(), np.int64)  # type: ignore[union-attr]
    t_start, t_end, basis = label_windows(rec, frame_t, task.stride)
    labels = label_recording(
        rec if detections is not None else with_progress(rec, progress),
        dictionary=m.dictionary,
        marker_id=m.marker_id,
        coverage_min=task.coverage_min,
        marker_size_m=m.marker_size_m,
        detections=detections,
        c3=m.c3,
        compensation=m.compensation(),
    )
    res = window_labels(labels, t_start, t_end, task.coverage_min)
    t0 = int(min(labels.t_ns[0], t_start[0]))
    write_texts_atomic(
        [
            (task.frames_csv, csv_text(frame_table(labels, t0), FRAME_COLUMNS)),
            (task.windows_csv, csv_text(window_table(res, t_start, t_end, t0), WINDOW_COLUMNS)),
        ]
    )
    return _label_summary(task, labels, res, basis)


def label_recordings(
    tasks: Sequence[LabelTask], *, jobs: int = 1, strict: bool = True, log: Log = print, cluster: str | None = None
) -> list[str]:
    """Label every task (:func:`label_one`, over ``jobs`` processes or on the Ray ``cluster``); one summary line
    per recording and a total.

    Raises:
        StabilityNavError: With ``strict`` the first failure; else when every recording failed.
    """
    check_setting("jobs", jobs, "jobs")
    results = run_tasks(label_one, tasks, jobs, "label", cluster)
    done = settle(results, strict, log)
    if not done:
        first = results[0].error
        raise type(first)(f"None of the {len(results)} recordings could be labelled; the first: {first}")
    return [r.value for r in done] + [f"labelled {len(done)} of {len(tasks)} recording(s)"]
