"""Build and run one OMPL problem over a CostField (R^2, Dubins or Reeds-Shepp), then free the bindings.

Every OMPL object lives inside :func:`problem` and is released (planner cleared, references dropped, garbage
collected) before it returns, so nanobind's "leaked instances" report at interpreter exit stays silent.
"""

from __future__ import annotations

import gc
import math
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np
from ompl import base as ob
from ompl import geometric as og
from ompl import util as ou

from stability_nav.planners.field import CostField
from stability_nav.planners.objective import (
    CallbackStats,
    CurveGeometry,
    Geometry,
    StabilityMotionValidator,
    StabilityObjective,
    make_validity_checker,
)

_PLANNER_CLASSES = {
    "bitstar": og.BITstar,
    "informed_rrtstar": og.InformedRRTstar,
    "rrtstar": og.RRTstar,
    "sorrtstar": og.SORRTstar,
}


@dataclass
class SolveOutput:
    solved: bool
    status: str
    xy: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    yaw: np.ndarray | None = None
    planning_time_s: float = 0.0
    callbacks: dict = field(default_factory=dict)


@dataclass
class Problem:
    """The live OMPL objects of one problem (valid only inside :func:`problem`)."""

    space: object
    si: object
    pdef: object
    objective: object
    geometry: Geometry
    stats: CallbackStats
    keep: list = field(default_factory=list)

    def make_planner(self, name: str):
        planner = new_planner(self.si, name)
        planner.setProblemDefinition(self.pdef)
        planner.setup()
        return planner


def new_planner(si, name: str):
    """A configured OMPL planner of :data:`_PLANNER_CLASSES` on ``si`` (no problem definition set)."""
    planner = _PLANNER_CLASSES[name](si)
    if name == "bitstar":
        # BIT*'s graph pruning can disconnect a vertex of the current best path; publishSolution() then follows a
        # null parent and the process dies with SIGSEGV (ompl/ompl#1317, still in 2.0.1: 5 crashes in about 600
        # plans of tests/planners' block map at 0.3 s, none in 2200 without pruning). On a Dubins space pruned BIT*
        # crashes in its first plan of that map; unpruned it solved 150 of 150 there, and 150 of 150 on Reeds-Shepp.
        # Unpruned BIT* keeps its samples, so it stays asymptotically optimal; only its nearest-neighbour look-ups
        # grow.
        planner.setPruning(False)
    return planner


def _space(cf: CostField, kind: str, turning_radius_m: float):
    space = {
        "r2": lambda: ob.RealVectorStateSpace(2),
        "dubins": lambda: ob.DubinsStateSpace(turning_radius_m),
        "reeds_shepp": lambda: ob.ReedsSheppStateSpace(turning_radius_m),
    }[kind]()
    h, w = cf.shape
    (x0, y0), r = cf.origin_m, cf.resolution_m
    bounds = ob.RealVectorBounds(2)
    bounds.setLow(0, x0)
    bounds.setLow(1, y0)
    bounds.setHigh(0, x0 + w * r - 1e-9)
    bounds.setHigh(1, y0 + h * r - 1e-9)
    space.setBounds(bounds)
    return space, bounds


def _state(space, kind: str, pose, default_yaw: float):
    s = space.allocState()
    if kind == "r2":
        s[0], s[1] = pose[0], pose[1]
    else:
        s.setX(pose[0])
        s.setY(pose[1])
        s.setYaw(default_yaw if pose[2] is None else pose[2])
    return s


@contextmanager
def problem(cf: CostField, start, goal, state_space: str = "r2", turning_radius_m: float = 1.0) -> Iterator[Problem]:
    """An OMPL problem over the field; all bindings are released on exit."""
    space, bounds = _space(cf, state_space, turning_radius_m)
    si = ob.SpaceInformation(space)
    stats = CallbackStats()
    geo = CurveGeometry(cf, space) if state_space != "r2" else Geometry(cf, space)
    checker = make_validity_checker(geo, stats)
    si.setStateValidityChecker(checker)
    mv = StabilityMotionValidator(si, geo, stats)
    si.setMotionValidator(mv)
    si.setup()
    heading = math.atan2(goal[1] - start[1], goal[0] - start[0])
    s0, s1 = _state(space, state_space, start, heading), _state(space, state_space, goal, heading)
    pdef = ob.ProblemDefinition(si)
    pdef.setStartAndGoalStates(s0, s1)
    obj = StabilityObjective(si, geo, stats)
    pdef.setOptimizationObjective(obj)
    prob = Problem(space, si, pdef, obj, geo, stats, keep=[bounds, checker, mv, s0, s1])
    try:
        yield prob
    finally:
        pdef.clearSolutionPaths()
        obj.release()  # the C++ side may outlive this block (e.g. in ompl.tools.Benchmark): break the cycles
        mv.release()
        del prob, obj, pdef, mv, checker, si, s0, s1, geo, bounds, space
        gc.collect()


def _path_arrays(path, geo: Geometry, curved: bool) -> tuple[np.ndarray, np.ndarray | None]:
    """Path vertices as (N, 2) xy (and yaw for SE(2); curves densified to half a cell)."""
    if curved:
        length = path.length()
        path.interpolate(max(path.getStateCount(), int(math.ceil(length / (0.5 * geo.field.resolution_m))) + 1))
    states = [path.getState(i) for i in range(path.getStateCount())]
    xy = np.array([geo.xy(s) for s in states])
    yaw = np.array([s.getYaw() for s in states]) if curved else None
    return xy, yaw


def _path_cost(path, geo: Geometry) -> float:
    """Objective of a path (inf if any motion is invalid), from the same integrals as the planner."""
    n = path.getStateCount()
    total = 0.0
    for i in range(n - 1):
        s1, s2 = path.getState(i), path.getState(i + 1)
        if not geo.motion_valid(s1, s2):
            return math.inf
        total += geo.motion_cost(s1, s2)
    return total


def _simplified(prob: Problem, path, time_s: float):
    """A simplified copy of the path if it is valid and not more expensive; else None."""
    candidate = og.PathGeometric(path)
    simplifier = og.PathSimplifier(prob.si, prob.pdef.getGoal(), prob.objective)
    simplifier.simplify(candidate, time_s)
    before, after = _path_cost(path, prob.geometry), _path_cost(candidate, prob.geometry)
    ok = math.isfinite(after) and after <= before + 1e-9
    del simplifier
    return candidate if ok else None


#: Length of each further solve() call while :attr:`PlannerConfig.extra_time_s` runs (s).
EXTRA_SLICE_S = 0.25


def solve(cf: CostField, start, goal, cfg) -> SolveOutput:
    """Plan with ``cfg`` (a :class:`~stability_nav.planners.plan.PlannerConfig`); returns plain numpy output."""
    ou.setLogLevel(ou.LOG_INFO if cfg.verbose else ou.LOG_WARN)
    with problem(cf, start, goal, cfg.state_space, cfg.turning_radius_m) as prob:
        planner = prob.make_planner(cfg.planner)
        t0 = time.perf_counter()
        status = planner.solve(cfg.time_limit_s)
        # The tree is kept between solve() calls: search on in short slices until an exact solution or the extra
        # budget ends (RRT* hands its path to the problem definition only when solve() returns, so an
        # exact-solution termination condition would never fire inside one long call).
        extra_end = time.perf_counter() + cfg.extra_time_s
        while not prob.pdef.hasExactSolution() and (left := extra_end - time.perf_counter()) > 0:
            status = planner.solve(min(left, EXTRA_SLICE_S))
        elapsed = time.perf_counter() - t0
        exact = bool(prob.pdef.hasExactSolution()) and str(status) == "Exact solution"
        out = SolveOutput(exact, str(status), planning_time_s=elapsed, callbacks=prob.stats.to_dict())
        if exact:
            path = prob.pdef.getSolutionPath()
            if cfg.simplify:
                path = _simplified(prob, path, cfg.simplify_time_s) or path
            out.xy, out.yaw = _path_arrays(og.PathGeometric(path), prob.geometry, prob.geometry.curved)
            del path
            lengths, _, _, valid = cf.polyline_pieces(out.xy)
            if not (valid and lengths.sum() > 0):
                out.solved, out.status = False, f"{out.status}, but the planner returned no usable path"
        planner.clear()
        del planner
    return out
