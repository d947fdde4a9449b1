"""``stability-nav label-path``: a thin command over :func:`stability_nav.estimator.path_labels.pipeline.label_paths`.

``label-path INPUT... --model default|PATH --out DIR`` reads each recording (the reader options of
``dataset``: topics, ``--imu-to-body``, ``--resample``; a default topic the bag lacks falls back to its only
topic of that type, with a ``note:``, e.g. ``/fix`` for ``/gps/fix``), slides the estimator along the drive (every
``--stride`` IMU samples, scored in batches), and writes into ``DIR`` (all files appear together, or none):
``labels.parquet`` and ``labels.csv`` (one row per window: ``t, lat, lon, x, y, heading, speed, instability``,
``c3`` where a camera saw the marker; a window's pose is taken at its centre time), ``grid.npz`` (layers
``count``, ``instability_mean``, ``instability_max``, ``speed_mean`` at ``--resolution`` under a
``--footprint``), ``costmap.npz`` (the grid as a ``StabilityCostmap``), ``nav2_costmap.yaml`` / ``.pgm``,
``path.png`` and ``meta.json``. See :mod:`stability_nav.estimator.path_labels`.

Bad input is one ``ERROR:`` line and nothing written: ``DIR`` holding results without ``--overwrite``, a model
whose window spec is not 8 x 200 at 200 Hz, an IMU at another rate without ``--resample``, a recording with no
pose source (GPS or odometry; the error names the topic option that reads one the bag has, else
``--pose-source dead_reckoning`` for wheel-only runs), a drive in which the
robot never moved. With several inputs a failing recording is skipped (``skipped <input>: <reason>``) unless
``--strict``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from stability_nav.app.cli.labels import (
    CameraInfoTopic,
    CameraMount,
    CoverageMin,
    Dictionary,
    GpsTopic,
    ImageTopic,
    ImuToBody,
    ImuTopic,
    Inputs,
    MarkerId,
    MarkerSize,
    OdomTopic,
    Overwrite,
    Resample,
    Sort,
    Strict,
    Stride,
)
from stability_nav.errors import ConfigError
from stability_nav.io.outputs import writes_output
from stability_nav.spec import COVERAGE_MIN, WINDOW_STRIDE

Model = Annotated[str, typer.Option(help="'default' (shipped weights) or a stability checkpoint (.pt).")]


def parse_floats(text: str, option: str, n: int | None = None) -> tuple[float, ...]:
    """``"0.9,0.7"`` -> ``(0.9, 0.7)``; ConfigError naming the option when malformed or of the wrong length."""
    try:
        values = tuple(float(part) for part in text.split(","))
    except ValueError as err:
        raise ConfigError(f"{option} {text!r} must be comma-separated numbers, e.g. 0.9,0.7.") from err
    if n is not None and len(values) != n:
        raise ConfigError(f"{option} {text!r} needs {n} comma-separated numbers, got {len(values)}.")
    return values


def load_model(model: str):
    """The estimator for ``--model``: the shipped weights for ``default``, else a checkpoint file (one thread)."""
    from stability_nav.estimator.runtime import resolve_estimator

    return resolve_estimator(model, num_threads=1)


def write_costmap(folder: Path, grid, meta: dict) -> None:
    """``costmap.npz``: the grid as a :class:`~stability_nav.planners.costmap.StabilityCostmap` (its speed levels)."""
    from stability_nav.planners.costmap import StabilityCostmap

    levels = meta["grid"]["speed_levels_mps"]
    costmap = StabilityCostmap.from_grid(grid, levels)
    costmap.provenance.update({"source": "path_labels", "inputs": meta["inputs"], "model": meta["model"]})
    costmap.save(folder / "costmap.npz")


def _check_parquet() -> None:
    import importlib.util

    if importlib.util.find_spec("pyarrow") is None:
        raise ConfigError("labels.parquet needs pyarrow: pip install pyarrow (it is a stability-nav dependency).")


def check_out_dir(out: Path, overwrite: bool) -> None:
    """label-path's own rule on top of the output policy: a folder of other files is never taken over."""
    from stability_nav.estimator.path_labels.label_files import check_out_dir

    check_out_dir(out, overwrite)


@writes_output("dir", check=check_out_dir, replace_all=True)
def label_path(
    inputs: Inputs,
    out: Annotated[Path, typer.Option(help="Output folder (created; replaced only with --overwrite).")],
    model: Model = "default",
    stride: Stride = WINDOW_STRIDE,
    velocity_source: Annotated[str, typer.Option(help="Body velocity from gps (paper), odom or wheel.")] = "gps",
    pose_source: Annotated[
        str, typer.Option(help="Poses from auto (GPS, else odometry), gps, odom or dead_reckoning.")
    ] = "auto",
    resolution: Annotated[float, typer.Option(help="Grid cell size (m).")] = 0.25,
    footprint: Annotated[
        Optional[str], typer.Option(help="Robot length,width (m) marked along each window; default Scout 2.0.")
    ] = None,
    speed_levels: Annotated[
        Optional[str], typer.Option(help="Comma-separated speed levels (m/s) for per-level layers; default one.")
    ] = None,
    c3: Annotated[
        str, typer.Option("--c3", help="c3 column where the camera saw the marker: paper, compensated or none.")
    ] = "paper",
    no_c3: Annotated[bool, typer.Option("--no-c3", help="No c3 column (same as --c3 none).")] = False,
    camera_mount: CameraMount = None,
    dictionary: Dictionary = None,
    marker_id: MarkerId = None,
    marker_size: MarkerSize = None,
    coverage_min: CoverageMin = COVERAGE_MIN,
    image_topic: ImageTopic = None,
    imu_topic: ImuTopic = None,
    gps_topic: GpsTopic = None,
    odom_topic: OdomTopic = None,
    camera_info_topic: CameraInfoTopic = None,
    imu_to_body: ImuToBody = None,
    resample: Resample = False,
    sort: Sort = False,
    strict: Strict = False,
    overwrite: Overwrite = False,
) -> None:
    """Per-window labels, grid layers and a cost map of the paths driven, from the stability estimator."""
    from stability_nav.estimator.labels.inputs import MarkerOptions, ReadOptions, expand_inputs, make_topics
    from stability_nav.estimator.path_labels.pipeline import label_paths
    from stability_nav.estimator.path_labels.rasterise import DEFAULT_FOOTPRINT_M, GridConfig
    from stability_nav.estimator.path_labels.table import PathLabelConfig

    cfg = PathLabelConfig(stride=stride, velocity_source=velocity_source, pose_source=pose_source)
    grid_cfg = GridConfig(
        resolution_m=resolution,
        footprint_m=parse_floats(footprint, "--footprint", 2) if footprint else DEFAULT_FOOTPRINT_M,
        speed_levels_mps=parse_floats(speed_levels, "--speed-levels") if speed_levels else None,
    )
    topics = make_topics(
        image=image_topic, imu=imu_topic, gps=gps_topic, odom=odom_topic, camera_info=camera_info_topic
    )
    read = ReadOptions(topics, imu_to_body, resample, sort)
    read.check()
    if c3 not in ("paper", "compensated", "none"):
        raise ConfigError(f"--c3 {c3!r} is not known; use one of paper, compensated, none.")
    with_c3 = not no_c3 and c3 != "none"
    marker = MarkerOptions(dictionary, marker_id, marker_size, c3 if with_c3 else "paper", camera_mount)
    if with_c3:
        marker.check()
    _check_parquet()
    sources = expand_inputs(inputs)
    estimator = load_model(model)
    report = label_paths(
        sources,
        out,
        estimator,
        read=read,
        cfg=cfg,
        grid_cfg=grid_cfg,
        c3_fn=marker.labeller(coverage_min) if with_c3 else None,
        overwrite=overwrite,
        strict=strict,
        model_name=model,
        extra=write_costmap,
        log=print,
    )
    for lab in report.labels:
        s = lab.summary()
        c3_text = f", c3 on {s['with_c3']}" if s["with_c3"] else ""
        print(
            f"{Path(lab.source).name}: {s['windows']} windows over {s['duration_s']:.1f} s, pose {s['pose_source']}, "
            f"instability mean {s['instability_mean']:.3f} max {s['instability_max']:.3f}{c3_text}"
        )
    print(
        f"{report.windows} windows in {report.label_s:.1f} s ({report.windows_per_s:.0f} windows/s, "
        f"{report.real_time_factor:.0f}x real time); {len(report.files)} files -> {report.out}"
    )
