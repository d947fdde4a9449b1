"""Exports for ROS 2 Nav2 and a figure of a plan.

* :func:`costmap_values` / :func:`write_nav2_costmap`: the instability at the velocity limit as Nav2 cost values
  (``nav2_costmap_2d``): ``round(1 + 251 r)`` (half up; 1..252) on traversable cells, 254 (lethal) on
  untraversable ones, 255 (no information) on unknown cells, as a map_server PGM + YAML (``mode: raw``: the pixel
  is the value).
  Note that map_server's raw mode maps 0..100 to occupancy and anything above to unknown, so these are cost values
  for a costmap layer or tool that reads them as such, not an occupancy map.
* :func:`speed_mask_values` / :func:`write_speed_mask`: a Nav2 speed-filter mask, ``mode: raw``, value = speed
  limit in percent of ``max_speed_mps`` (1..100); untraversable cells get 1 (the smallest non-zero limit: keep
  them out with the costmap's 254 or a keepout filter), unknown cells 0 (no limit). Use it with a
  ``CostmapFilterInfo`` of ``type: 1`` (percent), ``base: 0.0``, ``multiplier: 1.0``.
* :func:`plan_figure`: the cost map (instability at the limit, untraversable dark) with the path coloured by speed.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from stability_nav.errors import PlanningError
from stability_nav.grid import nav2_cost_values, write_map_server
from stability_nav.io.atomic import atomic_path
from stability_nav.planners.costmap import StabilityCostmap, UnknownPolicy


def costmap_values(costmap: StabilityCostmap, threshold: float, unknown: UnknownPolicy = "untraversable") -> np.ndarray:
    """(H, W) uint8 Nav2 cost values (row = y index): 1..252 graded, 254 untraversable, 255 unknown.

    Unknown cells are 255 whatever the policy (Nav2 decides what to do with no information); known cells whose
    lowest speed level exceeds the threshold are 254; the others grade the instability at their speed limit.
    """
    v, r = costmap.limit_fields(threshold, unknown)
    unknown_cells = np.isnan(costmap.instability).all(axis=0)
    return nav2_cost_values(np.where(unknown_cells, np.nan, r), lethal=(v <= 0) & ~unknown_cells)


def speed_mask_values(
    costmap: StabilityCostmap, threshold: float, max_speed_mps: float, unknown: UnknownPolicy = "untraversable"
) -> np.ndarray:
    """(H, W) uint8 Nav2 speed-filter mask in percent of ``max_speed_mps`` (1..100; 0 = no limit where unknown)."""
    if not max_speed_mps > 0:
        raise PlanningError(f"max_speed_mps must be > 0, got {max_speed_mps!r}.")
    v = costmap.speed_limit(threshold, unknown)
    pct = np.clip(np.floor(0.5 + 100.0 * v / max_speed_mps), 1, 100).astype(np.uint8)
    pct[np.isnan(costmap.instability).all(axis=0) & (v == 0)] = 0
    return pct


def write_nav2_costmap(
    path_yaml: str | os.PathLike, costmap: StabilityCostmap, threshold: float, unknown: UnknownPolicy = "untraversable"
) -> tuple[Path, Path]:
    """Write the Nav2 cost values as ``<stem>.pgm`` + ``<stem>.yaml``; returns both paths."""
    values = costmap_values(costmap, threshold, unknown)
    return write_map_server(path_yaml, values, costmap.resolution_m, costmap.origin_m, mode="raw")


def write_speed_mask(
    path_yaml: str | os.PathLike,
    costmap: StabilityCostmap,
    threshold: float,
    max_speed_mps: float,
    unknown: UnknownPolicy = "untraversable",
) -> tuple[Path, Path]:
    """Write the speed-filter mask as ``<stem>.pgm`` + ``<stem>.yaml``; returns both paths."""
    values = speed_mask_values(costmap, threshold, max_speed_mps, unknown)
    return write_map_server(path_yaml, values, costmap.resolution_m, costmap.origin_m, mode="raw")


def plan_figure(
    path_png: str | os.PathLike,
    costmap: StabilityCostmap,
    threshold: float,
    waypoints: np.ndarray | None = None,
    velocity_mps: np.ndarray | None = None,
    unknown: UnknownPolicy = "untraversable",
    title: str = "",
    dpi: int = 120,
) -> Path:
    """PNG of the instability at the velocity limit (untraversable black, unknown grey) and the path by speed.

    Args:
        waypoints: (N, >=2) path points (x, y, ...), or None for the map alone.
        velocity_mps: (N,) speed per waypoint for the colours (default: the waypoints' 4th column).
    """
    from matplotlib import colormaps
    from matplotlib.collections import LineCollection
    from matplotlib.figure import Figure

    v, r = costmap.limit_fields(threshold, unknown)
    fig = Figure(figsize=(6.8, 7.0))
    ax = fig.add_subplot()
    cmap = colormaps["YlOrRd"].with_extremes(bad="black")
    shown = np.where(v > 0, r, np.nan)
    im = ax.imshow(shown, origin="lower", extent=costmap.extent_m, cmap=cmap, vmin=0, vmax=threshold)
    unknown_cells = np.isnan(costmap.instability).all(axis=0)
    if unknown_cells.any():
        ax.imshow(
            np.where(unknown_cells, 1.0, np.nan),
            origin="lower",
            extent=costmap.extent_m,
            cmap="gray",
            vmin=0,
            vmax=2,
            alpha=0.8,
        )
    fig.colorbar(
        im,
        ax=ax,
        label="predicted instability at the speed limit (black: untraversable)",
        orientation="horizontal",
        fraction=0.05,
        pad=0.1,
    )
    if waypoints is not None and len(waypoints) > 1:
        xy = np.asarray(waypoints)[:, :2]
        speed = np.asarray(velocity_mps if velocity_mps is not None else np.asarray(waypoints)[:, 3], dtype=float)
        segs = np.stack([xy[:-1], xy[1:]], axis=1)
        lc = LineCollection(segs, cmap="viridis", linewidths=2.5)
        lc.set_array(0.5 * (speed[:-1] + speed[1:]))
        lc.set_clim(0, max(costmap.top_speed_mps, float(speed.max())))
        ax.add_collection(lc)
        fig.colorbar(lc, ax=ax, label="path speed (m/s)", fraction=0.046, pad=0.03)
        ax.plot(*xy[0], "o", color="tab:blue", mec="w", ms=8)
        ax.plot(*xy[-1], "*", color="tab:red", mec="w", ms=12)
    ax.set(xlabel="x (m)", ylabel="y (m)", title=title or f"Stability cost map, threshold {threshold:g}")
    path = Path(path_png)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, bbox_inches="tight")
    return path
