"""Velocity-limited planning with OMPL over a stability cost map.

>>> cm = StabilityCostmap.load("costmap.npz")
>>> res = plan(cm, start=(2, 15), goal=(28, 14), threshold=0.3, config=PlannerConfig(time_limit_s=2))
>>> res.solved, res.time_s, res.waypoints[:3]        # waypoints: (N, 4) x, y, yaw, speed_limit

The planner minimises ``v_top * (travel time at the velocity limit + weight * integral of r dt)``
(:mod:`stability_nav.planners.field`). The result adds a velocity profile that respects the robot's acceleration
limit (``RobotParams.max_linear_accel_mps2``): it starts and ends at rest, never exceeds the cell limits, and
gives the expected time. An unreachable goal (start and goal in different traversable regions, or no solution
within the time budget) gives ``solved=False``; bad requests raise :class:`PlanningError`.
"""

from __future__ import annotations

import gc
import math
from dataclasses import asdict, dataclass, field

import numpy as np
from scipy import ndimage

from stability_nav.errors import PlanningError
from stability_nav.limits import check_setting
from stability_nav.planners import DEFAULT_THRESHOLD
from stability_nav.planners.costmap import StabilityCostmap, UnknownPolicy, check_threshold
from stability_nav.planners.field import CostField
from stability_nav.robot import RobotParams

#: Planner names accepted by :class:`PlannerConfig` (OMPL geometric planners bound in OMPL 2.x).
#: Left out: PRM* (its roadmap thread calls the Python callbacks without the GIL and deadlocks), AORRTC ("Invalid
#: goal" with a single goal state in OMPL 2.0.1), FMT* / BFMT* (not anytime: a fixed sample count that Python-side
#: motion costs do not reach within typical budgets).
PLANNERS: tuple[str, ...] = ("auto", "bitstar", "informed_rrtstar", "rrtstar", "sorrtstar")
STATE_SPACES: tuple[str, ...] = ("r2", "dubins", "reeds_shepp")


@dataclass(frozen=True)
class PlannerConfig:
    """How to plan.

    Attributes:
        planner: One of :data:`PLANNERS`; ``"auto"`` is BIT* on ``r2`` and Informed RRT* on the SE(2) spaces.
            BIT* runs without graph pruning (:func:`~stability_nav.planners.ompl_setup.new_planner`), which is
            also what lets it plan on Dubins and Reeds-Shepp spaces: pruned, it crashes there in OMPL 2.0.1.
        time_limit_s: Planning time budget (s) in [1e-6, 3600]; optimising planners use all of it.
        extra_time_s: Further time (s, in [0, 3600]) the planner searches on, keeping its tree, when
            ``time_limit_s`` ends without an exact solution; it stops at the first exact solution. 0 returns what
            ``time_limit_s`` found.
        state_space: ``"r2"`` (position only), ``"dubins"`` (forward only) or ``"reeds_shepp"`` (forward and back).
        turning_radius_m: Minimum turning radius of the SE(2) spaces (m).
        weight: Weight of the instability integral against travel time (s per instability-second).
        unknown: Policy for unknown cost-map cells (see :mod:`stability_nav.planners.costmap`).
        simplify: Shorten the path with OMPL's PathSimplifier (validated; the raw path is kept otherwise).
        simplify_time_s: Time budget of the simplifier (s).
        waypoint_spacing_m: Spacing of the output waypoints along the path (m).
        robot: Robot limits (acceleration for the velocity profile).
        verbose: Let OMPL print its information messages.
    """

    planner: str = "auto"
    time_limit_s: float = 2.0
    extra_time_s: float = 0.0
    state_space: str = "r2"
    turning_radius_m: float = 1.0
    weight: float = 1.0
    unknown: UnknownPolicy = "untraversable"
    simplify: bool = True
    simplify_time_s: float = 0.5
    waypoint_spacing_m: float = 0.5
    robot: RobotParams = field(default_factory=RobotParams)
    verbose: bool = False

    def __post_init__(self) -> None:
        if self.planner not in PLANNERS:
            raise PlanningError(f"Unknown planner {self.planner!r}; choose one of {', '.join(PLANNERS)}.")
        if self.state_space not in STATE_SPACES:
            raise PlanningError(f"Unknown state space {self.state_space!r}; choose one of {', '.join(STATE_SPACES)}.")
        if self.planner == "auto":
            object.__setattr__(self, "planner", "bitstar" if self.state_space == "r2" else "informed_rrtstar")
        floats = ("time_limit_s", "extra_time_s", "turning_radius_m", "simplify_time_s", "waypoint_spacing_m", "weight")
        for name in floats:
            value = getattr(self, name)
            if isinstance(value, int) and not isinstance(value, bool):
                object.__setattr__(self, name, float(value))  # OMPL's solve() takes a double, not an int
        check_setting("PlannerConfig.time_limit_s", self.time_limit_s, "plan_time_s", error=PlanningError)
        check_setting("PlannerConfig.extra_time_s", self.extra_time_s, "plan_extra_time_s", error=PlanningError)
        checks = {
            "time_limit_s": self.time_limit_s > 0,
            "turning_radius_m": self.turning_radius_m > 0,
            "extra_time_s": self.extra_time_s >= 0,
            "simplify_time_s": self.simplify_time_s >= 0,
            "waypoint_spacing_m": self.waypoint_spacing_m > 0,
        }
        for name, ok in checks.items():
            if not (ok and math.isfinite(getattr(self, name))):
                raise PlanningError(
                    f"PlannerConfig.{name} must be a finite positive number, got {getattr(self, name)!r}."
                )


@dataclass
class PlanResult:
    """A planned path.

    Attributes:
        solved: An exact solution was found.
        planner: Planner name.
        status: OMPL's status, or why nothing was planned.
        waypoints: (N, 4) rows x (m), y (m), yaw (rad), speed_limit (m/s): the limit until the next waypoint.
        velocity_mps: (N,) speed of the acceleration-limited profile at each waypoint (m/s).
        time_s: Expected travel time along the profile (s).
        time_at_limit_s: Travel time at the cell limits, ignoring acceleration (what the planner optimised).
        length_m: Path length (m).
        instability_integral: Integral of the predicted instability at the limit over the profile's time (s).
        cost: Objective value (m at top speed); inf if unsolved.
        planning_time_s: Wall time of the planner's solve (s).
        callbacks: Calls and seconds per Python callback (see ``CallbackStats``).
        threshold, weight, state_space: The request.
    """

    solved: bool
    planner: str
    status: str
    waypoints: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    velocity_mps: np.ndarray = field(default_factory=lambda: np.zeros(0))
    time_s: float = math.inf
    time_at_limit_s: float = math.inf
    length_m: float = 0.0
    instability_integral: float = 0.0
    cost: float = math.inf
    planning_time_s: float = 0.0
    callbacks: dict = field(default_factory=dict)
    threshold: float = math.nan
    weight: float = math.nan
    state_space: str = "r2"

    def to_json_dict(self) -> dict:
        """The ``plan.json`` content (finite numbers or null)."""
        d = asdict(self)
        d["waypoints"] = np.round(self.waypoints, 6).tolist()
        d["velocity_mps"] = np.round(self.velocity_mps, 6).tolist()
        for k in ("time_s", "time_at_limit_s", "cost"):
            d[k] = d[k] if math.isfinite(d[k]) else None
        return d


def parse_pose(value, what: str) -> tuple[float, float, float | None]:
    """``(x, y, yaw or None)`` from a sequence or a ``"x,y[,yaw]"`` string (m, m, rad)."""
    if isinstance(value, str):
        value = [p for p in value.replace(" ", "").split(",") if p]
    try:
        vals = [float(v) for v in value]
    except (TypeError, ValueError) as err:
        raise PlanningError(f"{what} must be x,y[,yaw] numbers (m, m, rad), got {value!r}.") from err
    if len(vals) not in (2, 3) or not all(math.isfinite(v) for v in vals):
        raise PlanningError(f"{what} must be 2 or 3 finite numbers x,y[,yaw] (m, m, rad), got {value!r}.")
    return vals[0], vals[1], (vals[2] if len(vals) == 3 else None)


def _check_endpoint(cf: CostField, costmap: StabilityCostmap, pose, what: str) -> None:
    x, y, _ = pose
    if not cf.inside(x, y):
        raise PlanningError(f"{what} ({x:g}, {y:g}) m lies outside the cost map ({costmap._extent_text()}).")
    if not cf.point_valid(x, y):
        row, col = costmap.cell(x, y)
        lowest = float(costmap.instability[0, row, col])
        detail = "unknown cell" if math.isnan(lowest) else f"instability {lowest:.3f} at {costmap.speeds_mps[0]:g} m/s"
        raise PlanningError(
            f"{what} ({x:g}, {y:g}) m is on an untraversable cell ({detail}, threshold {cf.threshold:g}); "
            "move it, raise the threshold or change the unknown-cell policy."
        )


def check_speed_levels(costmap: StabilityCostmap, robot: RobotParams) -> None:
    """Refuse a cost map whose speed levels exceed what the robot can drive (``robot.max_linear_speed_mps``).

    Raises:
        PlanningError: The top speed level lies above the robot's top speed (the plan's profile would follow it).
    """
    top = robot.max_linear_speed_mps
    above = [float(v) for v in costmap.speeds_mps if v > top * (1 + 1e-9)]
    if above:
        raise PlanningError(
            f"Cost map speed levels {above} m/s exceed the robot's top speed {top:g} m/s "
            f"(RobotParams.max_linear_speed_mps of {robot.name!r}); build the cost map with levels up to {top:g} m/s."
        )


def _check_distinct(start, goal) -> None:
    if math.hypot(goal[0] - start[0], goal[1] - start[1]) < 1e-9:
        raise PlanningError(
            f"Start and goal are the same point ({start[0]:g}, {start[1]:g}) m; there is nothing to plan: "
            "give a goal elsewhere."
        )


def _connected(cf: CostField, start, goal) -> bool:
    """Start and goal cells in the same 8-connected traversable region."""
    labels, _ = ndimage.label(cf.traversable, structure=np.ones((3, 3), bool))
    (u0, v0), (u1, v1) = cf.to_grid(start[0], start[1]), cf.to_grid(goal[0], goal[1])
    return labels[int(v0), int(u0)] == labels[int(v1), int(u1)]


def plan(
    costmap: StabilityCostmap, start, goal, threshold: float = DEFAULT_THRESHOLD, config: PlannerConfig | None = None
) -> PlanResult:
    """Plan a velocity-limited path from ``start`` to ``goal`` (``(x, y[, yaw])`` in m, m, rad).

    Raises:
        PlanningError: start or goal outside the map or untraversable, start and goal at the same point, speed
            levels above the robot's top speed, threshold outside (0, 1], bad config.
    """
    cfg = config or PlannerConfig()
    thr = check_threshold(threshold)
    start, goal = parse_pose(start, "Start"), parse_pose(goal, "Goal")
    _check_distinct(start, goal)
    check_speed_levels(costmap, cfg.robot)
    cf = CostField.from_costmap(costmap, thr, cfg.weight, cfg.unknown)
    _check_endpoint(cf, costmap, start, "Start")
    _check_endpoint(cf, costmap, goal, "Goal")
    base = {"planner": cfg.planner, "threshold": thr, "weight": cfg.weight, "state_space": cfg.state_space}
    if not _connected(cf, start, goal):
        return PlanResult(solved=False, status="unreachable: no traversable connection from start to goal", **base)
    from stability_nav.planners.ompl_setup import solve

    out = solve(cf, start, goal, cfg)
    if not out.solved:
        return PlanResult(
            solved=False, status=out.status, planning_time_s=out.planning_time_s, callbacks=out.callbacks, **base
        )
    goal_yaw = goal[2]
    res = result_from_path(out.xy, cf, cfg, yaw=out.yaw, goal_yaw=goal_yaw)
    res.update(status=out.status, planning_time_s=out.planning_time_s, callbacks=out.callbacks)
    gc.collect()
    return PlanResult(solved=True, **base, **res)


def velocity_profile(lengths: np.ndarray, limits: np.ndarray, accel: float) -> tuple[np.ndarray, np.ndarray]:
    """Acceleration-limited speed over consecutive pieces, from rest to rest.

    Args:
        lengths: (P,) piece lengths (m).
        limits: (P,) speed limit inside each piece (m/s), > 0.
        accel: Acceleration and deceleration limit (m/s^2).

    Returns:
        ``(node_speed, piece_time)``: (P + 1,) speed at the piece boundaries (m/s) and (P,) time in each piece (s).
    """
    p = len(lengths)
    node_lim = np.empty(p + 1)
    node_lim[0] = node_lim[-1] = 0.0
    node_lim[1:-1] = np.minimum(limits[:-1], limits[1:])
    v = node_lim.copy()
    for i in range(p):  # forward: accelerate at most `accel`
        v[i + 1] = min(v[i + 1], math.sqrt(v[i] ** 2 + 2 * accel * lengths[i]))
    for i in range(p - 1, -1, -1):  # backward: decelerate at most `accel`
        v[i] = min(v[i], math.sqrt(v[i + 1] ** 2 + 2 * accel * lengths[i]))
    va, vb, cap = v[:-1], v[1:], limits
    d_acc = np.maximum(cap**2 - va**2, 0) / (2 * accel)
    d_dec = np.maximum(cap**2 - vb**2, 0) / (2 * accel)
    cruise = d_acc + d_dec <= lengths
    with np.errstate(divide="ignore", invalid="ignore"):
        t_cruise = (cap - va) / accel + (cap - vb) / accel + (lengths - d_acc - d_dec) / cap
        peak = np.sqrt(np.maximum((2 * accel * lengths + va**2 + vb**2) / 2, 0))
        t_peak = (peak - va) / accel + (peak - vb) / accel
    return v, np.where(cruise, t_cruise, t_peak)


def _densify(xy: np.ndarray, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Points every ``spacing`` m along a polyline (its vertices kept) and their arc lengths."""
    seg = np.hypot(*np.diff(xy, axis=0).T)
    pts, s_out = [xy[:1]], [np.zeros(1)]
    s0 = np.concatenate([[0.0], np.cumsum(seg)])
    for i, L in enumerate(seg):
        n = max(1, math.ceil(L / spacing))
        t = np.arange(1, n + 1) / n
        pts.append(xy[i] + t[:, None] * (xy[i + 1] - xy[i]))
        s_out.append(s0[i] + t * L)
    return np.concatenate(pts), np.concatenate(s_out)


def result_from_path(xy: np.ndarray, cf: CostField, cfg: PlannerConfig, yaw=None, goal_yaw=None) -> dict:
    """Waypoints, profile and totals of a path given as an (N, 2) polyline (dense for curved spaces)."""
    lengths, limits, inst, _ = cf.polyline_pieces(xy)
    s_nodes = np.concatenate([[0.0], np.cumsum(lengths)])
    if yaw is None:  # straight segments: points every `spacing`, heading of the next segment
        wp, s_wp = _densify(xy, cfg.waypoint_spacing_m)
        d = np.diff(wp, axis=0)
        heading = np.arctan2(d[:, 1], d[:, 0])
        last = goal_yaw if goal_yaw is not None else (heading[-1] if len(heading) else 0.0)
        yaw = np.append(heading, last)
    else:  # dense curve samples with their yaw: keep one every `spacing`
        s_all = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])
        keep = np.unique(
            np.append(np.searchsorted(s_all, np.arange(0.0, s_all[-1], cfg.waypoint_spacing_m)), len(xy) - 1)
        )
        wp, s_wp, yaw = xy[keep], s_all[keep], np.asarray(yaw)[keep]
    # split the cell pieces at the waypoints, so every sub-piece lies in one cell and one waypoint segment; a
    # waypoint's limit is the lowest cell limit until the next waypoint, and the profile honours it from the
    # waypoint on (a follower that caps its speed at the waypoint's limit can drive it)
    s_wp = np.clip(s_wp, 0.0, s_nodes[-1])
    s_wp[-1] = s_nodes[-1]  # the last waypoint is the path's end (arc lengths differ by rounding)
    j = np.clip(np.searchsorted(s_wp, s_nodes), 1, len(s_wp) - 1) if len(s_wp) > 1 else np.zeros(len(s_nodes), int)
    gap = np.minimum(np.abs(s_nodes - s_wp[j]), np.abs(s_nodes - s_wp[j - 1]))
    cuts = np.unique(np.concatenate([s_nodes[gap > 1e-9], s_wp]))  # no sliver pieces next to a waypoint
    sub_len = np.diff(cuts)
    mid = 0.5 * (cuts[:-1] + cuts[1:])
    cell = np.clip(np.searchsorted(s_nodes, mid, side="right") - 1, 0, len(limits) - 1)
    seg = np.clip(np.searchsorted(s_wp, mid, side="right") - 1, 0, len(s_wp) - 1)
    seg_lim = np.full(len(s_wp), np.inf)
    np.minimum.at(seg_lim, seg, limits[cell])
    last_cell = np.clip(np.searchsorted(s_nodes, s_wp, side="right") - 1, 0, len(limits) - 1)
    seg_lim = np.where(np.isfinite(seg_lim), seg_lim, limits[last_cell])  # waypoints with no length after them
    node_v, piece_t = velocity_profile(sub_len, seg_lim[seg], cfg.robot.max_linear_accel_mps2)
    return {
        "waypoints": np.column_stack([wp, yaw, seg_lim]),
        "velocity_mps": np.interp(s_wp, cuts, node_v),
        "time_s": float(piece_t.sum()),
        "time_at_limit_s": float(np.sum(lengths / limits)),
        "length_m": float(lengths.sum()),
        "instability_integral": float(np.sum(inst[cell] * piece_t)),
        "cost": float(np.sum(lengths * cf.v_top / limits * (1 + cf.weight * inst))),
    }
