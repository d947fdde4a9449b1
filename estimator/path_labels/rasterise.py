"""Path-label grids (grid_map style): the cells each window's robot footprint covered, with per-cell statistics.

Each labelled window marks every cell that the robot's footprint (a ``length x width`` rectangle centred on
the pose, long side along the heading) touches at any of ``S`` evenly spaced instants of its span
``[t_start, t_end]`` (``S`` so that consecutive instants are at most half a cell apart along the path). A
cell counts a window once however often the footprint covers it. Layers (:class:`~stability_nav.grid.Grid`,
float32, row = y index, column = x index):

====================  ===========================================================================
``count``             windows that covered the cell (0 where none; never NaN)
``instability_mean``  mean predicted instability of those windows, NaN where ``count == 0``
``instability_max``   their maximum, NaN where ``count == 0``
``speed_mean``        their mean speed (m/s), NaN where ``count == 0``
``*_<k>``             with speed levels: the same four layers over the windows of level ``k`` only
====================  ===========================================================================

With ``GridConfig.speed_levels_mps`` each window joins the level nearest to its speed, so the grid holds a
cost-map layer per level (``instability_mean_<k>``, what
:meth:`~stability_nav.planners.costmap.StabilityCostmap.from_grid` reads).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from stability_nav.errors import ConfigError, LabelError
from stability_nav.estimator.path_labels.table import PathLabels
from stability_nav.grid import Grid, check_frame, world_to_cell
from stability_nav.limits import check_allocation
from stability_nav.robot import SCOUT2

#: Default footprint: the Scout 2.0's chassis length by its outer wheel width (m).
DEFAULT_FOOTPRINT_M: tuple[float, float] = (SCOUT2.body_size_m[0], SCOUT2.track_m + SCOUT2.wheel_width_m)

#: The statistics layers of one group of windows.
LAYERS: tuple[str, ...] = ("count", "instability_mean", "instability_max", "speed_mean")


@dataclass(frozen=True)
class GridConfig:
    """How path labels become a grid.

    Attributes:
        resolution_m: Cell size (m).
        footprint_m: Robot ``(length, width)`` (m), length along the heading.
        speed_levels_mps: Ascending speed levels (m/s) for per-level layers; None: one level.
        bounds_m: ``(xmin, ymin, xmax, ymax)`` of the grid (m; e.g. a planner map's extent); None: the
            covered area plus one cell. Footprints outside are cut off.
        frame_id: TF frame of the grid.
    """

    resolution_m: float = 0.25
    footprint_m: tuple[float, float] = DEFAULT_FOOTPRINT_M
    speed_levels_mps: tuple[float, ...] | None = None
    bounds_m: tuple[float, float, float, float] | None = None
    frame_id: str = "map"

    def __post_init__(self) -> None:
        check_frame(self.resolution_m, (0.0, 0.0), "Path-label grid")
        fp = np.asarray(self.footprint_m, dtype=float).reshape(-1)
        if fp.shape != (2,) or not np.all(np.isfinite(fp)) or np.any(fp <= 0):
            raise ConfigError(f"footprint must be two lengths > 0 (length, width) in m, got {self.footprint_m!r}.")
        check_footprint(tuple(fp), self.resolution_m, 1)
        if self.speed_levels_mps is not None:
            s = np.asarray(self.speed_levels_mps, dtype=float)
            if s.ndim != 1 or s.size == 0 or np.any(s <= 0) or np.any(np.diff(s) <= 0) or not np.all(np.isfinite(s)):
                raise ConfigError(
                    f"speed levels must be ascending speeds > 0 m/s, got {self.speed_levels_mps!r}; e.g. 0.5,1.0,1.5."
                )
        if self.bounds_m is not None:
            b = np.asarray(self.bounds_m, dtype=float)
            if b.shape != (4,) or not np.all(np.isfinite(b)) or b[2] <= b[0] or b[3] <= b[1]:
                raise ConfigError(f"grid bounds must be xmin, ymin, xmax, ymax with max > min, got {self.bounds_m!r}.")


#: Peak bytes per footprint point and pose while a drive's footprints are placed (rotated and world xy, windows).
FOOTPRINT_BYTES_PER_POINT = 56

#: Peak bytes per grid cell while the statistics are aggregated (four float64 layers and their temporaries).
GRID_BYTES_PER_CELL_LAYER = 16


def _footprint_count(footprint_m: tuple[float, float], spacing_m: float) -> int:
    """Points :func:`footprint_points` gives for the square of the footprint's long side (the larger cloud)."""
    side = max(footprint_m)
    return (max(2, math.ceil(side / spacing_m) + 1)) ** 2


def check_footprint(footprint_m: tuple[float, float], resolution_m: float, n_poses: int) -> None:
    """Refuse footprints that ``n_poses`` poses cannot place within the memory budget, before placing any.

    Raises:
        ConfigError: ``FOOTPRINT_BYTES_PER_POINT * points * n_poses`` above the memory budget.
    """
    n = _footprint_count(footprint_m, resolution_m / 2.0)
    per = "one pose's" if n_poses == 1 else f"{n_poses} poses'"
    check_allocation(
        f"Placing {per} {footprint_m[0]:g} x {footprint_m[1]:g} m footprint at {resolution_m:g} m cells "
        f"({n:.3g} points each)",
        FOOTPRINT_BYTES_PER_POINT * n * n_poses,
        "use a coarser --resolution or a smaller --footprint (the robot's length,width in m)",
    )


def footprint_points(footprint_m: tuple[float, float], spacing_m: float) -> np.ndarray:
    """(P, 2) body-frame points covering the footprint rectangle (edges included) at most ``spacing_m`` apart."""
    length, width = footprint_m
    nx, ny = (max(2, int(np.ceil(d / spacing_m)) + 1) for d in (length, width))
    gx, gy = np.meshgrid(np.linspace(-length / 2, length / 2, nx), np.linspace(-width / 2, width / 2, ny))
    return np.column_stack([gx.ravel(), gy.ravel()])


def _span_poses(labels: PathLabels, spacing_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Poses at evenly spaced instants of each window's span: ``(window (N*S,), xy (N*S, 2), heading (N*S,))``."""
    c = labels.columns
    n = len(labels)
    max_speed = float(np.nanmax(c["speed"])) if n else 0.0
    span_s = float(np.max(c["t_end_ns"] - c["t_start_ns"])) * 1e-9 if n else 0.0
    s = int(np.clip(np.ceil(1.5 * max_speed * span_s / spacing_m) + 1, 2, 400))  # 1.5: speed peaks above the mean
    frac = np.linspace(0.0, 1.0, s)
    t = c["t_start_ns"][:, None] + np.round(frac[None, :] * (c["t_end_ns"] - c["t_start_ns"])[:, None]).astype(np.int64)
    xy, heading = labels.track.at(t.ravel())
    return np.repeat(np.arange(n), s), xy, heading


def _footprint_cloud(labels: PathLabels, cfg: GridConfig) -> tuple[np.ndarray, np.ndarray]:
    """``(window (Q,), world xy (Q, 2))`` of the footprint points of every window span."""
    spacing = cfg.resolution_m / 2.0
    win, xy, heading = _span_poses(labels, spacing)
    check_footprint(cfg.footprint_m, cfg.resolution_m, len(xy))
    ok = np.isfinite(xy).all(axis=1)
    # Unknown heading: a square of the long side, which covers the footprint at any heading.
    side = max(cfg.footprint_m)
    pts = footprint_points(cfg.footprint_m, spacing)
    square = footprint_points((side, side), spacing)
    h = np.where(np.isfinite(heading), heading, 0.0)
    c, s = np.cos(h)[:, None], np.sin(h)[:, None]
    known = np.isfinite(heading)
    rotated = np.stack([c * pts[:, 0] - s * pts[:, 1], s * pts[:, 0] + c * pts[:, 1]], axis=-1)  # (K, P, 2)
    world = (xy[:, None, :] + rotated)[ok & known].reshape(-1, 2)
    wins = np.repeat(win[ok & known], len(pts))
    if np.any(ok & ~known):
        world = np.vstack([world, (xy[ok & ~known][:, None, :] + square[None]).reshape(-1, 2)])
        wins = np.concatenate([wins, np.repeat(win[ok & ~known], len(square))])
    return wins, world


def grid_frame(points: np.ndarray, cfg: GridConfig) -> tuple[tuple[float, float], tuple[int, int]]:
    """``(origin (x0, y0) m, shape (H, W))``: the bounds, or the points' box plus one cell, snapped to cells."""
    r = cfg.resolution_m
    if cfg.bounds_m is not None:
        xmin, ymin, xmax, ymax = cfg.bounds_m
        return (xmin, ymin), (int(np.ceil((ymax - ymin) / r - 1e-9)), int(np.ceil((xmax - xmin) / r - 1e-9)))
    lo = np.floor(points.min(axis=0) / r) * r - r
    hi = points.max(axis=0) + r
    w, h = (int(np.ceil((hi[k] - lo[k]) / r)) for k in (0, 1))
    return (float(lo[0]), float(lo[1])), (h, w)


def _aggregate(flat: np.ndarray, wins: np.ndarray, r: np.ndarray, v: np.ndarray, n_cells: int) -> dict:
    """The four statistics (flat (H*W,) arrays) over unique (window, cell) pairs."""
    count = np.bincount(flat, minlength=n_cells).astype(np.float64)
    seen = count > 0
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(seen, np.bincount(flat, weights=r[wins], minlength=n_cells) / count, np.nan)
        speed = np.where(seen, np.bincount(flat, weights=v[wins], minlength=n_cells) / count, np.nan)
    peak = np.full(n_cells, -np.inf)
    np.maximum.at(peak, flat, r[wins])
    return {
        "count": count,
        "instability_mean": mean,
        "instability_max": np.where(seen, peak, np.nan),
        "speed_mean": speed,
    }


def speed_level_index(speed_mps: np.ndarray, levels_mps: Sequence[float]) -> np.ndarray:
    """(N,) index of the level nearest to each speed (ties to the lower level)."""
    lv = np.asarray(levels_mps, dtype=float)
    return np.argmin(np.abs(np.asarray(speed_mps, dtype=float)[:, None] - lv[None, :]), axis=1)


def build_grid(labels: Sequence[PathLabels], cfg: GridConfig | None = None) -> Grid:
    """The path-label grid of one or more drives (in one frame: see ``label_drive(origin=...)``).

    Args:
        labels: Labelled drives.
        cfg: Resolution, footprint, speed levels, bounds.

    Returns:
        A :class:`~stability_nav.grid.Grid` with the layers of the module docstring.

    Raises:
        LabelError: No window has a pose (nothing to place on a grid).
    """
    cfg = cfg or GridConfig()
    clouds = [_footprint_cloud(lab, cfg) for lab in labels]
    offsets = np.cumsum([0] + [len(lab) for lab in labels])
    wins = np.concatenate([w + off for (w, _), off in zip(clouds, offsets[:-1], strict=True)])
    pts = np.concatenate([p for _, p in clouds]) if clouds else np.empty((0, 2))
    if len(pts) == 0:
        raise LabelError("No labelled window has a pose, so nothing can be put on a grid; check the pose source.")
    origin, shape = grid_frame(pts, cfg)
    n_layers = len(LAYERS) * (1 + len(cfg.speed_levels_mps or ()))
    check_allocation(
        f"A {shape[0]} x {shape[1]} path-label grid of {n_layers} layers at {cfg.resolution_m:g} m cells",
        GRID_BYTES_PER_CELL_LAYER * shape[0] * shape[1] * n_layers,
        "use a coarser --resolution (or smaller grid bounds)",
    )
    rows, cols, inside = world_to_cell(pts[:, 0], pts[:, 1], cfg.resolution_m, origin, shape)
    n_cells = shape[0] * shape[1]
    pairs = np.unique(wins[inside].astype(np.int64) * n_cells + rows[inside] * shape[1] + cols[inside])
    pair_win, flat = pairs // n_cells, pairs % n_cells
    r = np.concatenate([lab.columns["instability"] for lab in labels])
    v = np.concatenate([lab.columns["speed"] for lab in labels])
    layers = {k: a.reshape(shape) for k, a in _aggregate(flat, pair_win, r, v, n_cells).items()}
    if cfg.speed_levels_mps is not None:
        level = speed_level_index(v, cfg.speed_levels_mps)[pair_win]
        for k in range(len(cfg.speed_levels_mps)):
            sel = level == k
            stats = _aggregate(flat[sel], pair_win[sel], r, v, n_cells)
            layers.update({f"{name}_{k}": a.reshape(shape) for name, a in stats.items()})
    return Grid(cfg.resolution_m, origin, layers, cfg.frame_id)
