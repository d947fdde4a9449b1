"""``stability-nav label``, ``dataset`` and ``dataset-stats``: thin commands over :mod:`stability_nav.estimator.labels`.

Inputs (``INPUT...`` of ``label`` and ``dataset``): recordings (ROS 2 bag folders, ``.mcap`` / ``.db3``, ROS 1
``.bag``, videos, BorealTC CSV runs) or folders holding them at any depth
(:func:`~stability_nav.estimator.labels.inputs.expand_inputs`): the ``--out`` folder of ``stability-nav
simulate``, or a folder of such folders.

``label INPUT... --out OUT`` writes per input a per-frame and a per-window CSV
(:mod:`~stability_nav.estimator.labels.tables`). ``dataset INPUT... --out dataset.npz`` builds one labelled
dataset (:func:`~stability_nav.estimator.labels.build.build_dataset`), prints the build report and writes the
``.npz`` atomically. ``dataset-stats dataset.npz`` prints the paper's Table I and writes the ground-truth figure
(``--figure``, default ``<dataset stem>_gt.png`` beside the dataset; replaced if present).

Topics (``--imu-topic``, ``--gps-topic``, ``--odom-topic``, ``--image-topic``, ``--camera-info-topic``): a
bag's default topic (``/imu/data``, ``/gps/fix``, ``/odom``, ...) that is absent falls back to the bag's only
topic of the stream's message type, with a ``note:`` naming it; several candidates are an ``ERROR:`` listing
them; a topic named on the command line is never replaced (see :mod:`stability_nav.topics`).

Bad input. Problems with the options or the output (unknown dictionary, ``--out`` exists without
``--overwrite``, clashing stems) stop the command before any work with one ``ERROR:`` line. A problem with
one recording (unreadable or corrupt bag/video, missing topic, NaN samples, unsorted stamps, marker never
seen, too short for one window, ...) is an ``ERROR:`` when it is the only input or with ``--strict``;
with several inputs it is printed as ``skipped <input>: <reason>`` and the others go on; if every input
fails, it is an ``ERROR:``. Outputs are written through temporary files renamed into place. Warnings of the
readers and the labeller are printed as ``note: ...`` lines; progress bars go to stderr when it is a terminal.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Annotated, Optional

import typer

from stability_nav.app.cli.options import RayCluster, ranged
from stability_nav.errors import ConfigError
from stability_nav.io.outputs import final_path, writes_output
from stability_nav.spec import COVERAGE_MIN, WINDOW_STRIDE
from stability_nav.topics import DEFAULT_TOPICS

# Shared option types (module level so typer resolves them from the string annotations).
Inputs = Annotated[
    list[Path],
    typer.Argument(help="Recordings (bag folder, .bag, .mcap, video, CSV run) or folders of them, at any depth."),
]
Dictionary = Annotated[
    Optional[str], typer.Option(help="ArUco dictionary; default: trial metadata, else DICT_6X6_250.")
]
MarkerId = Annotated[Optional[int], ranged("marker_id", "ArUco marker id; default: from the trial metadata.")]
MarkerSize = Annotated[
    Optional[float], ranged("marker_size", "Marker side (m) for PnP distances; default: trial metadata.")
]
#: How a topic option's help ends: the fallback of a default topic the bag lacks (stability_nav.topics).
_FALLBACK = "or, without it, the bag's only {} topic"
ImageTopic = Annotated[
    Optional[str],
    typer.Option(help=f"Image topic (default {DEFAULT_TOPICS.image}, {_FALLBACK.format('image')}); '' skips it."),
]
ImuTopic = Annotated[
    Optional[str],
    typer.Option(help=f"IMU topic (default {DEFAULT_TOPICS.imu}, {_FALLBACK.format('Imu')}); '' skips it."),
]
GpsTopic = Annotated[
    Optional[str],
    typer.Option(help=f"GPS topic (default {DEFAULT_TOPICS.gps}, {_FALLBACK.format('NavSatFix')}); '' skips it."),
]
OdomTopic = Annotated[
    Optional[str],
    typer.Option(help=f"Odometry topic (default {DEFAULT_TOPICS.odom}, {_FALLBACK.format('Odometry')}); '' skips it."),
]
CameraInfoTopic = Annotated[
    Optional[str],
    typer.Option(
        help=f"Camera info topic (default {DEFAULT_TOPICS.camera_info}, {_FALLBACK.format('CameraInfo')}); '' skips it."
    ),
]
ImuToBody = Annotated[
    Optional[str], typer.Option(help="IMU mounting: axis map 'x,-z,y', 'rpy:90,0,0' (deg) or 'auto'.")
]
C3Method = Annotated[
    str, typer.Option("--c3", help="C3 label: paper (Algorithm 1) or compensated (steering taken out).")
]
CameraMount = Annotated[
    Optional[str],
    typer.Option(help="Camera mounting for --c3 compensated: axis map 'z,-x,-y' (forward) or 'rpy:-90,0,-90'."),
]
CoverageMin = Annotated[
    float, ranged("coverage_min", "Least fraction of a window's camera frames with a circle count.")
]
Stride = Annotated[int, ranged("stride", "IMU samples between window starts (100 = 0.5 s).")]
Resample = Annotated[bool, typer.Option(help="Interpolate an IMU not at 200 Hz onto a 200 Hz grid.")]
Sort = Annotated[bool, typer.Option(help="Sort samples by stamp and drop duplicates instead of refusing.")]
Jobs = Annotated[int, ranged("jobs", "Parallel processes (one recording each).")]
PoseSource = Annotated[
    Optional[Path], typer.Option(help="Bag/CSV run with odometry, GPS, IMU, camera info for a video.")
]
Strict = Annotated[bool, typer.Option(help="Fail when any input fails, instead of skipping it.")]
Overwrite = Annotated[bool, typer.Option(help="Replace output files that exist.")]


def _options(topics: dict, imu_to_body, resample, sort, dictionary, marker_id, marker_size, c3, camera_mount):
    """``(ReadOptions, MarkerOptions)``, both checked before any work."""
    from stability_nav.estimator.labels.inputs import MarkerOptions, ReadOptions, make_topics

    read = ReadOptions(make_topics(**topics), imu_to_body, resample, sort)
    marker = MarkerOptions(dictionary, marker_id, marker_size, c3, camera_mount)
    marker.check()
    read.check()
    return read, marker


def label_kind(out: Path) -> str:
    """``label --out labels.csv`` writes a file (and its window table beside it), any other --out a folder."""
    return "file" if out.suffix.lower() == ".csv" else "dir"


def label_results(out: Path, params: dict) -> list[Path]:
    """The tables ``label`` writes for its inputs (what counts as earlier results); none for bad inputs.

    Bad inputs (missing, clashing stems) are the command's to report, after its option checks.
    """
    from stability_nav.errors import StabilityNavError
    from stability_nav.estimator.labels.inputs import expand_inputs
    from stability_nav.estimator.labels.tables import label_outputs

    try:
        return [p for pair in label_outputs(expand_inputs(params["inputs"]), out) for p in pair]
    except StabilityNavError:
        return []


def figure_default(params: dict) -> Path:
    """``dataset-stats``' figure when ``--figure`` is not given: ``<dataset stem>_gt.png`` beside the dataset."""
    path = Path(params["path"])
    return path.with_name(f"{path.stem}_gt.png")


@writes_output(label_kind, results=label_results)
def label(
    inputs: Inputs,
    out: Annotated[Path, typer.Option(help="labels.csv (one input) or a folder (<stem>.csv per input).")],
    dictionary: Dictionary = None,
    marker_id: MarkerId = None,
    marker_size: MarkerSize = None,
    c3: C3Method = "paper",
    camera_mount: CameraMount = None,
    pose_source: PoseSource = None,
    image_topic: ImageTopic = None,
    imu_topic: ImuTopic = None,
    gps_topic: GpsTopic = None,
    odom_topic: OdomTopic = None,
    camera_info_topic: CameraInfoTopic = None,
    imu_to_body: ImuToBody = None,
    coverage_min: CoverageMin = COVERAGE_MIN,
    stride: Stride = WINDOW_STRIDE,
    resample: Resample = False,
    sort: Sort = False,
    jobs: Jobs = 1,
    strict: Strict = False,
    overwrite: Overwrite = False,
    ray: RayCluster = None,
) -> None:
    """Per-frame C3 table (marker centre, circles crossed, distance scale) and per-window C3 of recordings."""
    from stability_nav.estimator.labels.inputs import expand_inputs
    from stability_nav.estimator.labels.tables import LabelTask, label_outputs, label_recordings
    from stability_nav.parallel import check_cluster

    check_cluster(ray)
    topics = dict(image=image_topic, imu=imu_topic, gps=gps_topic, odom=odom_topic, camera_info=camera_info_topic)
    read, marker = _options(topics, imu_to_body, resample, sort, dictionary, marker_id, marker_size, c3, camera_mount)
    sources = expand_inputs(inputs)
    pairs = label_outputs(sources, out)
    tasks = [
        LabelTask(src, f, w, read, marker, coverage_min, stride, pose_source)
        for src, (f, w) in zip(sources, pairs, strict=True)
    ]
    lines = label_recordings(tasks, jobs=jobs, strict=strict or len(tasks) == 1, log=print, cluster=ray)
    for line in lines:
        print(line)


@writes_output("file")
def dataset(
    inputs: Inputs,
    out: Annotated[Path, typer.Option(help="Dataset file (.npz), written atomically.")],
    balance: Annotated[bool, typer.Option(help="Equal windows per speed level within a terrain (paper).")] = True,
    velocity_source: Annotated[str, typer.Option(help="Body velocity from gps (paper), odom or wheel.")] = "gps",
    stride: Stride = WINDOW_STRIDE,
    coverage_min: CoverageMin = COVERAGE_MIN,
    seed: Annotated[int, ranged("seed", "Seed of the speed balancing.")] = 0,
    terrain: Annotated[Optional[str], typer.Option(help="Terrain of recordings without trial metadata.")] = None,
    speed: Annotated[Optional[float], ranged("speed", "Commanded speed (m/s) if metadata lacks it.")] = None,
    pose_source: PoseSource = None,
    dictionary: Dictionary = None,
    marker_id: MarkerId = None,
    marker_size: MarkerSize = None,
    c3: C3Method = "paper",
    camera_mount: CameraMount = None,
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
    ray: RayCluster = None,
) -> None:
    """Labelled dataset (8 x 200 windows, y = C3 / C3_max) from recordings, with a build report."""
    from stability_nav.estimator.labels.build import DatasetConfig, build_dataset, format_dataset_report
    from stability_nav.estimator.labels.dataset import save_dataset
    from stability_nav.estimator.labels.inputs import expand_inputs
    from stability_nav.estimator.labels.velocity import VELOCITY_SOURCES
    from stability_nav.estimator.labels.windows import WindowConfig
    from stability_nav.parallel import check_cluster

    check_cluster(ray)
    if velocity_source not in VELOCITY_SOURCES:
        raise ConfigError(
            f"--velocity-source {velocity_source!r} is not known; use one of {', '.join(VELOCITY_SOURCES)}."
        )
    topics = dict(image=image_topic, imu=imu_topic, gps=gps_topic, odom=odom_topic, camera_info=camera_info_topic)
    read, marker = _options(topics, imu_to_body, resample, sort, dictionary, marker_id, marker_size, c3, camera_mount)
    sources = expand_inputs(inputs)
    if out.suffix.lower() != ".npz" or out.is_dir():
        raise ConfigError(f"--out {str(out)!r} must name an .npz file (not a folder), e.g. --out dataset.npz.")
    cfg = DatasetConfig(
        window=WindowConfig(stride=stride),
        velocity_source=velocity_source,
        coverage_min=coverage_min,
        skip_empty=not strict and len(sources) > 1,
    )
    config = {
        "inputs": [str(s) for s in sources],
        "stride": stride,
        "balance": balance,
        "seed": seed,
        "resample": resample,
        "pose_source": None if pose_source is None else str(pose_source),
        **read.topics.to_dict(),
        **dataclasses.asdict(marker),
    }
    data, report = build_dataset(
        sources,
        cfg=cfg,
        terrains=[terrain] * len(sources),
        speeds=[speed] * len(sources),
        balance=balance,
        seed=seed,
        read=read,
        marker=marker,
        pose_source=pose_source,
        jobs=jobs,
        config=config,
        log=print,
        cluster=ray,
    )
    try:
        save_dataset(data, out)
    except OSError as err:
        raise ConfigError(
            f"Cannot write {str(final_path(out))!r} ({type(err).__name__}: {err}); choose another --out."
        ) from err
    print(format_dataset_report(data, report, final_path(out)))


@writes_output("file", option="figure", default=figure_default)
def dataset_stats(
    path: Annotated[Path, typer.Argument(help="Dataset file (.npz) written by `stability-nav dataset`.")],
    figure: Annotated[
        Optional[Path], typer.Option(help="Ground-truth figure (.png); default <dataset stem>_gt.png beside it.")
    ] = None,
    markdown: Annotated[bool, typer.Option(help="Print Table I as Markdown instead of plain text.")] = False,
    test_terrain: Annotated[
        Optional[list[str]], typer.Option(help="Terrain held out for testing (Table I sections); repeatable.")
    ] = None,
    overwrite: Annotated[bool, typer.Option(help="Replace an existing figure.")] = False,
) -> None:
    """Table I of the paper (ground-truth statistics per terrain and speed) and the ground-truth figure."""
    from stability_nav.estimator.labels.dataset import load_dataset
    from stability_nav.estimator.labels.stats import format_table1, plot_ground_truth, table1

    fig = figure if figure is not None else figure_default({"path": path})
    data = load_dataset(path)
    unknown = sorted(set(test_terrain or ()) - set(data.terrains))
    if unknown:
        raise ConfigError(
            f"--test-terrain {unknown[0]!r} is not in the dataset; terrains present: {', '.join(data.terrains)}."
        )
    rows = table1(data)
    plot_ground_truth(data, fig)
    print(format_table1(rows, "markdown" if markdown else "text", test_terrains=test_terrain or ()), end="")
    print(
        f"{len(data)} windows, {len(data.terrains)} terrain(s), C3_max {data.c3_max:.6g}; figure -> {final_path(fig)}"
    )
