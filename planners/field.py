"""The planning cost field: per-cell cost rates from a cost map at a threshold, and exact segment integrals.

Driving a cell at its velocity limit ``v(x)`` (m/s) with predicted instability ``r(x)`` (at that speed) costs,
per metre,

    time:        1 / v(x)                        (s/m)
    instability: r(x) / v(x)                     (instability-seconds per metre)
    objective:   v_top / v(x) * (1 + w r(x))     (dimensionless, >= 1)

so the objective of a path is ``v_top * (time + w * integral of r dt)``, in metres "at top speed". Because the
rate is at least 1 wherever the robot may drive, the straight-line (or Dubins / Reeds-Shepp) length is an
admissible lower bound of any motion's cost: informed planners (BIT*, Informed RRT*) prune with it.

Straight segments are integrated exactly over the cells they cross (their crossings of cell borders are solved
in closed form), not sampled at end points; the same routine gives the edges of the grid-optimal reference.
All lookups are into precomputed numpy arrays; nothing runs a network per state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from stability_nav.errors import PlanningError
from stability_nav.planners.costmap import StabilityCostmap, UnknownPolicy

#: Pieces of a segment shorter than this fraction of it (rounding at cell corners) are ignored.
_T_EPS = 1e-9


@dataclass(frozen=True, eq=False)
class CostField:
    """Cost rates per cell (see the module docstring).

    Attributes:
        resolution_m, origin_m: Grid frame (m).
        speed_limit: (H, W) velocity limit (m/s), 0 where untraversable.
        instability: (H, W) predicted instability at the limit, 0 where untraversable.
        traversable: (H, W) bool.
        density: (H, W) objective rate v_top / v (1 + w r), inf where untraversable.
        threshold: Instability threshold of the limit.
        weight: Weight w of the instability integral (s of time per instability-second).
        v_top: Top speed level (m/s).
    """

    resolution_m: float
    origin_m: tuple[float, float]
    speed_limit: np.ndarray
    instability: np.ndarray
    traversable: np.ndarray
    density: np.ndarray
    threshold: float
    weight: float
    v_top: float

    @classmethod
    def from_costmap(
        cls, costmap: StabilityCostmap, threshold: float, weight: float = 1.0, unknown: UnknownPolicy = "untraversable"
    ) -> CostField:
        if not (math.isfinite(weight) and weight >= 0):
            raise PlanningError(f"Instability weight must be a finite number >= 0, got {weight!r}.")
        v, r = costmap.limit_fields(threshold, unknown)
        trav = v > 0
        v_top = costmap.top_speed_mps
        with np.errstate(divide="ignore", invalid="ignore"):
            dens = np.where(trav, v_top / v.astype(np.float64) * (1.0 + weight * np.nan_to_num(r)), np.inf)
        return cls(
            costmap.resolution_m,
            costmap.origin_m,
            v,
            np.where(trav, np.nan_to_num(r), 0.0).astype(np.float32),
            trav,
            dens,
            float(threshold),
            float(weight),
            v_top,
        )

    @property
    def shape(self) -> tuple[int, int]:
        return self.speed_limit.shape

    # ----- points
    def to_grid(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """Continuous grid coordinates (u along columns, v along rows), in cells."""
        r = self.resolution_m
        return (np.asarray(x, float) - self.origin_m[0]) / r, (np.asarray(y, float) - self.origin_m[1]) / r

    def inside(self, x: float, y: float) -> bool:
        u, v = self.to_grid(x, y)
        h, w = self.shape
        return bool(0 <= u < w and 0 <= v < h)

    def point_valid(self, x: float, y: float) -> bool:
        """Inside the map and on a traversable cell."""
        u = (x - self.origin_m[0]) / self.resolution_m
        v = (y - self.origin_m[1]) / self.resolution_m
        h, w = self.shape
        return 0 <= u < w and 0 <= v < h and bool(self.traversable[int(v), int(u)])

    def density_at(self, x: float, y: float) -> float:
        """Objective rate at a point (inf outside or untraversable)."""
        u = (x - self.origin_m[0]) / self.resolution_m
        v = (y - self.origin_m[1]) / self.resolution_m
        h, w = self.shape
        if not (0 <= u < w and 0 <= v < h):
            return math.inf
        return float(self.density[int(v), int(u)])

    # ----- segments
    def segment_cells(self, x0: float, y0: float, x1: float, y1: float):
        """Cells a straight segment crosses, in order, with the length inside each.

        Returns:
            ``(rows, cols, lengths_m, inside)``: (M,) int arrays, (M,) float lengths summing to the segment
            length, and whether both end points (hence, the grid being convex, the whole segment) lie inside.
        """
        u0, v0 = self.to_grid(x0, y0)
        u1, v1 = self.to_grid(x1, y1)
        h, w = self.shape
        inside = bool(0 <= u0 < w and 0 <= v0 < h and 0 <= u1 < w and 0 <= v1 < h)
        return (*segment_cells_grid(float(u0), float(v0), float(u1), float(v1), self.resolution_m, h, w), inside)

    def _flat(self) -> tuple[memoryview, memoryview]:
        """Flat memoryviews of density and traversable (fast scalar reads from Python)."""
        cache = self.__dict__.get("_flat_cache")
        if cache is None:
            cache = (
                memoryview(np.ascontiguousarray(self.density, dtype=np.float64).ravel()),
                memoryview(np.ascontiguousarray(self.traversable, dtype=np.uint8).ravel()),
            )
            object.__setattr__(self, "_flat_cache", cache)
        return cache

    def _walk(self, x0: float, y0: float, x1: float, y1: float, values: memoryview, stop_at_inf: bool) -> float:
        """Sum of ``values[cell] * length_in_cell`` along a segment by an exact grid walk (Amanatides-Woo).

        Pure Python on purpose: one OMPL callback is one short segment, where numpy's per-call overhead
        dominates. Returns inf if the segment leaves the map (or meets an inf value when ``stop_at_inf``).
        """
        inv, (ox, oy) = 1.0 / self.resolution_m, self.origin_m
        h, w = self.shape
        u0, v0, u1, v1 = (x0 - ox) * inv, (y0 - oy) * inv, (x1 - ox) * inv, (y1 - oy) * inv
        if not (0 <= u0 < w and 0 <= v0 < h and 0 <= u1 < w and 0 <= v1 < h):
            return math.inf
        du, dv = u1 - u0, v1 - v0
        i, j, i_end, j_end = int(u0), int(v0), int(u1), int(v1)
        si = 1 if du > 0 else -1
        sj = 1 if dv > 0 else -1
        tdi = abs(1.0 / du) if du else math.inf
        tdj = abs(1.0 / dv) if dv else math.inf
        ti = ((i + 1 - u0) if du > 0 else (u0 - i)) * tdi if du else math.inf
        tj = ((j + 1 - v0) if dv > 0 else (v0 - j)) * tdj if dv else math.inf
        t, total = 0.0, 0.0
        for _ in range(abs(i_end - i) + abs(j_end - j)):
            val = values[j * w + i]
            if j == j_end or (i != i_end and ti < tj):
                t_next, i, ti = min(ti, 1.0), i + si, ti + tdi
            else:
                t_next, j, tj = min(tj, 1.0), j + sj, tj + tdj
            if t_next > t + _T_EPS:  # a cell touched only at a corner (up to rounding) contributes nothing
                if stop_at_inf and val == math.inf:
                    return math.inf
                total += val * (t_next - t)
                t = t_next
        val = values[j * w + i]
        if stop_at_inf and val == math.inf:
            return math.inf
        return (total + val * (1.0 - t)) * math.hypot(du, dv) * self.resolution_m

    def segment_cost(self, x0: float, y0: float, x1: float, y1: float) -> float:
        """Objective integral along a straight segment (m); inf if it leaves the map or crosses an untraversable
        cell."""
        return self._walk(x0, y0, x1, y1, self._flat()[0], True)

    def segment_valid(self, x0: float, y0: float, x1: float, y1: float) -> bool:
        """The segment stays inside the map, on traversable cells only."""
        return math.isfinite(self._walk(x0, y0, x1, y1, self._flat()[0], True))

    def polyline_pieces(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
        """Cell pieces of a polyline: ``(lengths_m, speed_limit, instability, valid)`` per piece, in order."""
        parts = [self.segment_cells(*xy[i], *xy[i + 1]) for i in range(len(xy) - 1)]
        if not parts:
            return np.zeros(0), np.zeros(0), np.zeros(0), self.point_valid(*xy[0])
        rows = np.concatenate([p[0] for p in parts])
        cols = np.concatenate([p[1] for p in parts])
        lengths = np.concatenate([p[2] for p in parts])
        keep = lengths > _T_EPS * self.resolution_m  # cells touched only at a corner do not count (as in _walk)
        rows, cols, lengths = rows[keep], cols[keep], lengths[keep]
        valid = all(p[3] for p in parts) and bool(self.traversable[rows, cols].all())
        return lengths, self.speed_limit[rows, cols].astype(float), self.instability[rows, cols].astype(float), valid

    def polyline_cost(self, xy: np.ndarray) -> float:
        """Objective integral along a polyline (m); inf if invalid."""
        lengths, v, r, valid = self.polyline_pieces(xy)
        if not valid:
            return math.inf
        return float(np.sum(lengths * self.v_top / v * (1.0 + self.weight * r)))


def segment_cells_grid(u0: float, v0: float, u1: float, v1: float, res: float, h: int, w: int):
    """Exact traversal of a segment in grid coordinates (cells): ``(rows, cols, lengths_m)``.

    The parameters where the segment crosses the lines u = k and v = k split it into pieces, each inside one
    cell (found from the piece's midpoint). Indices are clipped into the grid (callers check ``inside``).
    """
    du, dv = u1 - u0, v1 - v0
    length = math.hypot(du, dv) * res
    ts = [np.array([0.0, 1.0])]
    if du != 0.0:
        ks = np.arange(math.floor(min(u0, u1)) + 1, math.ceil(max(u0, u1)))
        ts.append((ks - u0) / du)
    if dv != 0.0:
        ks = np.arange(math.floor(min(v0, v1)) + 1, math.ceil(max(v0, v1)))
        ts.append((ks - v0) / dv)
    t = np.sort(np.concatenate(ts))
    mid = 0.5 * (t[:-1] + t[1:])
    cols = np.clip(np.floor(u0 + du * mid).astype(np.intp), 0, w - 1)
    rows = np.clip(np.floor(v0 + dv * mid).astype(np.intp), 0, h - 1)
    return rows, cols, np.diff(t) * length
