"""The dataset pipeline: recordings -> windows -> C3 labels -> one normalised, optionally balanced dataset.

:func:`build_dataset` is the one way to build a dataset (the ``stability-nav dataset`` command, the demo and
the paper reproduction call it). Per recording (:func:`windows_from_recording`): cut windows
(:func:`~stability_nav.estimator.labels.windows.make_windows`), drop outliers
(:func:`~stability_nav.estimator.labels.outliers.find_outliers`), label every remaining window with a
``label_fn`` that returns the raw C3 score and the fraction of the window's camera frames that had a usable
marker detection, and drop windows whose coverage is below ``DatasetConfig.coverage_min`` (counted as
``unlabeled``). Over all recordings (:func:`assemble_dataset`): concatenate, normalise ``y = c3 / c3_max``
with ``c3_max`` the largest C3 over all terrains (the paper's ``C3_max``,
:func:`~stability_nav.estimator.labels.c3.dataset_c3_max`), so ``y`` lies in [0, 1], and, when asked,
balance the speed levels of each terrain (:func:`~stability_nav.estimator.labels.dataset.balance_speeds`).

A recording's terrain is ``metadata["terrain"]["name"]`` and its commanded speed ``metadata["speed_mps"]``
when present, else the ``terrain`` / ``speed_mps`` arguments; without either speed it is the median
measured window speed rounded to the nearest ``DatasetConfig.speed_round_mps`` (0.5 m/s). Its run id is
``metadata["trial_id"]`` else the last part of ``recording.source``.

Sources are :class:`~stability_nav.recording.Recording` objects or paths (read with
:class:`~stability_nav.estimator.labels.inputs.ReadOptions`; expand folders first with
:func:`~stability_nav.estimator.labels.inputs.expand_inputs`), processed in order or over ``jobs`` processes.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Callable

import numpy as np

from stability_nav.errors import ConfigError, DatasetError, RecordingError
from stability_nav.estimator.labels.c3 import dataset_c3_max
from stability_nav.estimator.labels.dataset import BalanceReport, Dataset, balance_speeds
from stability_nav.estimator.labels.inputs import MarkerOptions, ReadOptions
from stability_nav.estimator.labels.outliers import OUTLIER_RULES, OutlierConfig, find_outliers
from stability_nav.estimator.labels.tasks import FrameProgress, Log, TaskResult, run_tasks, settle, with_progress
from stability_nav.estimator.labels.velocity import check_velocity_source
from stability_nav.estimator.labels.windows import DROP_REASONS, WindowConfig, Windows, make_windows
from stability_nav.io.trial_meta import TrialMeta
from stability_nav.limits import check_setting
from stability_nav.recording import Recording
from stability_nav.spec import COVERAGE_MIN

#: ``label_fn(recording, t_start_ns (N,), t_end_ns (N,)) -> (c3 (N,), coverage (N,) in [0, 1])``.
LabelFn = Callable[[Recording, np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]

#: A source of :func:`build_dataset`: a recording in memory or a path that ``ReadOptions`` reads.
Source = Recording | str | os.PathLike


@dataclass(frozen=True)
class DatasetConfig:
    """How recordings become labelled windows.

    Attributes:
        window: Window settings.
        outliers: Outlier rules.
        velocity_source: ``"gps"`` (paper), ``"odom"`` or ``"wheel"``.
        coverage_min: Windows whose label coverage is below this fraction are dropped as unlabeled.
        speed_round_mps: Step to round the measured speed to when no commanded speed is known (m/s).
        skip_empty: In :func:`build_dataset`, skip (and report) recordings that give no windows or cannot be
            read or labelled, instead of raising the first such error.
    """

    window: WindowConfig = field(default_factory=WindowConfig)
    outliers: OutlierConfig = field(default_factory=OutlierConfig)
    velocity_source: str = "gps"
    coverage_min: float = COVERAGE_MIN
    speed_round_mps: float = 0.5
    skip_empty: bool = False

    def __post_init__(self) -> None:
        check_setting("DatasetConfig.coverage_min", self.coverage_min, "coverage_min")
        check_setting("DatasetConfig.speed_round_mps", self.speed_round_mps, "speed")
        check_setting("DatasetConfig.window.stride", self.window.stride, "stride")


@dataclass
class RecordingReport:
    """What happened to one recording's windows.

    Attributes:
        run_id, source, terrain, speed_mps: Identity of the recording.
        n_candidates: Windows that fit in the recording.
        dropped: Windows dropped while cutting (``imu_gap``, ``non_finite``, ``no_velocity``).
        outliers: Windows each outlier rule flagged.
        n_unlabeled: Windows dropped for label coverage below ``coverage_min``.
        n_windows: Windows kept.
        error: Why the recording gave no windows (with ``skip_empty``), else None.
        mujoco_version: MuJoCo version that simulated it (from ``trial.json``; None for a real robot's run).
    """

    run_id: str
    source: str
    terrain: str = ""
    speed_mps: float = float("nan")
    n_candidates: int = 0
    dropped: dict[str, int] = field(default_factory=dict)
    outliers: dict[str, int] = field(default_factory=dict)
    n_unlabeled: int = 0
    n_windows: int = 0
    error: str | None = None
    mujoco_version: str | None = None

    def summary(self) -> str:
        """One line per recording."""
        if self.error:
            return f"{self.run_id}: skipped ({self.error})"
        drops = ", ".join(f"{k} {v}" for k, v in {**self.dropped, **self.outliers}.items() if v)
        return (
            f"{self.run_id} [{self.terrain} {self.speed_mps:g} m/s]: {self.n_windows}/{self.n_candidates} "
            f"windows (dropped: {drops or 'none'}; unlabeled {self.n_unlabeled})"
        )

    def to_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass
class BuildReport:
    """What :func:`build_dataset` did: per-recording reports, the normaliser, the balancing, the notes.

    Attributes:
        recordings: One report per source, in order (failed ones with ``error`` set, with ``skip_empty``).
        c3_max: The normaliser of ``y``.
        balance: Windows per ``(terrain, speed)`` before and after balancing; None when not balanced.
        notes: Warnings the readers and the labeller raised, one line each.
    """

    recordings: list[RecordingReport] = field(default_factory=list)
    c3_max: float = float("nan")
    balance: BalanceReport | None = None
    notes: list[str] = field(default_factory=list)

    @property
    def n_windows(self) -> int:
        return sum(r.n_windows for r in self.recordings)

    @property
    def built(self) -> list[RecordingReport]:
        """Reports of the recordings that gave windows."""
        return [r for r in self.recordings if r.error is None]

    @property
    def skipped(self) -> list[RecordingReport]:
        """Reports of the recordings that failed (with ``skip_empty``)."""
        return [r for r in self.recordings if r.error is not None]

    def summary(self) -> str:
        lines = [r.summary() for r in self.recordings]
        return "\n".join(lines + [f"total {self.n_windows} windows, c3_max {self.c3_max:g}"])


def _trial_terrain(recording: Recording) -> str | None:
    """The terrain name its trial metadata gives (a ``TerrainSpec`` dict or a bare name), or None."""
    t = TrialMeta.of(recording.metadata).terrain
    return t.get("name") if isinstance(t, dict) else t


def _meta_terrain(recording: Recording, terrain: str | None) -> str:
    name = _trial_terrain(recording) or terrain
    if not name:
        raise DatasetError(
            f"Recording {recording.source!r} has no metadata['terrain']['name']; pass terrain=... (e.g. 'grass')."
        )
    return str(name)


def _meta_speed(recording: Recording, speed_mps: float | None, windows: Windows, step: float) -> float:
    s = TrialMeta.of(recording.metadata).speed_mps
    s = speed_mps if s is None else s
    if s is not None:
        return float(s)
    return float(np.round(np.median(windows.speed) / step) * step)


def _run_id(recording: Recording, run_id: str | None) -> str:
    trial_id = TrialMeta.of(recording.metadata).trial_id
    return str(run_id or trial_id or Path(str(recording.source)).name or "run")


def _labels(recording: Recording, w: Windows, label_fn: LabelFn, cfg: DatasetConfig) -> tuple:
    """Call ``label_fn`` and check its output; returns ``(c3, coverage, labelled mask)``."""
    c3, cov = label_fn(recording, w.t_start_ns, w.t_end_ns)
    c3, cov = np.asarray(c3, np.float64), np.asarray(cov, np.float64)
    if c3.shape != (len(w),) or cov.shape != (len(w),):
        raise DatasetError(
            f"label_fn returned shapes {c3.shape} and {cov.shape} for {len(w)} windows of "
            f"{recording.source!r}; it must return (c3 (N,), coverage (N,))."
        )
    labelled = np.nan_to_num(cov, nan=0.0) >= cfg.coverage_min
    bad = labelled & ~(np.isfinite(c3) & (c3 >= 0))
    if bad.any():
        raise DatasetError(
            f"label_fn returned {int(bad.sum())} NaN or negative C3 values for labelled windows of "
            f"{recording.source!r} (e.g. {c3[bad][0]!r}); fix the labeller."
        )
    return c3, cov, labelled


def windows_from_recording(
    recording: Recording,
    label_fn: LabelFn | None = None,
    cfg: DatasetConfig | None = None,
    *,
    terrain: str | None = None,
    speed_mps: float | None = None,
    run_id: str | None = None,
) -> tuple[Dataset, RecordingReport]:
    """Windows, outlier removal and labels of one recording (not yet normalised: ``c3_max`` is NaN).

    Args:
        recording: The recording.
        label_fn: C3 labeller (default :func:`default_label_fn` with ``cfg.coverage_min``).
        cfg: Build settings.
        terrain, speed_mps, run_id: Used when the recording's metadata does not say.

    Raises:
        DatasetError: no window survives (says how many windows each rule dropped), no terrain known,
            bad labeller output.
        LabelError: the labeller cannot label the recording (no images, marker never seen).
    """
    cfg = cfg or DatasetConfig()
    label_fn = label_fn or default_label_fn(cfg.coverage_min)
    rid, name = _run_id(recording, run_id), _meta_terrain(recording, terrain)
    w = make_windows(recording, cfg.window, cfg.velocity_source)
    out = find_outliers(w, cfg.outliers)
    report = RecordingReport(
        rid,
        str(recording.source),
        name,
        n_candidates=w.n_candidates,
        dropped=dict(w.dropped),
        outliers=dict(out.counts),
        mujoco_version=TrialMeta.of(recording.metadata).mujoco_version,
    )
    if out.n_kept == 0:
        raise DatasetError(
            f"All {out.n_total} windows of {recording.source!r} are outliers ({out.summary()}); "
            "relax the OutlierConfig thresholds if the recording is valid."
        )
    w = w.subset(out.keep)
    report.speed_mps = _meta_speed(recording, speed_mps, w, cfg.speed_round_mps)
    c3, cov, labelled = _labels(recording, w, label_fn, cfg)
    report.n_unlabeled, report.n_windows = int((~labelled).sum()), int(labelled.sum())
    if not labelled.any():
        raise DatasetError(
            f"No window of {recording.source!r} has label coverage >= {cfg.coverage_min:g} "
            f"(max {np.nanmax(cov, initial=0.0):.2f}); check the marker is visible or lower coverage_min."
        )
    return _part(w.subset(labelled), c3[labelled], cov[labelled], name, report.speed_mps, rid), report


def _part(w: Windows, c3: np.ndarray, cov: np.ndarray, terrain: str, speed: float, run_id: str) -> Dataset:
    n = len(w)
    return Dataset(
        X=w.X,
        y=np.full(n, np.nan, np.float32),
        c3=c3,
        coverage=cov,
        terrain=np.full(n, terrain),
        speed=np.full(n, speed),
        run_id=np.full(n, run_id),
        t_start_ns=w.t_start_ns,
        t_end_ns=w.t_end_ns,
        pose=w.pose,
        c3_max=float("nan"),
    )


def default_label_fn(coverage_min: float = COVERAGE_MIN) -> LabelFn:
    """The paper's labeller: ArUco detection, CC per frame and C3 per window (:mod:`.c3`'s ``C3Labeller``).

    Marker dictionary and id come from ``metadata["marker"]``; windows below ``coverage_min`` come back NaN.
    """
    return MarkerOptions().labeller(coverage_min)


# --------------------------------------------------------------------------------------------------------
# One source (runs in a worker process when jobs > 1)
# --------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class DatasetTask:
    """One source of :func:`build_dataset` (frozen: it travels to worker processes)."""

    source: Source
    cfg: DatasetConfig
    label_fn: LabelFn | None = None
    read: ReadOptions = field(default_factory=ReadOptions)
    marker: MarkerOptions = field(default_factory=MarkerOptions)
    terrain: str | None = None
    speed_mps: float | None = None
    pose_source: Path | None = None


def _require_images(rec: Recording, task: DatasetTask) -> None:
    if rec.images is not None:
        return
    from stability_nav.io.bag import format_topics
    from stability_nav.io.readers import detect_kind, list_topics

    kind = detect_kind(task.source)
    have = format_topics(list_topics(task.source)) if kind in ("ros1", "ros2") else f"a {kind} recording"
    raise RecordingError(
        f"{task.source}: no camera images on {task.read.topics.image!r} (it has {have}); C3 labels need the "
        "marker camera: pass --image-topic."
    )


def _require_terrain(rec: Recording, task: DatasetTask) -> None:
    if task.terrain is None and not _trial_terrain(rec):
        raise DatasetError(
            f"{task.source}: no trial metadata says the terrain; pass --terrain NAME (e.g. --terrain grass)."
        )


def dataset_part(task: DatasetTask, progress: FrameProgress | None = None) -> tuple[Dataset, RecordingReport]:
    """Windows, outlier removal and C3 labels of one source (``y`` not yet normalised).

    A path is read with ``task.read`` and, with the default labeller, must have camera images and a terrain
    (trial metadata or ``task.terrain``).

    Raises:
        StabilityNavError: Any problem with the recording (unreadable, no IMU, no marker, too short, ...).
    """
    if isinstance(task.source, Recording):
        rec = task.source
    else:
        rec = task.read.read(Path(task.source), require=("imu",), pose_source=task.pose_source)
        if task.label_fn is None:
            _require_images(rec, task)
        _require_terrain(rec, task)
    label_fn = task.label_fn or task.marker.labeller(task.cfg.coverage_min)
    return windows_from_recording(
        with_progress(rec, progress), label_fn, task.cfg, terrain=task.terrain, speed_mps=task.speed_mps
    )


# --------------------------------------------------------------------------------------------------------
# All sources
# --------------------------------------------------------------------------------------------------------


def assemble_dataset(
    parts: Sequence[Dataset], *, c3_max: float | None = None, balance: bool = False, seed: int = 0
) -> tuple[Dataset, BalanceReport | None]:
    """Concatenate per-recording parts, normalise ``y = c3 / c3_max`` and optionally balance speeds.

    Args:
        parts: Unnormalised parts (``windows_from_recording``), in order.
        c3_max: Normaliser; default the largest C3 over all parts (:func:`~.c3.dataset_c3_max`). Pass the
            training set's value when building a separate test set.
        balance: Downsample every speed level of a terrain to the smallest (paper Sec. IV-D).
        seed: Seed of the balancing.

    Raises:
        DatasetError: ``c3_max`` below the largest C3. LabelError: every C3 is 0 or NaN.
    """
    data = Dataset.concat(list(parts))
    data = data.with_c3_max(dataset_c3_max(p.c3 for p in parts) if c3_max is None else c3_max)
    if not balance:
        return data, None
    return balance_speeds(data, np.random.default_rng(seed))


def _per_source(values: Sequence | None, n: int, name: str) -> list:
    if values is None:
        return [None] * n
    if len(values) != n:
        raise ConfigError(f"{name} has {len(values)} entries for {n} sources; pass one per source or None.")
    return list(values)


def _failed_report(result: TaskResult) -> RecordingReport:
    src = result.task.source
    run_id = _run_id(src, None) if isinstance(src, Recording) else Path(str(src)).name
    source = str(src.source) if isinstance(src, Recording) else str(src)
    return RecordingReport(run_id, source, error=str(result.error))


def simulator_versions(reports: Sequence[RecordingReport]) -> list[str]:
    """The sorted distinct MuJoCo versions that simulated the recordings (real runs have none)."""
    return sorted({r.mujoco_version for r in reports if r.mujoco_version})


def c3_record(label_fn: LabelFn | None, marker: MarkerOptions) -> dict:
    """How a dataset's labels are counted (its ``metadata["c3"]``): the labeller's ``c3_record()``
    (``{"method": "paper"}`` or ``{"method": "compensated", "cutoff_hz": ..., "order": ...}``), or
    ``{"method": "custom"}`` for a labelling function that does not say."""
    fn = label_fn if label_fn is not None else marker.labeller(COVERAGE_MIN)
    record = getattr(fn, "c3_record", None)
    return dict(record()) if callable(record) else {"method": "custom"}


def _metadata(report: BuildReport, cfg: DatasetConfig, config: dict | None, c3: dict | None = None) -> dict:
    """The dataset's ``metadata``: per-recording build reports, skipped sources, settings, balancing, the C3
    variant (``c3``, see :func:`c3_record`) and the MuJoCo versions that simulated the recordings
    (``mujoco_versions``; empty for real runs)."""
    bal = report.balance
    balance = None if bal is None else {f"{t}_{s:g}": [n, bal.after[(t, s)]] for (t, s), n in bal.before.items()}
    settings = {"velocity_source": cfg.velocity_source, "coverage_min": cfg.coverage_min}
    return {
        "build": [r.to_dict() for r in report.built],
        "skipped": [{"source": r.source, "error": r.error} for r in report.skipped],
        **settings,
        "config": {**(config or {}), **settings},
        "balance": balance,
        "c3": c3 or {"method": "paper"},
        "mujoco_versions": simulator_versions(report.built),
    }


def build_dataset(
    sources: Sequence[Source],
    label_fn: LabelFn | None = None,
    cfg: DatasetConfig | None = None,
    *,
    terrains: Sequence[str | None] | None = None,
    speeds: Sequence[float | None] | None = None,
    c3_max: float | None = None,
    balance: bool = False,
    seed: int = 0,
    read: ReadOptions | None = None,
    marker: MarkerOptions | None = None,
    pose_source: str | os.PathLike | None = None,
    jobs: int = 1,
    config: dict | None = None,
    log: Log | None = None,
    cluster: str | None = None,
) -> tuple[Dataset, BuildReport]:
    """Build one labelled, normalised dataset from recordings or recording paths.

    Args:
        sources: Recordings and/or paths of recordings (one each; expand folders with ``expand_inputs``).
        label_fn: C3 labeller; default ``marker.labeller(cfg.coverage_min)`` (the paper's Algorithm 1).
        cfg: Window, outlier and label settings; ``cfg.skip_empty`` skips failing sources.
        terrains, speeds: Per-source fallbacks for recordings whose metadata lacks the terrain / speed.
        c3_max: Normaliser; default the largest C3 over all sources (all terrains).
        balance: Balance the speed levels of each terrain (seeded by ``seed``).
        read: How paths are read (topics, IMU mounting, resampling).
        marker: The tracked marker (None fields: from the trial metadata).
        pose_source: A bag or CSV run whose IMU, GPS, odometry and camera info fill in what path sources
            lack (a video has frames only; see :func:`~stability_nav.io.readers.read_recording`).
        jobs: Worker processes (one source each, at most :data:`~stability_nav.limits.JOBS_MAX`).
        config: Extra settings recorded in ``metadata["config"]``.
        log: Receives ``note: ...`` and ``skipped ...: ...`` lines (default: notes re-issued as warnings).
        cluster: ``"auto"`` or a Ray address: the per-source work runs on Ray
            (:func:`stability_nav.parallel.run_tasks`); None: here or over ``jobs`` processes.

    Returns:
        The dataset (``metadata``: build reports, skipped sources, settings, balancing) and the report.

    Raises:
        StabilityNavError: The first failing source (without ``cfg.skip_empty``).
        DatasetError: No source gave windows.
    """
    cfg = cfg or DatasetConfig()
    check_velocity_source(cfg.velocity_source)
    check_setting("jobs", jobs, "jobs")
    check_setting("seed", seed, "seed")
    pose = None if pose_source is None else Path(pose_source)
    n = len(sources)
    per_t, per_s = _per_source(terrains, n, "terrains"), _per_source(speeds, n, "speeds")
    read, marker = read or ReadOptions(), marker or MarkerOptions()
    tasks = [
        DatasetTask(s, cfg, label_fn, read, marker, t, v, pose) for s, t, v in zip(sources, per_t, per_s, strict=True)
    ]
    results = run_tasks(dataset_part, tasks, jobs, "dataset", cluster)
    report = BuildReport(notes=[note for r in results for note in r.notes])
    done = settle(results, not cfg.skip_empty, log or _warn)
    ok = {id(r) for r in done}
    report.recordings = [r.value[1] if id(r) in ok else _failed_report(r) for r in results]
    versions = simulator_versions(report.built)
    if len(versions) > 1:
        note = (
            f"the recordings were simulated by {len(versions)} MuJoCo versions ({', '.join(versions)}), "
            "whose physics differ; re-simulate them with one (constraints.txt pins the results' version)."
        )
        report.notes.append(note)
        (log or _warn)(f"note: {note}")
    if not done:
        raise DatasetError(
            "No windows from any recording: "
            + ("; ".join(r.error or "" for r in report.recordings) or "no recordings were given")
            + "."
        )
    data, report.balance = assemble_dataset([r.value[0] for r in done], c3_max=c3_max, balance=balance, seed=seed)
    report.c3_max = data.c3_max
    return replace(data, metadata=_metadata(report, cfg, config, c3_record(label_fn, marker))), report


def _warn(line: str) -> None:
    if line.startswith("note: "):
        import warnings

        warnings.warn(line.removeprefix("note: "), stacklevel=3)


# --------------------------------------------------------------------------------------------------------
# Reports
# --------------------------------------------------------------------------------------------------------


def format_build_report(reports: Sequence[RecordingReport]) -> str:
    """Plain-text table: per recording its candidate windows, drops per rule, unlabeled and kept windows."""
    rules = [*DROP_REASONS, *OUTLIER_RULES]
    head = ["recording", "terrain", "speed", "windows", *rules, "unlabeled", "kept"]
    rows = [
        [r.run_id, r.terrain, f"{r.speed_mps:g}", str(r.n_candidates)]
        + [str({**r.dropped, **r.outliers}.get(k, 0)) for k in rules]
        + [str(r.n_unlabeled), str(r.n_windows)]
        for r in reports
    ]
    widths = [max(len(row[i]) for row in [head, *rows]) for i in range(len(head))]
    lines = [
        "  ".join(c.ljust(w) if i < 2 else c.rjust(w) for i, (c, w) in enumerate(zip(row, widths, strict=True)))
        for row in [head, *rows]
    ]
    return "\n".join(lines)


def format_dataset_report(data: Dataset, report: BuildReport, out: Path | str) -> str:
    """The build table, the balancing (before -> after per terrain_speed) and a closing total line."""
    lines = [format_build_report(report.built)]
    if report.balance is not None:
        lines.append("balance (windows per terrain_speed before -> after):\n" + report.balance.summary())
    lines.append(
        f"wrote {len(data)} windows from {len(report.built)} of {len(report.recordings)} recording(s), "
        f"terrains {', '.join(data.terrains)}, C3_max {data.c3_max:.6g} -> {out}"
    )
    return "\n".join(lines)
