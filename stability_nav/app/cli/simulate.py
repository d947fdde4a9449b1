"""``stability-nav simulate``: record simulated field trials as ROS 2 bags (``envs.record.simulate_grid``)."""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Annotated

import typer

from stability_nav.app.cli.options import RayCluster, ranged
from stability_nav.errors import ConfigError
from stability_nav.io.outputs import writes_output
from stability_nav.robot import LABEL_CAMERA_EXPOSURE_S

RESOLUTIONS: dict[str, tuple[int, int]] = {"640x480": (640, 480), "424x240": (424, 240)}


def parse_terrains(values: list[str]) -> list:
    """``all`` (every class), class names or spec-file paths (each may be comma-separated) -> terrain specs."""
    from stability_nav.terrain import TERRAIN_CLASSES, load_terrain

    names = [v for item in values for v in item.split(",") if v]
    return [t for n in names for t in (TERRAIN_CLASSES.values() if n == "all" else [load_terrain(n)])]


def parse_speeds(values: list[str]) -> list[float]:
    """``all`` (the paper's 0.5/1.0/1.5) or numbers in m/s, checked against the robot's limit."""
    from stability_nav.envs.trial import PAPER_SPEEDS_MPS
    from stability_nav.robot import SCOUT2

    items = [v for item in values for v in item.split(",") if v]
    if items == ["all"]:
        return list(PAPER_SPEEDS_MPS)
    try:
        speeds = [float(v) for v in items]
    except ValueError as err:
        raise ConfigError(f"Speed must be a number in m/s or 'all', got {items!r}.") from err
    vmax = SCOUT2.max_linear_speed_mps
    bad = [v for v in speeds if not 0 < v <= vmax]
    if bad:
        raise ConfigError(f"Speed {bad[0]!r} m/s is beyond the robot's limit (0, {vmax}] m/s; choose up to {vmax}.")
    return speeds


def parse_resolution(value: str) -> tuple[int, int]:
    if value not in RESOLUTIONS:
        raise ConfigError(f"Resolution {value!r} is not supported; choose one of {', '.join(RESOLUTIONS)}.")
    return RESOLUTIONS[value]


def parse_path(kind: str, yaw_rate: float, duration: float | None, period: float) -> list:
    """``--path`` (a kind, ``curved`` for :data:`~stability_nav.envs.paths.CURVED_GRID`, or a ``.json`` file of
    :class:`~stability_nav.envs.paths.PathSpec` fields) and its options -> the path specs, checked before any work."""
    from stability_nav.envs.paths import CURVED_GRID

    if kind == "curved":
        return list(CURVED_GRID)
    return [_one_path(kind, yaw_rate, duration, period)]


def _one_path(kind: str, yaw_rate: float, duration: float | None, period: float):
    import json

    from stability_nav.envs.paths import PathSpec

    if kind.lower().endswith(".json"):
        try:
            fields = json.loads(Path(kind).read_text())
            if "speed_factors" in fields:
                fields["speed_factors"] = tuple(fields["speed_factors"])
            return PathSpec(**fields)
        except (OSError, json.JSONDecodeError, TypeError) as err:
            raise ConfigError(f"--path {kind!r} is not a readable JSON file of path fields ({err}).") from err
    return PathSpec(kind=kind, yaw_rate_radps=yaw_rate, duration_s=duration, period_s=period)


def earlier_bags(out: Path, params: dict) -> list[Path]:
    """Bags already in ``out`` (earlier results, unless ``--resume`` keeps the matching ones)."""
    from stability_nav.envs.trial_bags import existing_bags

    return [] if params.get("resume") else existing_bags(out)


# Bags are committed one by one (each atomically) and kept for --resume, so the folder is not staged.
@writes_output("dir", results=earlier_bags, stage=False)
def simulate(
    out: Annotated[Path, typer.Option(help="Output folder; one sub-folder (bag + trial.json) per trial.")],
    terrain: Annotated[list[str], typer.Option(help="Terrain class, 'all', or a .yaml/.toml spec file.")] = ["dirt"],  # noqa: B006
    speed: Annotated[list[str], typer.Option(help="Commanded speed in m/s, or 'all' (0.5, 1.0, 1.5).")] = ["1.0"],  # noqa: B006
    runs: Annotated[int, ranged("runs", "Trials per terrain x speed cell.")] = 1,
    seed: Annotated[int, ranged("seed", "Grid seed; the same seed gives the same recordings.")] = 0,
    jobs: Annotated[int, ranged("jobs", "Parallel processes.")] = 1,
    resolution: Annotated[str, typer.Option(help="Camera resolution: 640x480 or 424x240.")] = "640x480",
    exposure_ms: Annotated[
        float,
        ranged(
            "exposure_ms",
            "Camera exposure (ms, at most one 60 Hz frame): each frame blurred by the camera's rotation while the "
            "shutter is open; 0 = sharp frames.",
        ),
    ] = LABEL_CAMERA_EXPOSURE_S * 1000.0,
    marker_distance: Annotated[float, ranged("marker_distance", "Start distance to the marker board (m).")] = 12.0,
    path: Annotated[
        str,
        typer.Option(
            help="Driven path: straight (paper), arc, s_curve, slalom, speed_steps, curved (every path of the "
            "default grid's curved part), or a .json path spec."
        ),
    ] = "straight",
    yaw_rate: Annotated[float, typer.Option(help="Yaw rate of arc / peak of s_curve and slalom (rad/s).")] = 0.25,
    duration: Annotated[
        float | None, typer.Option(help="Driving time of a curved path (s); default: the path kind's.")
    ] = None,
    period: Annotated[float, typer.Option(help="Slalom period (s).")] = 8.0,
    dictionary: Annotated[str | None, typer.Option(help="ArUco dictionary name; default: the marker default.")] = None,
    marker_id: Annotated[int | None, ranged("marker_id", "ArUco marker id; default: the marker default.")] = None,
    overwrite: Annotated[bool, typer.Option(help="Replace bags already in --out.")] = False,
    resume: Annotated[
        bool, typer.Option(help="Keep the bags in --out recorded from these very trials; record only the rest.")
    ] = False,
    ray: RayCluster = None,
) -> None:
    """Simulate field trials (Scout 2.0 on MuJoCo terrain) and write each as a ROS 2 mcap bag."""
    from stability_nav.app.progress import format_summary
    from stability_nav.parallel import check_cluster

    check_cluster(ray)
    if overwrite and resume:
        raise ConfigError("--overwrite and --resume exclude each other: replace every bag, or keep the matching ones.")

    width, height = parse_resolution(resolution)
    terrains, speeds = parse_terrains(terrain), parse_speeds(speed)
    driven = parse_path(path, yaw_rate, duration, period)
    rec = _Recording(width, height, exposure_ms / 1000.0, marker_distance, dictionary, marker_id, tuple(driven))
    results = _simulate(out, terrains, speeds, runs, seed, jobs, rec, overwrite, ray, resume)
    print(format_summary(results))


@dataclass(frozen=True)
class _Recording:
    """What each trial records: the camera (px, px, exposure in s), the marker (distance m, dictionary, id) and
    the driven paths (``PathSpec``s, one trial each per cell and run)."""

    width: int
    height: int
    exposure_s: float
    marker_distance_m: float
    dictionary: str | None
    marker_id: int | None
    paths: tuple = ()


def _simulate(out, terrains, speeds, runs, seed, jobs, rec: _Recording, overwrite, ray, resume=False):
    """``simulate``'s library calls inside the locked output folder."""
    from stability_nav.app.cli.gl import prepare_gl
    from stability_nav.app.progress import run_grid

    prepare_gl()
    from stability_nav.envs.trial import TrialConfig
    from stability_nav.envs.trial_bags import GridSpec, check_rendering
    from stability_nav.envs.world import CameraSpec
    from stability_nav.marker import DEFAULT_DICTIONARY, DEFAULT_MARKER_ID, MarkerSpec

    marker = MarkerSpec(
        dictionary=rec.dictionary or DEFAULT_DICTIONARY,
        marker_id=DEFAULT_MARKER_ID if rec.marker_id is None else rec.marker_id,
        distance_m=rec.marker_distance_m,
    )
    marker.board_image()  # validates dictionary and id before any work
    camera = CameraSpec(width=rec.width, height=rec.height, exposure_s=rec.exposure_s)
    base = TrialConfig(terrain=terrains[0], marker=marker, camera=camera, path=rec.paths[0])
    grid = GridSpec(terrains=terrains, speeds_mps=speeds, runs=runs, seed=seed, base=base, paths=rec.paths)
    for p in rec.paths:  # the board must fit each speed's path (else one ConfigError before any trial)
        for v in speeds if p.curved else ():
            replace(base, path=p, speed_mps=v).board()
    check_rendering()
    return run_grid(grid, out, overwrite=overwrite, jobs=jobs, cluster=ray, resume=resume)
