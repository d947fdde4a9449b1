"""What the ``plan`` and ``costmap build`` commands do, as library functions (outputs staged: all or nothing).

``plan_to_folder`` writes into ``out_dir``:

==========================  ==================================================================================
file                        content
==========================  ==================================================================================
``plan.json``               ``solved``, ``waypoints`` ([x, y, yaw, speed_limit] rows; m, m, rad, m/s),
                            ``velocity_mps``, ``time_s``, ``length_m``, ``instability_integral``, ``planner``,
                            and the request, status, cost, planning time and callback counts
``nav2_costmap.pgm/.yaml``  Nav2 cost values (:func:`~stability_nav.planners.nav2.write_nav2_costmap`)
``speed_mask.pgm/.yaml``    Nav2 speed-filter mask, percent of the robot's maximum speed
``plan.png``                the cost map with the path coloured by speed
==========================  ==================================================================================
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from stability_nav.errors import CostmapError
from stability_nav.io.atomic import atomic_path
from stability_nav.io.outputs import staged_output
from stability_nav.planners.costmap import StabilityCostmap, layered

PLAN_OUTPUTS = (
    "plan.json",
    "nav2_costmap.yaml",
    "nav2_costmap.pgm",
    "speed_mask.yaml",
    "speed_mask.pgm",
    "plan.png",
)


def terrain_files(out_path: str | os.PathLike) -> list[Path]:
    """``<stem>_terrain.npz`` and ``<stem>_terrain.png``: the generated map saved beside a cost map."""
    stem = Path(out_path).with_suffix("")
    return [Path(f"{stem}_terrain.npz"), Path(f"{stem}_terrain.png")]


def _json_rows(payload: dict) -> str:
    """JSON with one top-level key per line (waypoint rows stay compact)."""
    body = ",\n".join(f" {json.dumps(k)}: {json.dumps(v)}" for k, v in payload.items())
    return "{\n" + body + "\n}\n"


def plan_to_folder(costmap_path, start, goal, threshold: float, out_dir, config=None, overwrite: bool = False):
    """Load a cost map, plan, and write plan.json, the Nav2 exports and the figure; returns the PlanResult."""
    from stability_nav.planners.plan import PlannerConfig, plan

    results = [Path(out_dir) / n for n in PLAN_OUTPUTS]
    with staged_output(out_dir, kind="dir", overwrite=overwrite, results=results) as out:
        return _plan_into(out, costmap_path, start, goal, threshold, config or PlannerConfig(), plan)


def _plan_into(out: Path, costmap_path, start, goal, threshold: float, cfg, plan):
    from stability_nav.planners.nav2 import plan_figure, write_nav2_costmap, write_speed_mask

    costmap = StabilityCostmap.load(costmap_path)
    result = plan(costmap, start, goal, threshold, cfg)
    payload = result.to_json_dict()
    payload["costmap"] = str(costmap_path)
    with atomic_path(out / "plan.json") as tmp:
        tmp.write_text(_json_rows(payload))
    write_nav2_costmap(out / "nav2_costmap.yaml", costmap, threshold, cfg.unknown)
    write_speed_mask(out / "speed_mask.yaml", costmap, threshold, cfg.robot.max_linear_speed_mps, cfg.unknown)
    title = f"{result.planner}: {'%.1f s' % result.time_s if result.solved else 'not solved'}, threshold {threshold:g}"
    plan_figure(
        out / "plan.png",
        costmap,
        threshold,
        result.waypoints if result.solved else None,
        result.velocity_mps if result.solved else None,
        cfg.unknown,
        title=title,
    )
    return result


def build_costmap(
    out_path,
    *,
    terrain_map=None,
    labels=None,
    speeds=None,
    table=None,
    random_map_seed: int | None = None,
    size_m: float = 30.0,
    resolution_m: float = 0.1,
    near2far=None,
    elevation=None,
    path_labels=None,
    overwrite: bool = False,
) -> StabilityCostmap:
    """Build and save a cost map from a terrain map file (or a generated one) and a table, from a label grid, or
    from a near-to-far model over a sensed elevation map; optionally with path labels layered on top.

    Exactly one of ``terrain_map``, ``labels``, ``random_map_seed`` and ``near2far`` is given. A generated map is
    saved beside the cost map as ``<stem>_terrain.npz`` and ``<stem>_terrain.png``. ``near2far`` (a near-to-far
    checkpoint) needs ``elevation`` (a grid npz with an ``elevation`` layer at the model's cell size) and fills
    every level of ``speeds`` (default: the model's training levels), NaN where the elevation is unknown.
    ``path_labels`` (a cost map npz, or a ``label-path`` output folder holding ``costmap.npz``) is layered over the
    result with :func:`~stability_nav.planners.costmap.layered`: observed cells override it. The cost map and its
    side files are one output (:func:`~stability_nav.io.outputs.staged_output`): checked, and written all or none.
    """
    sources = [s for s in (terrain_map, labels, random_map_seed, near2far) if s is not None]
    if len(sources) != 1:
        raise CostmapError("Give exactly one of --terrain-map, --labels, --random-map or --near2far.")
    if (near2far is None) != (elevation is None):
        raise CostmapError("--near2far and --elevation go together: the model and the elevation map it reads.")
    side = terrain_files(out_path) if random_map_seed is not None else []
    with staged_output(out_path, kind="file", overwrite=overwrite, results=[Path(out_path), *side]) as out:
        observed = _path_label_costmap(path_labels) if path_labels is not None else None
        if near2far is not None:
            cm = near2far_costmap(near2far, elevation, speeds)
        else:
            cm = _costmap(out, terrain_map, labels, speeds, table, random_map_seed, size_m, resolution_m)
        if observed is not None:
            cm = layered(cm, observed)
        cm.save(out)
    return cm


def near2far_costmap(model_path, elevation_path, speeds=None) -> StabilityCostmap:
    """The near-to-far model's prediction over an elevation map, as a cost map of its speed levels (files)."""
    from stability_nav.estimator.runtime import load_near2far
    from stability_nav.grid import Grid

    model, grid = load_near2far(model_path), Grid.load(elevation_path)
    return predicted_costmap(model, grid, speeds, {"model": str(model_path), "elevation": str(elevation_path)})


def predicted_costmap(model, elevation, speeds=None, provenance: dict | None = None) -> StabilityCostmap:
    """A near-to-far model's prediction over an elevation map as a cost map.

    Args:
        model: A :class:`~stability_nav.estimator.near2far.model.Near2FarModel`.
        elevation: A :class:`~stability_nav.grid.Grid` with an ``elevation`` layer (m, NaN unknown) at the model's
            cell size.
        speeds: Speed levels (m/s); None: the model's training levels.
        provenance: Kept in the cost map's provenance (e.g. the files it came from).

    Returns:
        The cost map in the elevation's frame, NaN where a cell's patch is under the model's sensed share.
    """
    pred = model.predict_grid(elevation, speeds)
    levels = speeds if speeds is not None else model.spec.speed_levels_mps
    cm = StabilityCostmap.from_grid(pred, levels, prefix="instability")
    cm.provenance.update(
        {
            "source": "near2far",
            **(provenance or {}),
            "training_data": {k: model.training_data.get(k) for k in ("samples", "drives", "map_seeds", "classes")},
            "known_share": float(np.isfinite(cm.instability[0]).mean()),
        }
    )
    return cm


def _path_label_costmap(path) -> StabilityCostmap:
    """A cost map npz, or the ``costmap.npz`` of a ``label-path`` output folder."""
    path = Path(path)
    if path.is_dir():
        if not (path / "costmap.npz").is_file():
            raise CostmapError(
                f"--path-labels {str(path)!r} is a folder without costmap.npz; pass a `stability-nav label-path` "
                "output folder or a cost map npz."
            )
        path = path / "costmap.npz"
    return StabilityCostmap.load(path)


def _costmap(out: Path, terrain_map, labels, speeds, table, random_map_seed, size_m, resolution_m):
    from stability_nav.grid import Grid
    from stability_nav.maps import TerrainMap, generate_terrain_map
    from stability_nav.planners.table import InstabilityTable, provisional_table

    if labels is not None:
        if speeds is None:
            raise CostmapError("--labels needs --speeds (the speed level of each instability_mean_<k> layer).")
        cm = StabilityCostmap.from_grid(Grid.load(labels), speeds)
    else:
        if random_map_seed is not None:
            tmap = generate_terrain_map(random_map_seed, size_m=size_m, resolution_m=resolution_m)
            npz, png = terrain_files(out)
            tmap.save(npz)
            tmap.save_png(png)
        else:
            tmap = TerrainMap.load(terrain_map)
        tab = InstabilityTable.load(table) if table is not None else provisional_table()
        cm = StabilityCostmap.from_terrain_map(tmap, tab)
        cm.provenance["start"], cm.provenance["goal"] = list(tmap.start), list(tmap.goal)
    return cm
