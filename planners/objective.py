"""OMPL side of the planner: the optimisation objective, state validity and motion validation over a CostField.

* :class:`StabilityObjective` subclasses ``ob.PathLengthOptimizationObjective`` (OMPL 2.x, nanobind) and overrides
  ``stateCost`` (the objective rate at the state), ``motionCost`` (the rate integrated exactly along the motion,
  see :mod:`stability_nav.planners.field`) and ``motionCostHeuristic`` (the state-space distance: the straight,
  Dubins or Reeds-Shepp length, a lower bound because the rate is >= 1). Subclassing the path-length objective
  keeps OMPL's C++ cost-to-go heuristic (distance to the goal) and its direct ellipsoidal informed sampler, both
  valid because every cost is at least the length; a plain ``ob.OptimizationObjective`` would fall back to
  rejection sampling without a cost-to-go. (``PathLengthOptimizationObjective.motionCostHeuristic`` calls the
  virtual ``motionCost``, which would make the heuristic exact and stop BIT* after one edge; hence the override.)
* Motions of R^2 are checked exactly against the cells they cross; Dubins / Reeds-Shepp curves are sampled at
  one cell (``space.interpolate``) and the chords integrated exactly.
* Every callback is timed and counted in :class:`CallbackStats` (the share of planning time spent in Python).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from ompl import base as ob

from stability_nav.planners.field import CostField


@dataclass
class CallbackStats:
    """Number of calls and seconds spent inside each Python callback."""

    calls: dict[str, int] = field(default_factory=dict)
    seconds: dict[str, float] = field(default_factory=dict)

    def add(self, name: str, dt: float) -> None:
        self.calls[name] = self.calls.get(name, 0) + 1
        self.seconds[name] = self.seconds.get(name, 0.0) + dt

    @property
    def total_s(self) -> float:
        return float(sum(self.seconds.values()))

    def to_dict(self) -> dict:
        return {"calls": dict(self.calls), "seconds": dict(self.seconds), "total_s": self.total_s}


class Geometry:
    """Maps OMPL states to the plane and integrates motions (R^2: exact straight segments)."""

    curved = False

    def __init__(self, cost_field: CostField, space) -> None:
        self.field = cost_field
        self.space = space

    @staticmethod
    def xy(s) -> tuple[float, float]:
        return s[0], s[1]

    def motion_points(self, s1, s2) -> np.ndarray:
        """(M, 2) polyline of the motion from s1 to s2."""
        return np.array([self.xy(s1), self.xy(s2)])

    def motion_cost(self, s1, s2) -> float:
        (x0, y0), (x1, y1) = self.xy(s1), self.xy(s2)
        return self.field.segment_cost(x0, y0, x1, y1)

    def motion_valid(self, s1, s2) -> bool:
        (x0, y0), (x1, y1) = self.xy(s1), self.xy(s2)
        return self.field.segment_valid(x0, y0, x1, y1)


class CurveGeometry(Geometry):
    """SE(2) with Dubins or Reeds-Shepp curves: the motion is sampled every cell along the curve."""

    curved = True

    def __init__(self, cost_field: CostField, space) -> None:
        super().__init__(cost_field, space)
        self._tmp = space.allocState()
        self._step = cost_field.resolution_m  # chords of one cell: sagitta <= r^2 / (8 R), 1.25 mm at 0.1 m, R 1 m

    @staticmethod
    def xy(s) -> tuple[float, float]:
        return s.getX(), s.getY()

    def motion_points(self, s1, s2) -> np.ndarray:
        return np.array(self._points(s1, s2))

    def _points(self, s1, s2) -> list[tuple[float, float]]:
        n = max(1, math.ceil(self.space.distance(s1, s2) / self._step))
        pts = [self.xy(s1)]
        for i in range(1, n):
            self.space.interpolate(s1, s2, i / n, self._tmp)
            pts.append(self.xy(self._tmp))
        pts.append(self.xy(s2))
        return pts

    def motion_cost(self, s1, s2) -> float:
        pts, cost, total = self._points(s1, s2), self.field.segment_cost, 0.0
        for (x0, y0), (x1, y1) in zip(pts[:-1], pts[1:], strict=True):
            total += cost(x0, y0, x1, y1)
            if total == math.inf:
                break
        return total

    def motion_valid(self, s1, s2) -> bool:
        return math.isfinite(self.motion_cost(s1, s2))


class StabilityObjective(ob.PathLengthOptimizationObjective):
    """Travel time plus weighted instability integral, scaled by the top speed (m "at top speed")."""

    def __init__(self, si, geometry: Geometry, stats: CallbackStats) -> None:
        super().__init__(si)
        self._geo = geometry
        self._stats = stats
        self._distance = geometry.space.distance

    def release(self) -> None:
        """Drop the references to other bound objects (C++ keeps this object alive; no cycles at exit)."""
        self._geo = self._distance = None

    def stateCost(self, s):  # noqa: N802 - OMPL's name
        t = time.perf_counter()
        c = ob.Cost(self._geo.field.density_at(*self._geo.xy(s)))
        self._stats.add("stateCost", time.perf_counter() - t)
        return c

    def motionCost(self, s1, s2):  # noqa: N802
        t = time.perf_counter()
        c = ob.Cost(self._geo.motion_cost(s1, s2))
        self._stats.add("motionCost", time.perf_counter() - t)
        return c

    def motionCostHeuristic(self, s1, s2):  # noqa: N802
        t = time.perf_counter()
        c = ob.Cost(self._distance(s1, s2))
        self._stats.add("motionCostHeuristic", time.perf_counter() - t)
        return c


class StabilityMotionValidator(ob.MotionValidator):
    """Valid iff the motion stays inside the map on traversable cells (exact for straight segments)."""

    def __init__(self, si, geometry: Geometry, stats: CallbackStats) -> None:
        super().__init__(si)
        self._geo = geometry
        self._stats = stats

    def release(self) -> None:
        """Drop the reference to the geometry (and through it the state space)."""
        self._geo = None

    def checkMotion(self, s1, s2, *last_valid):  # noqa: N802
        t = time.perf_counter()
        ok = self._geo.motion_valid(s1, s2)
        self._stats.add("checkMotion", time.perf_counter() - t)
        return ok


def make_validity_checker(geometry: Geometry, stats: CallbackStats):
    """State validity callback: inside the map and on a traversable cell."""
    point_valid, xy = geometry.field.point_valid, geometry.xy

    def is_valid(s) -> bool:
        t = time.perf_counter()
        ok = point_valid(*xy(s))
        stats.add("isValid", time.perf_counter() - t)
        return ok

    return is_valid
