"""Grid-optimal reference: Dijkstra (``scipy.sparse.csgraph.dijkstra``) on an 8- or 16-connected cell graph.

Edges join cell centres; each edge's weight is the same exact integral of the objective rate over the cells the
straight edge crosses (:func:`stability_nav.planners.field.segment_cells_grid`) that the OMPL objective uses,
computed for all cells at once per neighbour offset. The start and goal points are joined to their cells'
centres by straight segments with the same integral. A 16-connected graph's paths are within about 2.7 % of the
continuous optimum on uniform ground (8-connected: 8.2 %), so a planner in continuous space can beat it slightly.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from stability_nav.errors import PlanningError
from stability_nav.planners.field import CostField, segment_cells_grid

_OFFSETS = {
    8: [(0, 1), (1, 0), (1, 1), (1, -1)],
    16: [(0, 1), (1, 0), (1, 1), (1, -1), (1, 2), (2, 1), (1, -2), (2, -1)],
}


@dataclass
class GridPath:
    """A grid-optimal path: cost (objective, m at top speed), its (N, 2) polyline, and the solve time."""

    cost: float
    xy: np.ndarray
    seconds: float
    connectivity: int


def _edge_weights(dens: np.ndarray, di: int, dj: int, res: float) -> np.ndarray:
    """Weights (H, W) of the edges from every cell (i, j) to (i + di, j + dj); inf where off-grid."""
    h, w = dens.shape
    rows, cols, lengths = segment_cells_grid(2.5, 2.5, 2.5 + dj, 2.5 + di, res, 8, 8)  # cell (2, 2) = offset 0
    rows, cols = rows - 2, cols - 2
    total = np.zeros((h, w))
    valid = np.zeros((h, w), bool)
    i0, i1 = max(0, -di), min(h, h - di)
    j0, j1 = max(0, -dj), min(w, w - dj)
    valid[i0:i1, j0:j1] = True
    for r, c, ln in zip(rows, cols, lengths, strict=True):
        if ln <= 1e-9 * res:
            continue
        shifted = np.full((h, w), np.inf)
        shifted[max(0, -r) : min(h, h - r), max(0, -c) : min(w, w - c)] = dens[
            max(0, r) : min(h, h + r), max(0, c) : min(w, w + c)
        ]
        total += ln * shifted
    total[~valid] = np.inf
    return total


def grid_graph(cf: CostField, connectivity: int = 16) -> csr_matrix:
    """Sparse directed graph over the traversable cells (node = row * W + col)."""
    if connectivity not in _OFFSETS:
        raise PlanningError(f"Grid connectivity must be 8 or 16, got {connectivity!r}.")
    h, w = cf.shape
    idx = np.arange(h * w).reshape(h, w)
    src, dst, wt = [], [], []
    for di, dj in _OFFSETS[connectivity]:
        weights = _edge_weights(cf.density, di, dj, cf.resolution_m)
        ok = np.isfinite(weights)
        a = idx[ok]
        b = a + di * w + dj
        for s, d in ((a, b), (b, a)):  # straight edges are symmetric
            src.append(s.astype(np.int32))
            dst.append(d.astype(np.int32))
            wt.append(weights[ok])
    return csr_matrix((np.concatenate(wt), (np.concatenate(src), np.concatenate(dst))), shape=(h * w, h * w))


def grid_optimal_path(cf: CostField, start, goal, connectivity: int = 16) -> GridPath:
    """Cheapest path on the cell graph from the start point to the goal point (inf cost if disconnected)."""
    t0 = time.perf_counter()
    h, w = cf.shape
    graph = grid_graph(cf, connectivity)
    (u0, v0), (u1, v1) = cf.to_grid(start[0], start[1]), cf.to_grid(goal[0], goal[1])
    s_node, g_node = int(v0) * w + int(u0), int(v1) * w + int(u1)
    dist, pred = dijkstra(graph, directed=True, indices=s_node, return_predecessors=True)
    if not math.isfinite(dist[g_node]):
        return GridPath(math.inf, np.zeros((0, 2)), time.perf_counter() - t0, connectivity)
    nodes = [g_node]
    while nodes[-1] != s_node:
        nodes.append(int(pred[nodes[-1]]))
    nodes = np.array(nodes[::-1])
    r, (ox, oy) = cf.resolution_m, cf.origin_m
    centres = np.column_stack([ox + (nodes % w + 0.5) * r, oy + (nodes // w + 0.5) * r])
    xy = np.vstack([np.asarray(start[:2], float), centres, np.asarray(goal[:2], float)])
    ends = cf.segment_cost(*xy[0], *xy[1]) + cf.segment_cost(*xy[-2], *xy[-1])
    return GridPath(float(dist[g_node] + ends), xy, time.perf_counter() - t0, connectivity)
