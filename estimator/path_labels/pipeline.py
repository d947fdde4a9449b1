"""Label recordings' paths end to end: read, label every drive, put them in one frame, grid, write the folder.

:func:`label_paths` is what ``stability-nav label-path`` runs. A problem with one recording (unreadable, no
pose source, never moved, ...) is an error when it is the only input or with ``strict``; with several
inputs that recording is reported as ``skipped <input>: <reason>`` and the others go on.

Several drives share one frame: GPS drives are put in the ENU frame of the first GPS drive's origin; odometry
drives are assumed to share their odometry frame (true for one simulated world); dead-reckoned drives each
start at (0, 0). Mixing pose sources in one grid is refused.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stability_nav.errors import ConfigError, LabelError
from stability_nav.estimator.labels.inputs import ReadOptions
from stability_nav.estimator.labels.tasks import Log, run_tasks, settle, with_progress
from stability_nav.estimator.path_labels.label_files import check_out_dir, write_outputs
from stability_nav.estimator.path_labels.rasterise import GridConfig, build_grid
from stability_nav.estimator.path_labels.table import (
    C3Fn,
    PathLabelConfig,
    PathLabels,
    PoseTrack,
    concat_columns,
    label_drive,
    reframe_enu,
    with_recording_index,
)
from stability_nav.io.outputs import final_path

#: The pose convention, as written into ``meta.json``.
POSE_CONVENTION = (
    "t is the window's centre time (t_first + t_last) / 2 of its IMU stamps; x, y, heading are the pose track "
    "linearly interpolated there; speed is the window's mean planar body speed"
)


@dataclass(frozen=True)
class PathTask:
    """One recording to label (what the task runner passes around)."""

    source: Path
    read: ReadOptions


@dataclass(frozen=True)
class LabelPathReport:
    """What :func:`label_paths` did.

    Attributes:
        out: Output folder.
        files: Files written.
        labels: The labelled drives (in one frame).
        windows: Windows labelled.
        drive_s: Summed drive duration (s, first to last window stamp per drive).
        label_s: Wall time of reading and labelling (s).
        skipped: ``(input, reason)`` of skipped recordings.
    """

    out: Path
    files: list[Path]
    labels: list[PathLabels]
    windows: int
    drive_s: float
    label_s: float
    skipped: list[tuple[str, str]]

    @property
    def windows_per_s(self) -> float:
        return self.windows / self.label_s if self.label_s > 0 else float("nan")

    @property
    def real_time_factor(self) -> float:
        """Drive time per wall-clock time of labelling (> 1: faster than real time)."""
        return self.drive_s / self.label_s if self.label_s > 0 else float("nan")


def _label_task(task: PathTask, progress, *, estimator, cfg: PathLabelConfig, c3_fn: C3Fn | None) -> PathLabels:
    need_images = c3_fn is not None
    rec = task.read.read(task.source, require=["imu"])
    if not need_images:
        rec = dataclasses.replace(rec, images=None)
    return label_drive(with_progress(rec, progress), estimator, cfg, c3_fn=c3_fn)


def _same_frame(labels: list[PathLabels]) -> list[PathLabels]:
    """The drives in one frame (see the module docstring); renumbered ``recording`` columns."""
    kinds = sorted({lab.pose_source for lab in labels})
    if len(kinds) > 1:
        raise ConfigError(
            f"The drives have different pose sources ({', '.join(kinds)}), so they share no frame; "
            "label them separately or pass one --pose-source for all."
        )
    origin = next((lab.origin for lab in labels if lab.origin is not None), None)
    out = []
    for i, lab in enumerate(labels):
        if kinds[0] == "gps" and lab.origin is not None and lab.origin != origin:
            xy = reframe_enu(np.column_stack([lab.columns["x"], lab.columns["y"]]), lab.origin, origin)
            cols = {**lab.columns, "x": xy[:, 0], "y": xy[:, 1]}
            track = PoseTrack(lab.track.t_ns, reframe_enu(lab.track.xy, lab.origin, origin), lab.track.heading)
            lab = dataclasses.replace(lab, columns=cols, track=track, origin=origin)
        out.append(with_recording_index(lab, i))
    return out


def grid_speed_levels(labels: Sequence[PathLabels], grid_cfg: GridConfig) -> list[float]:
    """Speed levels (m/s) of the grid's cost map: the configured ones, else one level at the median speed
    of the windows (at least 0.05 m/s, rounded to 0.01)."""
    if grid_cfg.speed_levels_mps is not None:
        return [float(s) for s in grid_cfg.speed_levels_mps]
    speeds = np.concatenate([lab.columns["speed"] for lab in labels])
    return [max(0.05, round(float(np.median(speeds)), 2))]


def _meta(labels, sources, cfg, grid_cfg, grid, model: str, c3_max, report: dict) -> dict:
    return {
        "format": "stability_nav.path_labels/1",
        "inputs": [str(s) for s in sources],
        "model": model,
        "c3_max": c3_max,
        "pose_convention": POSE_CONVENTION,
        "frame": {
            "pose_source": labels[0].pose_source,
            "origin_lat_lon_alt": None if labels[0].origin is None else list(labels[0].origin),
            "frame_id": grid.frame_id,
        },
        "labelling": dataclasses.asdict(cfg),
        "grid": {
            "resolution_m": grid.resolution_m,
            "origin_m": list(grid.origin_m),
            "shape": list(grid.shape),
            "footprint_m": list(grid_cfg.footprint_m),
            "layers": sorted(grid.layers),
            "speed_levels_mps": grid_speed_levels(labels, grid_cfg),
            "per_level_layers": grid_cfg.speed_levels_mps is not None,
        },
        "drives": [lab.summary() for lab in labels],
        "run": report,
    }


def label_paths(
    sources: Sequence[Path],
    out: Path,
    estimator,
    *,
    read: ReadOptions | None = None,
    cfg: PathLabelConfig | None = None,
    grid_cfg: GridConfig | None = None,
    c3_fn: C3Fn | None = None,
    overwrite: bool = False,
    strict: bool = False,
    model_name: str = "default",
    extra: Callable[[Path, object, dict], None] | None = None,
    log: Log = print,
) -> LabelPathReport:
    """Label the drives of ``sources`` and write the output folder ``out`` (:mod:`~.outputs`).

    Args:
        sources: Recordings (already expanded, e.g. by ``expand_inputs``).
        out: Output folder; checked before any work.
        estimator: The stability estimator.
        read: How recordings are read (topics, mounting, resampling).
        cfg: Labelling settings; grid_cfg: grid settings.
        c3_fn: C3 labeller for recordings with camera images (None: no ``c3``).
        overwrite: Replace an earlier label-path output in ``out``.
        strict: Fail on the first recording that fails, even with several inputs.
        model_name: How the model is named in ``meta.json``.
        extra: ``extra(staged_folder, grid, meta)`` writes more files before the folder is renamed.
        log: Where notes and skipped inputs go.

    Raises:
        StabilityNavError: a bad output location, or a failing recording (see the module docstring).
    """
    read, cfg, grid_cfg = read or ReadOptions(), cfg or PathLabelConfig(), grid_cfg or GridConfig()
    check_out_dir(out, overwrite)
    tasks = [PathTask(Path(s), read) for s in sources]
    fn = _bind(estimator, cfg, c3_fn)
    t0 = time.perf_counter()
    results = run_tasks(fn, tasks, jobs=1, desc="label-path")
    label_s = time.perf_counter() - t0
    ok = settle(results, strict=strict or len(tasks) == 1, log=log)
    if not ok:
        raise LabelError(f"No recording could be labelled (all {len(tasks)} failed; see the skipped lines above).")
    labels = _same_frame([r.value for r in ok])
    columns = concat_columns(labels)
    grid = build_grid(labels, grid_cfg)
    drive_s = float(sum((lab.columns["t_end_ns"].max() - lab.columns["t_start_ns"].min()) * 1e-9 for lab in labels))
    run = {"windows": len(columns["t_ns"]), "drive_s": drive_s, "label_wall_s": label_s}
    meta = _meta(labels, [t.source for t in tasks], cfg, grid_cfg, grid, model_name, _c3_max(estimator), run)
    files = write_outputs(out, labels, columns, grid, meta, extra=None if extra is None else _staged(extra, grid, meta))
    skipped = [(str(r.task.source), str(r.error)) for r in results if r.error is not None]
    return LabelPathReport(final_path(out), files, labels, len(columns["t_ns"]), drive_s, label_s, skipped)


def _bind(estimator, cfg, c3_fn):
    import functools

    return functools.partial(_label_task, estimator=estimator, cfg=cfg, c3_fn=c3_fn)


def _staged(extra, grid, meta):
    return lambda folder: extra(folder, grid, meta)


def _c3_max(estimator):
    value = getattr(estimator, "c3_max", None)
    return None if value is None else float(value)
