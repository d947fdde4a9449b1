"""Range hits stamped by scan, and elevation patches of what was sensed up to an instant.

A :class:`HitLog` keeps every scan of a range sensor (e.g. ``stability_nav.envs.range_sensor.RangeSensor``):
its stamp and its hit points in the world (odometry) frame. From it, :func:`patches_before` cuts elevation
patches around positions from only the scans taken up to a given instant per patch: the map as the robot had it
then, before it drove over the patch (look-ahead), never the true surface.

Cells, frames and patches follow :mod:`stability_nav.grid`: a frame is ``(resolution_m, origin_m, (H, W))``; a
cell's elevation is the *mean* z of the hits that fell into it (as
:class:`~stability_nav.envs.range_sensor.ElevationMapper` accumulates them), NaN where none did. A patch of side
``P`` around a point covers grid rows ``r - P // 2 .. r - P // 2 + P - 1`` and the same columns around ``c``,
with ``(r, c)`` the cell holding the point; patch row = y index, patch column = x index. Cells outside the frame
are NaN. :func:`stability_nav.grid.cut_patches` cuts the same patches from a finished grid.

:func:`merge_elevation` joins the elevation maps of several drives over one frame (each a grid with
``elevation`` and ``elevation_count`` layers): the mean of all their hits per cell, as one mapper fed every
drive's scans would give.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from stability_nav.errors import ConfigError
from stability_nav.grid import Grid, check_frame
from stability_nav.limits import check_allocation

#: Peak bytes per (patch, cell) pair while :func:`patches_before` cuts patches (keys, indices, sums, output).
PATCH_BYTES_PER_CELL = 48


@dataclass
class HitLog:
    """Range hits of a drive, scan by scan, in time order.

    Attributes:
        scan_t_ns: Stamps of the scans so far (ns), ascending.
        parts: One (N_k, 3) float32 array of world-frame hit points (m) per scan.
    """

    scan_t_ns: list[int] = field(default_factory=list)
    parts: list[np.ndarray] = field(default_factory=list)

    def add(self, t_ns: int, points: np.ndarray) -> None:
        """Append one scan taken at ``t_ns`` (ns, not before the previous scan) with hits ``points`` (N, 3) m.

        Raises:
            ConfigError: a stamp before the previous scan's, or points that are not (N, 3).
        """
        t = int(t_ns)
        if self.scan_t_ns and t < self.scan_t_ns[-1]:
            raise ConfigError(f"HitLog: scan at {t} ns comes before the previous one at {self.scan_t_ns[-1]} ns.")
        p = np.asarray(points, np.float32)
        if p.ndim != 2 or p.shape[1] != 3:
            raise ConfigError(f"HitLog: hit points must be an (N, 3) array, got shape {p.shape}.")
        self.scan_t_ns.append(t)
        self.parts.append(p[np.all(np.isfinite(p), axis=1)])

    def __len__(self) -> int:
        """Scans logged."""
        return len(self.scan_t_ns)

    @property
    def n_hits(self) -> int:
        return int(sum(len(p) for p in self.parts))

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(scan_t_ns (S,) int64, scan (N,) int64 index of each hit's scan, points (N, 3) float32)``."""
        t = np.asarray(self.scan_t_ns, np.int64)
        scan = np.repeat(np.arange(len(self.parts), dtype=np.int64), [len(p) for p in self.parts])
        pts = np.concatenate(self.parts) if self.parts else np.empty((0, 3), np.float32)
        return t, scan, pts


def frame_of(grid: Grid) -> tuple[float, tuple[float, float], tuple[int, int]]:
    """``(resolution_m, origin_m, (H, W))`` of a grid: the frame patches are cut in."""
    return grid.resolution_m, grid.origin_m, grid.shape


def _check_frame(frame) -> tuple[float, tuple[float, float], tuple[int, int]]:
    res, origin = check_frame(frame[0], frame[1], "Elevation frame")
    h, w = (int(n) for n in frame[2])
    if h < 1 or w < 1:
        raise ConfigError(f"Elevation frame shape must be (H >= 1, W >= 1) cells, got {frame[2]!r}.")
    return res, origin, (h, w)


def patch_cells_of(xy: np.ndarray, frame) -> tuple[np.ndarray, np.ndarray]:
    """``(rows, cols)`` (N,) int64 of the cells holding points ``xy`` (N, 2) m (beyond the frame: outside 0..H-1)."""
    res, (x0, y0), _ = _check_frame(frame)
    xy = np.asarray(xy, np.float64).reshape(-1, 2)
    return np.floor((xy[:, 1] - y0) / res).astype(np.int64), np.floor((xy[:, 0] - x0) / res).astype(np.int64)


def check_patch_cells(patch_cells: object) -> int:
    """``patch_cells`` as an int in [2, 255], or a ConfigError."""
    if isinstance(patch_cells, bool) or not isinstance(patch_cells, int | np.integer) or not 2 <= patch_cells <= 255:
        raise ConfigError(f"patch_cells must be a whole number of cells in [2, 255], got {patch_cells!r}.")
    return int(patch_cells)


def patches_before(
    log: HitLog, frame, xy: np.ndarray, before_ns: np.ndarray, patch_cells: int
) -> tuple[np.ndarray, np.ndarray]:
    """Elevation patches from the scans stamped at or before an instant per patch.

    Args:
        log: The scans.
        frame: ``(resolution_m, origin_m, (H, W))`` of the cells (e.g. :func:`frame_of` of the drive's map).
        xy: (N, 2) patch centres (m, world frame).
        before_ns: (N,) int64 instants (ns): patch ``i`` sees the scans with ``scan_t_ns <= before_ns[i]``.
        patch_cells: Patch side ``P`` (cells).

    Returns:
        ``(elevation (N, P, P) float32 mean hit z (m), NaN where no hit; count (N, P, P) float32 hits)``.

    Raises:
        ConfigError: a bad frame or patch size, mismatched lengths, or patches above the memory budget.
    """
    res, origin, (h, w) = _check_frame(frame)
    p = check_patch_cells(patch_cells)
    xy = np.asarray(xy, np.float64).reshape(-1, 2)
    before = np.asarray(before_ns, np.int64).reshape(-1)
    if len(before) != len(xy):
        raise ConfigError(f"patches_before: {len(xy)} centres but {len(before)} instants.")
    check_allocation(
        f"Cutting {len(xy)} elevation patches of {p} x {p} cells",
        PATCH_BYTES_PER_CELL * len(xy) * p * p,
        "cut fewer patches at a time or use a smaller patch_cells",
    )
    scan_t, scan, pts = log.arrays()
    n_scans = max(len(scan_t), 1)
    # every hit keyed by (cell, scan): hits of one cell are contiguous and in time order
    cols_h = np.floor((pts[:, 0] - origin[0]) / res).astype(np.int64)
    rows_h = np.floor((pts[:, 1] - origin[1]) / res).astype(np.int64)
    inside = (rows_h >= 0) & (rows_h < h) & (cols_h >= 0) & (cols_h < w)
    key = (rows_h * w + cols_h)[inside] * n_scans + scan[inside]
    order = np.argsort(key, kind="stable")
    key, z = key[order], pts[inside, 2][order].astype(np.float64)
    zsum = np.concatenate([[0.0], np.cumsum(z)])
    # scans each patch may see, and the P x P cells of each patch
    seen = np.searchsorted(scan_t, before, side="right")  # (N,) scans 0..seen-1
    rows_c, cols_c = patch_cells_of(xy, (res, origin, (h, w)))
    offs = np.arange(p) - p // 2
    rr = rows_c[:, None, None] + offs[None, :, None]  # (N, P, 1)
    cc = cols_c[:, None, None] + offs[None, None, :]  # (N, 1, P)
    valid = (rr >= 0) & (rr < h) & (cc >= 0) & (cc < w)  # (N, P, P)
    cell = np.where(valid, rr * w + cc, 0)
    lo = np.searchsorted(key, cell * n_scans, side="left")
    hi = np.searchsorted(key, cell * n_scans + seen[:, None, None], side="left")
    count = np.where(valid, hi - lo, 0)
    total = zsum[hi] - zsum[lo]
    with np.errstate(invalid="ignore", divide="ignore"):
        elev = np.where(count > 0, total / np.maximum(count, 1), np.nan)
    return elev.astype(np.float32), count.astype(np.float32)


def merge_elevation(grids: Sequence[Grid]) -> Grid:
    """The elevation maps of several drives over one frame as one: per cell the mean z of all their hits.

    Args:
        grids: Grids with ``elevation`` (m, NaN unknown) and ``elevation_count`` (hits) layers, all of one frame
            (cell size, origin, shape); e.g. :meth:`stability_nav.envs.range_sensor.ElevationMapper.grid` of each
            drive on a map.

    Returns:
        A grid of that frame (the first grid's ``frame_id``): ``elevation`` the count-weighted mean (NaN where no
        grid has a hit) and ``elevation_count`` the summed hits.

    Raises:
        ConfigError: no grid, a grid without the two layers, or grids of different frames.
    """
    grids = list(grids)
    if not grids:
        raise ConfigError("merge_elevation: no elevation map to merge; give at least one.")
    first = grids[0]
    total = np.zeros(first.shape, np.float64)
    count = np.zeros(first.shape, np.float64)
    for g in grids:
        missing = [k for k in ("elevation", "elevation_count") if k not in g.layers]
        if missing:
            raise ConfigError(f"merge_elevation: an elevation map lacks layers {missing} (it has {sorted(g.layers)}).")
        same = g.shape == first.shape and math.isclose(g.resolution_m, first.resolution_m, rel_tol=1e-9)
        if not (same and np.allclose(g.origin_m, first.origin_m, rtol=0.0, atol=1e-9)):
            raise ConfigError(
                f"merge_elevation: maps of different frames ({g.shape} cells of {g.resolution_m:g} m at "
                f"{g.origin_m} vs {first.shape} of {first.resolution_m:g} m at {first.origin_m}); map every drive "
                "over the same extent and cell size."
            )
        n = np.asarray(g.layers["elevation_count"], np.float64)
        total += np.where(n > 0, np.nan_to_num(np.asarray(g.layers["elevation"], np.float64)) * n, 0.0)
        count += n
    with np.errstate(invalid="ignore", divide="ignore"):
        elev = np.where(count > 0, total / np.maximum(count, 1.0), np.nan)
    return Grid(
        first.resolution_m,
        first.origin_m,
        {"elevation": elev, "elevation_count": count},
        frame_id=first.frame_id,
    )


__all__ = ["HitLog", "check_patch_cells", "frame_of", "merge_elevation", "patch_cells_of", "patches_before"]
