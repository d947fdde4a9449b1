"""The stability cost map: predicted instability r(x, y, v) in [0, 1] on a grid, for K speed levels.

npz file (:meth:`StabilityCostmap.save` / :meth:`StabilityCostmap.load`):

===============  ==============================================================================================
key              content
===============  ==============================================================================================
``resolution``   cell size (m per cell), > 0
``origin``       (2,) x, y of the corner of cell [0, 0] (m)
``speeds``       (K,) speed levels (m/s), > 0, strictly ascending
``instability``  (K, H, W) float32 in [0, 1]; row = y index, column = x index; NaN where nothing is known
``frame_id``     optional TF frame (str, default ``"map"``)
``provenance``   optional JSON text: where the values came from (table, estimator, data)
===============  ==============================================================================================

The velocity limit at a cell is the highest speed level ``v_k`` such that every level up to ``k`` keeps the
instability at or below a threshold (a robot passes through the lower speeds to reach a higher one); a cell whose
lowest level already exceeds the threshold is untraversable (limit 0). Unknown (NaN) cells follow a policy:
``"untraversable"`` (default), ``"optimistic"`` (r = 0), ``"pessimistic"`` (r = 1) or a number in [0, 1].

Layers (:func:`layered`, as Nav2's layered costmaps combine a static prior with observation layers): a prior map
(e.g. the near-to-far model's prediction from sensed elevation) under an observed map (the path labels of ground
already driven); at every speed level the observed value overrides the prior wherever it is known, and the prior
stays elsewhere. Both must be in one frame.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from stability_nav.errors import ConfigError, CostmapError, PlanningError
from stability_nav.grid import Grid, check_frame, world_to_cell
from stability_nav.io.atomic import atomic_open
from stability_nav.io.npz import Field, Schema, load_npz
from stability_nav.maps import TerrainMap
from stability_nav.planners.table import InstabilityTable

UNKNOWN_POLICIES = ("untraversable", "optimistic", "pessimistic")

#: The members of a cost map file (the module docstring's table).
COSTMAP_SCHEMA: Schema = {
    "resolution": Field("number", "scalar"),
    "origin": Field("number", (2,)),
    "speeds": Field("number"),
    "instability": Field("number"),
    "frame_id": Field("text", "scalar", required=False),
    "provenance": Field("text", "scalar", required=False),
}
UnknownPolicy = str | float


def check_threshold(threshold: float) -> float:
    """The instability threshold as a float in (0, 1], or a PlanningError."""
    try:
        thr = float(threshold)
    except (TypeError, ValueError) as err:
        raise PlanningError(f"Instability threshold must be a number in (0, 1], got {threshold!r}.") from err
    if not (math.isfinite(thr) and 0.0 < thr <= 1.0):
        raise PlanningError(f"Instability threshold must lie in (0, 1], got {threshold!r}.")
    return thr


def _unknown_fill(policy: UnknownPolicy) -> float:
    """Value unknown cells take (NaN keeps them untraversable)."""
    if isinstance(policy, str):
        fills = {"untraversable": math.nan, "optimistic": 0.0, "pessimistic": 1.0}
        if policy not in fills:
            raise CostmapError(
                f"Unknown-cell policy must be one of {UNKNOWN_POLICIES} or a number in [0, 1], got {policy!r}."
            )
        return fills[policy]
    value = float(policy)
    if not 0.0 <= value <= 1.0:
        raise CostmapError(f"Unknown-cell fill value must lie in [0, 1], got {policy!r}.")
    return value


def check_unknown_policy(policy: UnknownPolicy | str) -> UnknownPolicy:
    """An unknown-cell policy as the planner takes it: one of :data:`UNKNOWN_POLICIES`, or a fill value in [0, 1]
    (a number, or its text such as ``"0.2"``).

    Raises:
        CostmapError: anything else.
    """
    if isinstance(policy, str) and policy not in UNKNOWN_POLICIES:
        try:
            policy = float(policy)
        except ValueError:
            pass
    _unknown_fill(policy)
    return policy


def _check_speeds(speeds) -> np.ndarray:
    s = np.asarray(speeds, dtype=np.float64).reshape(-1) if np.ndim(speeds) <= 1 else None
    if s is None or s.size == 0:
        raise CostmapError(f"Cost map speeds must be a non-empty 1-D list of m/s values, got shape {np.shape(speeds)}.")
    if not np.all(np.isfinite(s)) or np.any(s <= 0):
        raise CostmapError(f"Cost map speeds must be finite and > 0 m/s, got {s.tolist()}.")
    if np.any(np.diff(s) <= 0):
        raise CostmapError(f"Cost map speeds must be strictly ascending, got {s.tolist()}.")
    return s


def _check_instability(values, k: int) -> np.ndarray:
    arr = np.asarray(values, dtype=np.float32)
    if arr.ndim == 2 and k == 1:
        arr = arr[None]
    if arr.ndim != 3 or arr.shape[0] != k or 0 in arr.shape:
        raise CostmapError(f"Cost map instability must have shape (K={k}, H, W), got {np.shape(values)}.")
    known = arr[~np.isnan(arr)]
    if known.size and (not np.all(np.isfinite(known)) or known.min() < 0.0 or known.max() > 1.0):
        bad = known[~np.isfinite(known) | (known < 0) | (known > 1)]
        raise CostmapError(
            f"Cost map instability must lie in [0, 1] (NaN = unknown); found {bad.size} values outside, "
            f"e.g. {float(bad[0])!r}."
        )
    return arr


@dataclass(eq=False)
class StabilityCostmap:
    """Predicted instability per speed level on a grid.

    Attributes:
        speeds_mps: (K,) speed levels (m/s), strictly ascending.
        instability: (K, H, W) float32 in [0, 1], NaN unknown; row = y index, column = x index.
        resolution_m: Cell size (m).
        origin_m: (x, y) of the corner of cell [0, 0] (m).
        frame_id: TF frame.
        provenance: Where the values came from (stored as JSON).
    """

    speeds_mps: np.ndarray
    instability: np.ndarray
    resolution_m: float
    origin_m: tuple[float, float] = (0.0, 0.0)
    frame_id: str = "map"
    provenance: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        try:
            self.resolution_m, self.origin_m = check_frame(self.resolution_m, self.origin_m, "Cost map")
        except ConfigError as err:
            raise CostmapError(*err.args) from err
        self.speeds_mps = _check_speeds(self.speeds_mps)
        self.instability = _check_instability(self.instability, len(self.speeds_mps))

    # ----- geometry
    @property
    def shape(self) -> tuple[int, int]:
        """``(H, W)`` cells."""
        return self.instability.shape[1:]

    @property
    def extent_m(self) -> tuple[float, float, float, float]:
        """``(xmin, xmax, ymin, ymax)`` (m)."""
        (x0, y0), (h, w), r = self.origin_m, self.shape, self.resolution_m
        return (x0, x0 + w * r, y0, y0 + h * r)

    @property
    def top_speed_mps(self) -> float:
        return float(self.speeds_mps[-1])

    def contains(self, x: float, y: float) -> bool:
        xmin, xmax, ymin, ymax = self.extent_m
        return bool(xmin <= x < xmax and ymin <= y < ymax)

    def cell(self, x: float, y: float) -> tuple[int, int]:
        """``(row, col)`` of a point inside the map."""
        rows, cols, inside = world_to_cell(x, y, self.resolution_m, self.origin_m, self.shape)
        if not inside:
            raise PlanningError(f"Point ({x}, {y}) m lies outside the cost map {self._extent_text()}.")
        return int(rows), int(cols)

    def _extent_text(self) -> str:
        xmin, xmax, ymin, ymax = self.extent_m
        return f"x {xmin:g}..{xmax:g} m, y {ymin:g}..{ymax:g} m"

    # ----- velocity limit
    def filled(self, unknown: UnknownPolicy = "untraversable") -> np.ndarray:
        """(K, H, W) instability with unknown cells set by the policy (NaN stays NaN for "untraversable")."""
        fill = _unknown_fill(unknown)
        return self.instability if math.isnan(fill) else np.where(np.isnan(self.instability), fill, self.instability)

    def _levels(self, threshold: float, unknown: UnknownPolicy) -> tuple[np.ndarray, np.ndarray]:
        """Number of admissible speed levels per cell (H, W) and the filled instability (K, H, W)."""
        thr = check_threshold(threshold)
        r = self.filled(unknown)
        ok = np.logical_and.accumulate(r <= thr, axis=0)  # NaN compares False
        return ok.sum(axis=0), r

    def speed_limit(self, threshold: float, unknown: UnknownPolicy = "untraversable") -> np.ndarray:
        """(H, W) float32 velocity limit v_max (m/s); 0 where untraversable."""
        n, _ = self._levels(threshold, unknown)
        v = np.concatenate([[0.0], self.speeds_mps])
        return v[n].astype(np.float32)

    def traversable(self, threshold: float, unknown: UnknownPolicy = "untraversable") -> np.ndarray:
        """(H, W) bool: the lowest speed level stays under the threshold."""
        return self._levels(threshold, unknown)[0] > 0

    def limit_fields(self, threshold: float, unknown: UnknownPolicy = "untraversable") -> tuple[np.ndarray, np.ndarray]:
        """``(v_max, r_at_v_max)``: (H, W) float32 speed limit (0 untraversable) and the instability at that speed
        (NaN where untraversable)."""
        n, r = self._levels(threshold, unknown)
        v = np.concatenate([[0.0], self.speeds_mps])[n].astype(np.float32)
        k = np.clip(n - 1, 0, None)
        r_at = np.take_along_axis(r, k[None], axis=0)[0]
        return v, np.where(n > 0, r_at, np.nan).astype(np.float32)

    # ----- builders
    @classmethod
    def from_array(
        cls, instability, speeds_mps, resolution_m: float, origin_m=(0.0, 0.0), frame_id: str = "map", **provenance
    ) -> StabilityCostmap:
        """Any user array: (K, H, W) (or (H, W) with one speed) instability in [0, 1], NaN unknown."""
        prov = {"source": "array", **provenance}
        return cls(speeds_mps, instability, resolution_m, origin_m, frame_id, prov)

    @classmethod
    def from_terrain_map(cls, tmap: TerrainMap, table: InstabilityTable) -> StabilityCostmap:
        """Instability per cell from the terrain class and a per-class, per-speed table."""
        values = table.values_for(tmap.class_names)  # (C, K)
        inst = values.T[:, tmap.classes]  # (K, H, W)
        prov = {"source": "terrain_map", "map_seed": tmap.seed, "table": table.provenance}
        return cls(table.speeds_mps, inst, tmap.resolution_m, tmap.origin_m, tmap.frame_id, prov)

    @classmethod
    def from_grid(cls, grid: Grid, speeds_mps, prefix: str = "instability_mean") -> StabilityCostmap:
        """Path-label grid with one layer ``<prefix>_<k>`` per speed level k (or a single ``<prefix>`` layer when
        there is one speed); NaN cells are unknown."""
        speeds = _check_speeds(speeds_mps)
        names = [f"{prefix}_{k}" for k in range(len(speeds))]
        if len(speeds) == 1 and prefix in grid.layers:
            names = [prefix]
        missing = [n for n in names if n not in grid.layers]
        if missing:
            raise CostmapError(
                f"Grid lacks layers {missing} for speeds {speeds.tolist()} m/s; it has {sorted(grid.layers)}."
            )
        inst = np.stack([grid.layers[n] for n in names])
        prov = {"source": "grid", "layers": names}
        return cls(speeds, inst, grid.resolution_m, grid.origin_m, grid.frame_id, prov)

    # ----- file
    def save(self, path: str | os.PathLike) -> Path:
        """Write the documented npz file atomically; returns its path."""
        path = Path(path)
        with atomic_open(path) as fh:
            np.savez_compressed(
                fh,
                resolution=np.float64(self.resolution_m),
                origin=np.asarray(self.origin_m, dtype=np.float64),
                speeds=self.speeds_mps.astype(np.float64),
                instability=self.instability.astype(np.float32),
                frame_id=np.array(self.frame_id),
                provenance=np.array(json.dumps(self.provenance, default=str)),
            )
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> StabilityCostmap:
        """Read and validate a cost map npz.

        Raises:
            CostmapError: missing file or keys, wrong shapes, values outside [0, 1], speeds not ascending.
        """
        data = load_npz(
            path, COSTMAP_SCHEMA, "cost map", error=CostmapError, fix="build one with `stability-nav costmap build`"
        )
        try:
            prov = json.loads(str(data["provenance"])) if "provenance" in data else {}
        except json.JSONDecodeError:
            prov = {"raw": str(data["provenance"])}
        try:
            return cls(
                data["speeds"],
                data["instability"],
                float(np.asarray(data["resolution"]).reshape(-1)[0]),
                tuple(np.asarray(data["origin"]).reshape(-1)),
                str(data.get("frame_id", "map")),
                prov,
            )
        except CostmapError as err:
            raise CostmapError(f"Cost map {str(path)!r}: {err}") from err


def layered(prior: StabilityCostmap, observed: StabilityCostmap) -> StabilityCostmap:
    """The prior with the observed map on top: observed cells override the prior, level by level.

    The result has the prior's grid and speed levels. Each observed level is matched to the prior level of the
    same speed; the observed map is looked up at the prior's cell centres (the observed cell that holds each
    centre, so the two may have different cell sizes and origins); where that value is known (not NaN) it
    replaces the prior's, elsewhere (unobserved, outside the observed map, a level it lacks) the prior stays.

    Raises:
        CostmapError: an observed speed level the prior does not have.
    """
    unmatched = [float(v) for v in observed.speeds_mps if not np.any(np.isclose(prior.speeds_mps, v, rtol=1e-6))]
    if unmatched:
        raise CostmapError(
            f"The observed map has speed levels {unmatched} m/s that the prior (levels "
            f"{prior.speeds_mps.tolist()} m/s) lacks; label the drives at the prior's levels "
            f"(label-path --speed-levels {','.join(f'{v:g}' for v in prior.speeds_mps)})."
        )
    h, w = prior.shape
    xs = prior.origin_m[0] + (np.arange(w) + 0.5) * prior.resolution_m
    ys = prior.origin_m[1] + (np.arange(h) + 0.5) * prior.resolution_m
    rows, cols, inside = world_to_cell(
        xs[None, :], ys[:, None], observed.resolution_m, observed.origin_m, observed.shape
    )
    out = prior.instability.copy()
    counts = {}
    for j, v in enumerate(observed.speeds_mps):
        k = int(np.flatnonzero(np.isclose(prior.speeds_mps, v, rtol=1e-6))[0])
        seen = np.where(inside, observed.instability[j][rows, cols], np.nan)
        known = np.isfinite(seen)
        out[k][known] = seen[known]
        counts[f"{v:g}"] = int(known.sum())
    prov = {
        "source": "layered",
        "rule": "observed cells override the prior, per speed level",
        "prior": prior.provenance,
        "observed": observed.provenance,
        "observed_frame_id": observed.frame_id,
        "observed_cells_per_level": counts,
    }
    return StabilityCostmap(prior.speeds_mps, out, prior.resolution_m, prior.origin_m, prior.frame_id, prov)
