"""``stability-nav plan`` and ``stability-nav costmap build``: thin typer adapters over the planner library.

Wire them into the application with ``register(app)``. Only typer and the planner package's
``DEFAULT_THRESHOLD`` (its ``__init__`` imports nothing) are imported at import time; the planner, OMPL, numpy and
matplotlib load inside the commands.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from stability_nav.app.cli.options import ranged
from stability_nav.io.outputs import final_path, writes_output
from stability_nav.planners import DEFAULT_THRESHOLD

#: What ``plan`` writes into its ``--out`` folder (earlier results: refused without ``--overwrite``).
PLAN_FILES = ("plan.json", "nav2_costmap.yaml", "nav2_costmap.pgm", "speed_mask.yaml", "speed_mask.pgm", "plan.png")


def terrain_side_files(out: Path, params: dict) -> list[Path]:
    """``<stem>_terrain.npz`` and ``.png`` beside the cost map, written with ``--random-map``."""
    if params.get("random_map") is None:
        return []
    stem = out.with_suffix("")
    return [Path(f"{stem}_terrain.npz"), Path(f"{stem}_terrain.png")]


@writes_output("dir", results=PLAN_FILES)
def plan(
    costmap: Annotated[Path, typer.Option(help="Cost map npz (see stability_nav.planners.costmap).")],
    start: Annotated[str, typer.Option(help="Start x,y[,yaw] in m, m, rad.")],
    goal: Annotated[str, typer.Option(help="Goal x,y[,yaw] in m, m, rad.")],
    out: Annotated[Path, typer.Option(help="Output folder (plan.json, Nav2 exports, plan.png).")],
    threshold: Annotated[float, typer.Option(help="Instability threshold in (0, 1] of the velocity limit.")] = (
        DEFAULT_THRESHOLD
    ),
    planner: Annotated[
        str,
        typer.Option(
            help="auto (bitstar on r2, informed_rrtstar on SE(2)), bitstar, informed_rrtstar, rrtstar, sorrtstar."
        ),
    ] = "auto",
    time_limit: Annotated[float, ranged("plan_time_s", "Planning time budget (s).")] = 2.0,
    extra_time: Annotated[
        float,
        ranged("plan_extra_time_s", "Search on up to this long (s) if the budget ends without an exact solution."),
    ] = 0.0,
    state_space: Annotated[str, typer.Option(help="r2, dubins or reeds_shepp.")] = "r2",
    turning_radius: Annotated[float, typer.Option(help="Turning radius of dubins/reeds_shepp (m).")] = 1.0,
    weight: Annotated[float, typer.Option(help="Weight of the instability integral against time.")] = 1.0,
    unknown: Annotated[str, typer.Option(help="Unknown cells: untraversable, optimistic, pessimistic or 0..1.")] = (
        "untraversable"
    ),
    overwrite: Annotated[bool, typer.Option(help="Replace existing outputs in --out.")] = False,
) -> None:
    """Plan a velocity-limited path that trades travel time against predicted instability."""
    from stability_nav.planners.plan import PlannerConfig
    from stability_nav.planners.run import plan_to_folder

    policy: str | float = unknown
    try:
        policy = float(unknown)
    except ValueError:
        pass
    cfg = PlannerConfig(
        planner=planner,
        time_limit_s=time_limit,
        extra_time_s=extra_time,
        state_space=state_space,
        turning_radius_m=turning_radius,
        weight=weight,
        unknown=policy,
    )
    res = plan_to_folder(costmap, start, goal, threshold, out, cfg, overwrite=overwrite)
    if res.solved:
        typer.echo(
            f"solved ({res.planner}): {res.length_m:.1f} m, {res.time_s:.1f} s, instability integral "
            f"{res.instability_integral:.3f} s, {len(res.waypoints)} waypoints -> {final_path(out)}"
        )
    else:
        typer.echo(f"not solved ({res.planner}): {res.status} -> {final_path(out)}")


@writes_output("file", side_files=terrain_side_files)
def costmap_build(
    out: Annotated[Path, typer.Option(help="Output cost map npz.")],
    terrain_map: Annotated[Path | None, typer.Option(help="Terrain map npz (stability_nav.maps).")] = None,
    labels: Annotated[Path | None, typer.Option(help="Path-label grid npz with instability_mean_<k> layers.")] = None,
    speeds: Annotated[
        str | None,
        typer.Option(help="Speeds of the label layers, or the levels --near2far fills, e.g. 0.5,1.0,1.5 (m/s)."),
    ] = None,
    table: Annotated[Path | None, typer.Option(help="Instability table JSON (default: the shipped one).")] = None,
    random_map: Annotated[int | None, ranged("seed", "Generate a terrain map with this seed instead.")] = None,
    size: Annotated[float, typer.Option(help="Side of a generated map (m).")] = 30.0,
    resolution: Annotated[float, typer.Option(help="Cell size of a generated map (m).")] = 0.1,
    near2far: Annotated[Path | None, typer.Option(help="Near-to-far model (.pt) predicting over --elevation.")] = None,
    elevation: Annotated[Path | None, typer.Option(help="Elevation grid npz the --near2far model reads.")] = None,
    path_labels: Annotated[
        Path | None,
        typer.Option(help="Path labels layered on top (a label-path folder or a cost map npz): observed cells win."),
    ] = None,
    overwrite: Annotated[bool, typer.Option(help="Replace an existing --out.")] = False,
) -> None:
    """Make a stability cost map from a terrain map and an instability table, from path labels, or from a
    near-to-far model over sensed elevation (with path labels layered on top)."""
    import numpy as np

    from stability_nav.errors import CostmapError
    from stability_nav.planners.run import build_costmap

    speed_list = None
    if speeds is not None:
        try:
            speed_list = [float(s) for s in speeds.split(",") if s.strip()]
        except ValueError as err:
            raise CostmapError(f"--speeds must be comma-separated numbers (m/s), got {speeds!r}.") from err
    cm = build_costmap(
        out,
        terrain_map=terrain_map,
        labels=labels,
        speeds=speed_list,
        table=table,
        random_map_seed=random_map,
        size_m=size,
        resolution_m=resolution,
        near2far=near2far,
        elevation=elevation,
        path_labels=path_labels,
        overwrite=overwrite,
    )
    h, w = cm.shape
    speeds_text = f"speeds {cm.speeds_mps.tolist()} m/s"
    known = f", {float(np.isfinite(cm.instability).mean()):.0%} known" if near2far is not None else ""
    observed = cm.provenance.get("observed_cells_per_level")
    layered = f", observed cells per level {observed}" if observed is not None else ""
    typer.echo(f"cost map {w} x {h} cells at {cm.resolution_m:g} m, {speeds_text}{known}{layered} -> {final_path(out)}")


def register(app: typer.Typer) -> None:
    """Add ``plan`` and the ``costmap`` group (``costmap build``) to the application."""
    from stability_nav.app.cli.registry import add_command, new_group

    add_command(app, "plan", plan)
    costmap_app = new_group("Stability cost maps.")
    add_command(costmap_app, "build", costmap_build)
    app.add_typer(costmap_app, name="costmap")
