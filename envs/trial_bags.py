"""Recording simulated field trials as ROS 2 bags, one folder per trial, in parallel over processes."""

from __future__ import annotations

import functools
import json
import math
import os
import shutil
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import mujoco

from stability_nav import __version__
from stability_nav.envs.paths import PathSpec
from stability_nav.envs.sim import SENSOR_RATES_HZ, RobotSim
from stability_nav.envs.trial import TrialConfig, TrialSummary, run_trial
from stability_nav.envs.world import CameraSpec
from stability_nav.errors import ConfigError, OutputExistsError, RecordingError, RenderError
from stability_nav.io.bag_writer import PARTIAL_PREFIX, BagSink, commit_bag, discard_partial, partial_path
from stability_nav.io.trial_meta import (
    CameraMeta,
    GeodeticOrigin,
    MarkerPlacement,
    Schedule,
    StartPose,
    TrialMeta,
    read_trial_meta,
)
from stability_nav.parallel import check_cluster, in_process, run_tasks
from stability_nav.terrain import TerrainSpec
from stability_nav.topics import DEFAULT_TOPICS


def trial_metadata(cfg: TrialConfig, summary: TrialSummary) -> TrialMeta:
    """The ``trial.json`` record of a finished trial (see :mod:`stability_nav.io.trial_meta`)."""
    m, cam, gps = cfg.marker, cfg.camera, cfg.gps_noise
    return TrialMeta(
        package_version=__version__,
        mujoco_version=mujoco.__version__,
        trial_id=cfg.trial_id,
        terrain=cfg.terrain.to_dict(),
        speed_mps=cfg.speed_mps,
        seed=cfg.seed,
        run=cfg.run,
        marker=MarkerPlacement(
            position_m=cfg.marker_position_m,
            normal=_board_normal(cfg),
            size_m=m.size_m,
            dictionary=m.dictionary,
            marker_id=m.marker_id,
        ),
        robot=cfg.robot.to_dict(),
        start_pose=StartPose(),
        geodetic_origin=GeodeticOrigin(gps.origin_lat_deg, gps.origin_lon_deg, gps.origin_alt_m),
        world_frame="ENU",
        camera=CameraMeta(
            width=cam.width,
            height=cam.height,
            K=tuple(map(tuple, cam.K().tolist())),
            rate_hz=cam.rate_hz,
            exposure_s=cam.exposure_s,
        ),
        rates_hz={**SENSOR_RATES_HZ, "camera": cam.rate_hz},
        topics=DEFAULT_TOPICS.to_dict(),
        noise={"imu": asdict(cfg.imu_noise), "gps": asdict(gps)},
        schedule=Schedule(
            idle_s=cfg.idle_s,
            drive_start_s=summary.drive_start_s,
            drive_end_s=summary.drive_end_s,
            stop_distance_m=cfg.stop_distance_m,
        ),
        summary=asdict(summary),
        extra={CAMERA_MOUNT_KEY: camera_mount(cfg), **cfg.path_record()},
    )


def _board_normal(cfg: TrialConfig) -> tuple[float, float, float]:
    """Unit normal of the board toward the robot: ``(-1, 0, 0)`` on straight trials, the placed board's on curved."""
    if not cfg.path.curved:
        return (-1.0, 0.0, 0.0)
    yaw = cfg.board().yaw_rad
    return (-math.cos(yaw), -math.sin(yaw), 0.0)


#: ``trial.json`` key of the camera's mounting on ``base_link`` (what the steering-compensated C3 needs).
CAMERA_MOUNT_KEY = "camera_mount"


def camera_mount(cfg: TrialConfig) -> dict:
    """The ``camera_mount`` record: parent frame, position (m) and ``R_body_optical`` (rows; optical frame
    x right, y down, z forward -> ``base_link``)."""
    return cfg.robot.camera_mount_record()


def record_trial(
    cfg: TrialConfig,
    out_dir: str | Path,
    *,
    on_step: Callable[[float], None] | None = None,
    after_step: Callable[[RobotSim], None] | None = None,
) -> tuple[Path, TrialSummary]:
    """Simulate ``cfg`` and write ``out_dir/<trial_id>/`` (mcap bag + ``trial.json``) atomically
    (``on_step``, ``after_step``: as :func:`~stability_nav.envs.trial.run_trial`'s)."""
    final = Path(out_dir) / cfg.trial_id
    tmp = partial_path(final)
    discard_partial(tmp)
    tmp.parent.mkdir(parents=True, exist_ok=True)
    try:
        sink = BagSink(tmp)
        try:
            summary = run_trial(cfg, sink, on_step=on_step, after_step=after_step)
        finally:
            sink.close()
        return commit_bag(tmp, final, trial_metadata(cfg, summary)), summary
    finally:
        discard_partial(tmp)


def existing_bags(out_dir: Path) -> list[Path]:
    """Bags already in ``out_dir`` (rosbag2 folders and ROS 1 ``.bag`` files)."""
    if not out_dir.is_dir():
        return []
    return sorted([p.parent for p in out_dir.glob("*/metadata.yaml")] + list(out_dir.glob("*.bag")))


def _clean_partials(out_dir: Path) -> None:
    for p in out_dir.glob(f"{PARTIAL_PREFIX}*"):
        shutil.rmtree(p, ignore_errors=True)


def check_output(out_dir: str | Path, overwrite: bool) -> list[Path]:
    """Bags already in ``out_dir``; raises :class:`OutputExistsError` if there are any and not ``overwrite``."""
    out = Path(out_dir)
    old = existing_bags(out)
    if old and not overwrite:
        raise OutputExistsError(
            f"Output folder {str(out)!r} already holds {len(old)} bag(s) (e.g. {old[0].name!r}); "
            "pass --overwrite to replace them or choose another --out."
        )
    return old


def recorded_summary(cfg: TrialConfig, out_dir: str | Path) -> TrialSummary | None:
    """The summary of ``out_dir/<trial_id>`` if that bag was recorded from ``cfg`` itself, else None.

    "Itself": its ``trial.json`` equals the one ``cfg`` would write (terrain, speed, seed, run, marker, robot,
    camera, noise, rates, topics, MuJoCo version; the package version may differ), so re-recording it would
    give the same bag. A missing, unreadable or different record gives None.
    """
    bag = Path(out_dir) / cfg.trial_id
    if not (bag / "metadata.yaml").is_file():
        return None
    try:
        raw = read_trial_meta(bag).to_dict()
        summary = TrialSummary(**raw["summary"])
    except (RecordingError, KeyError, TypeError):
        return None
    expected = json.loads(json.dumps(trial_metadata(cfg, summary).stamped().to_dict()))
    if CAMERA_MOUNT_KEY not in raw:  # trials recorded before the mounting was written: it follows from "robot"
        expected.pop(CAMERA_MOUNT_KEY, None)
    same = {k: v for k, v in raw.items() if k != "package_version"}
    return summary if same == {k: v for k, v in expected.items() if k != "package_version"} else None


def check_rendering() -> None:
    """Fail early with a :class:`RenderError` when no OpenGL backend works."""
    from stability_nav.envs.sensors import make_renderer

    model = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='1' type='sphere'/></worldbody></mujoco>")
    renderer, _ = make_renderer(model, 64, 48)
    renderer.close()


@dataclass(frozen=True)
class GridSpec:
    """A grid of trials: every terrain x speed x run.

    Attributes:
        terrains: Terrain classes.
        speeds_mps: Commanded speeds (m/s).
        runs: Runs per cell.
        seed: Grid seed (each trial uses ``(seed, run)``).
        first_run: Index of the first run (runs ``first_run .. runs - 1`` are the grid's): a grid grows by
            recording ``GridSpec(..., runs=28, first_run=14)`` beside the trials of ``runs=14``, the same trials
            as ``runs=28`` would record.
        camera: Camera spec for all trials.
        base: Template for all other trial settings (its terrain/speed/seed/run are replaced).
        paths: Driven paths; each cell is recorded once per path (empty: the base trial's path only), e.g.
            :data:`~stability_nav.envs.paths.CURVED_GRID`. A trial's id names its path, so the trials of one
            grid share a folder.
    """

    terrains: Sequence[TerrainSpec]
    speeds_mps: Sequence[float]
    runs: int = 1
    seed: int = 0
    camera: CameraSpec | None = None
    base: TrialConfig | None = None
    first_run: int = 0
    paths: Sequence[PathSpec] = ()

    def __post_init__(self) -> None:
        if not 0 <= self.first_run < self.runs:
            raise ConfigError(f"GridSpec.first_run = {self.first_run} must lie in [0, runs = {self.runs}).")

    def trials(self) -> list[TrialConfig]:
        base = self.base or TrialConfig(terrain=self.terrains[0])
        cam = self.camera or base.camera
        paths = list(self.paths) or [base.path]
        return [
            replace(base, terrain=t, speed_mps=float(v), seed=self.seed, run=r, camera=cam, path=p)
            for t in self.terrains
            for v in self.speeds_mps
            for p in paths
            for r in range(self.first_run, self.runs)
        ]


def _worker(cfg: TrialConfig, out_dir: str) -> tuple[str, TrialSummary]:
    path, summary = record_trial(cfg, out_dir)
    return str(path), summary


def simulate_grid(
    grid: GridSpec,
    out_dir: str | Path,
    *,
    overwrite: bool = False,
    resume: bool = False,
    jobs: int = 1,
    progress: Callable[[TrialSummary], None] | None = None,
    cluster: str | None = None,
) -> list[tuple[Path, TrialSummary]]:
    """Record every trial of ``grid`` under ``out_dir``, over ``jobs`` processes or on a Ray ``cluster``.

    ``resume`` keeps each bag in ``out_dir`` that :func:`recorded_summary` finds was recorded from the grid's very
    trial (same settings, same MuJoCo version) and records only the others (a grid stopped part-way, or grown by
    runs); other bags in ``out_dir`` are left alone. Returns every trial's ``(bag, summary)`` in grid order.

    ``cluster`` (``"auto"`` or a Ray address, see :func:`stability_nav.parallel.run_tasks`) runs each trial
    as a Ray task; the bags are the same, byte for byte, as a local run's (``out_dir`` must be on a file
    system the cluster's nodes share).

    Raises:
        OutputExistsError: ``out_dir`` already holds bags and ``overwrite`` is False.
        RenderError: no OpenGL backend (checked before any trial starts).
        ConfigError: ``cluster`` given and Ray not installed.
    """
    check_cluster(cluster)
    out = Path(out_dir)
    trials = grid.trials()
    kept = {}
    if resume:
        kept = {t.trial_id: (out / t.trial_id, s) for t in trials if (s := recorded_summary(t, out)) is not None}
    todo = [t for t in trials if t.trial_id not in kept]
    old = [] if resume else check_output(out, overwrite)
    if any(t.render for t in todo):
        check_rendering()
    out.mkdir(parents=True, exist_ok=True)
    for p in old if overwrite else []:
        shutil.rmtree(p) if p.is_dir() else p.unlink()
    try:
        done = _run_all(todo, out, jobs, progress, cluster) if todo else []
    finally:
        _clean_partials(out)
    new = dict(zip((t.trial_id for t in todo), done, strict=True))
    return [kept.get(t.trial_id) or new[t.trial_id] for t in trials]


def _run_all(trials, out: Path, jobs: int, progress, cluster: str | None) -> list[tuple[Path, TrialSummary]]:
    if cluster is not None or not in_process(jobs, len(trials)):
        os.environ.setdefault("MUJOCO_GL", "egl")  # the spawned workers import mujoco: headless by default
    results = run_tasks(
        functools.partial(_worker, out_dir=str(out)),
        trials,
        jobs=jobs,
        desc=None,
        label=lambda cfg: cfg.trial_id,
        catch=(),  # a failed trial stops the grid, as before
        capture_warnings=False,
        on_result=None if progress is None else lambda r: progress(r.value[1]),
        cluster=cluster,
    )
    return [(Path(r.value[0]), r.value[1]) for r in results]


__all__ = [
    "GridSpec",
    "RenderError",
    "check_rendering",
    "record_trial",
    "recorded_summary",
    "simulate_grid",
    "trial_metadata",
]
