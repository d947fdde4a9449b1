"""A planned path driven in ``RoughTerrainNav-v0``: the planner as a controller of the env (reference, teacher).

Two controllers, both tracking their path by pure pursuit
(:class:`~stability_nav.planners.closed_loop.PathTracker`) from the simulator's true pose:

- :class:`PlannedPathController` plans once per episode, with OMPL, on the cost map of the episode's map (its true
  classes and an instability table: an oracle of the map, which no robot has);
- :class:`SensedPlanController` replans as it drives, on what the env's range sensor has sensed so far
  (``terrain_obs="sensed"``) through a near-to-far model, unsensed ground at a prior: what a robot can plan on.

Both have SB3's ``predict(obs, deterministic)`` and the scripted controllers' ``action(obs)``, so they evaluate like
a policy (built on each map's env: ``evaluate_controller(None, kw, maps, policy_for_env=PlannedPathController)``)
and demonstrate like GoalSeeker (:func:`~stability_nav.rl.warm_start.collect_demonstrations`).

>>> env = RoughTerrainNavEnv(map_seed=1000)
>>> run_episode(env, PlannedPathController(env, threshold=0.3), seed=0)
>>> env = RoughTerrainNavEnv(map_seed=1000, terrain_obs="sensed")
>>> run_episode(env, SensedPlanController(env, load_near2far("experiments/rl/near2far/near2far.pt")), seed=0)
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from stability_nav.envs.nav_env import RoughTerrainNavEnv
from stability_nav.errors import ConfigError, PlanningError
from stability_nav.planners.plan import PlannerConfig


def _default_planner() -> PlannerConfig:
    return PlannerConfig(planner="bitstar", time_limit_s=2.0, extra_time_s=30.0)


class _EnvTracker:
    """The part both controllers share: a new episode's detection, the tracker's command as the env's action."""

    env: RoughTerrainNavEnv

    def _start(self) -> None:
        self._tracker = None
        self._last_t = math.inf
        self._map = None

    def _new_episode(self) -> bool:
        """Whether this call starts an episode (simulated time went back, or the map changed); updates the clock."""
        t = self.env.sim.time_s
        new = self._tracker is None or t < self._last_t or self.env.terrain_map is not self._map
        self._last_t = t
        return new

    def _track(self, waypoints: np.ndarray) -> None:
        from stability_nav.planners.closed_loop import PathTracker, TrackerConfig

        cfg = TrackerConfig(control_hz=self.env.control_hz, robot=self.env.sim.robot)
        self._tracker = PathTracker(waypoints, cfg)
        self._map = self.env.terrain_map

    def _command(self) -> np.ndarray:
        """(2,) float32 action in [-1, 1]: the tracker's speed and yaw-rate commands over the robot's limits."""
        sim = self.env.sim
        x, y = (float(c) for c in sim.position_m[:2])
        v = float(sim.body_velocity[0][0])
        v_cmd, w_cmd = self._tracker.command(x, y, sim.yaw_rad, v)
        robot = sim.robot
        a = np.array([v_cmd / robot.max_linear_speed_mps, w_cmd / robot.max_angular_speed_radps], np.float32)
        return np.clip(a, -1.0, 1.0)

    def predict(self, obs: np.ndarray, deterministic: bool = True):
        return self.action(obs), None


@dataclass
class PlannedPathController(_EnvTracker):
    """Plan on the episode's map, then track the plan: the env's action from the simulator's true pose.

    The plan is made on the first call of each episode (a new episode is one whose simulated time went back, or
    whose map changed), from the map's start to its goal, on
    :meth:`~stability_nav.planners.costmap.StabilityCostmap.from_terrain_map` of the map with ``table``.

    Attributes:
        env: The env it drives (its map, pose and robot limits are read; not the observation).
        threshold: The planner's velocity-limit threshold in (0, 1].
        table: The instability table (None: the shipped provisional table).
        planner: Planner settings (default BIT* on R^2, 2 s plus up to 30 s until solved).
        plan: The current episode's :class:`~stability_nav.planners.plan.PlanResult` (None before the first).
    """

    env: RoughTerrainNavEnv
    threshold: float = 0.3
    table: object | None = None
    planner: PlannerConfig = field(default_factory=_default_planner)
    plan: object | None = None

    def __post_init__(self) -> None:
        self._start()

    def _replan(self) -> None:
        from stability_nav.planners.costmap import StabilityCostmap
        from stability_nav.planners.plan import plan
        from stability_nav.planners.table import provisional_table

        tmap = self.env.terrain_map
        cm = StabilityCostmap.from_terrain_map(tmap, provisional_table() if self.table is None else self.table)
        self.plan = plan(cm, tmap.start, tmap.goal, self.threshold, self.planner)
        if not self.plan.solved:
            raise PlanningError(f"No plan on map {tmap.seed}: {self.plan.status}.")
        self._track(self.plan.waypoints)

    def action(self, obs: np.ndarray) -> np.ndarray:
        """(2,) float32 action in [-1, 1]: the tracker's speed and yaw-rate commands over the robot's limits.
        ``obs`` is not read (the pose is the simulator's)."""
        if self._new_episode():
            self._replan()
        return self._command()


@dataclass
class SensedPlanController(_EnvTracker):
    """Receding-horizon planning on what the robot has sensed: the near-to-far map of the episode's elevation.

    At an episode's first call and then every ``replan_period_s`` of simulated time, the env's elevation map so far
    (:meth:`~stability_nav.envs.nav_env.RoughTerrainNavEnv.sensed_elevation`: the range sensor's hits since the
    reset) goes through the near-to-far ``model``
    (:func:`~stability_nav.planners.run.predicted_costmap`, the instability at each of its speed levels); cells it
    has no prediction for (unsensed, or too little of their patch sensed) take ``prior``, the instability expected of
    ground of unknown kind. On that map, the grid-optimal path (Dijkstra, 16-connected,
    :func:`~stability_nav.planners.reference.grid_optimal_path`) of the planner's objective (travel time at each
    cell's velocity limit under ``threshold``, times ``1 + weight x`` its instability) runs from the robot's position
    to the goal, and is tracked until the next replan. No cell is untraversable: ground predicted above
    ``threshold`` even at the lowest speed level is driven at that level, at the threshold's cost (the robot must
    always have a path, also from inside rough ground). With ``switch_margin`` > 0 a replan keeps the rest of the
    current path (from the robot's projection on it to the goal, re-timed on the new map) unless the new path's
    objective is lower by more than that fraction: a route chosen on a map that grows with every second of sensing
    otherwise flips between near-equal detours as cells are sensed, and turns with every flip. Nothing here reads
    the map's true classes or heights; the pose is the simulator's, as for :class:`PlannedPathController`.

    Attributes:
        env: The env it drives, with ``terrain_obs="sensed"``.
        model: A :class:`~stability_nav.estimator.near2far.model.Near2FarModel` at the env's sensed-map cell size.
        prior: Instability of unsensed ground at each of the model's speed levels, in [0, 1]; None: the mean label
            per level of the model's training pairs, as its checkpoint records it (``label_level_means``).
        threshold: Velocity-limit threshold in (0, 1].
        weight: Weight of the instability against travel time (the planner's ``weight``, >= 0).
        replan_period_s: Simulated time between replans (s, > 0).
        switch_margin: The fraction by which a new path must beat the rest of the current one to replace it
            (>= 0; 0: every replan takes the new path).
        plans: Replans of the current episode.
        switches: Replans of the current episode that took the new path (the first plan counts).
        path: The current path, (N, 2) m (None before the first plan).
    """

    env: RoughTerrainNavEnv
    model: object
    prior: Sequence[float] | None = None
    threshold: float = 0.1
    weight: float = 1.0
    replan_period_s: float = 1.0
    switch_margin: float = 0.0
    plans: int = 0
    switches: int = 0
    path: np.ndarray | None = None

    def __post_init__(self) -> None:
        from stability_nav.planners.costmap import check_threshold

        levels = tuple(self.model.spec.speed_levels_mps)
        if self.prior is None:
            self.prior = self.model.unknown_prior()
            if self.prior is None:
                raise ConfigError(
                    "SensedPlanController: the near-to-far checkpoint records no mean label per speed level "
                    "(label_level_means; a model trained before it was recorded); pass prior=(...) per level."
                )
        prior = np.asarray(self.prior, np.float64)
        if prior.shape != (len(levels),) or not np.all(np.isfinite(prior)) or np.any((prior < 0) | (prior > 1)):
            raise ConfigError(
                f"SensedPlanController.prior must hold one instability in [0, 1] per speed level of the model "
                f"({len(levels)}: {', '.join(f'{v:g}' for v in levels)} m/s), got {list(np.ravel(prior))}."
            )
        self.threshold = check_threshold(self.threshold)
        if not (math.isfinite(self.weight) and self.weight >= 0):
            raise ConfigError(f"SensedPlanController.weight must be a finite number >= 0, got {self.weight!r}.")
        if not (math.isfinite(self.replan_period_s) and self.replan_period_s > 0):
            raise ConfigError(f"SensedPlanController.replan_period_s must be > 0 s, got {self.replan_period_s!r}.")
        if not (math.isfinite(self.switch_margin) and self.switch_margin >= 0):
            raise ConfigError(f"SensedPlanController.switch_margin must be >= 0, got {self.switch_margin!r}.")
        if self.env.terrain_obs != "sensed":
            raise ConfigError("SensedPlanController needs the env's sensed observation: terrain_obs='sensed'.")
        self._prior = prior
        self._next_plan_s = -math.inf
        self._start()

    def costmap(self):
        """The cost map the next plan is made on: the model's prediction over the sensed elevation, the prior where
        it has none, every level's instability at least the lowest level's cap (see the class docstring)."""
        from stability_nav.planners.costmap import StabilityCostmap
        from stability_nav.planners.run import predicted_costmap

        elevation = self.env.sensed_elevation()
        if elevation is None:
            raise ConfigError("SensedPlanController needs the env's sensed observation: terrain_obs='sensed'.")
        cm = predicted_costmap(self.model, elevation)
        inst = np.where(np.isfinite(cm.instability), cm.instability, self._prior[:, None, None])
        inst[0] = np.minimum(inst[0], self.threshold)
        return StabilityCostmap(cm.speeds_mps, inst.astype(np.float32), cm.resolution_m, cm.origin_m)

    def _replan(self) -> None:
        from stability_nav.planners.field import CostField
        from stability_nav.planners.plan import PlannerConfig, result_from_path
        from stability_nav.planners.reference import grid_optimal_path

        sim, tmap = self.env.sim, self.env.terrain_map
        cf = CostField.from_costmap(self.costmap(), self.threshold, self.weight)
        here = np.asarray(sim.position_m[:2], np.float64)
        if not cf.inside(*here):
            raise PlanningError(
                f"No sensed plan on map {tmap.seed}: the robot at ({here[0]:.2f}, {here[1]:.2f}) m is off the map."
            )
        found = grid_optimal_path(cf, here, np.asarray(tmap.goal[:2], np.float64))
        if not math.isfinite(found.cost):  # every cell is traversable, so only a goal off the map gets here
            raise PlanningError(f"No sensed plan on map {tmap.seed} from ({here[0]:.2f}, {here[1]:.2f}) m.")
        xy, rest = found.xy, self._rest_of_path(here)
        if rest is not None:
            if cf.polyline_cost(rest) <= (1.0 + self.switch_margin) * found.cost:
                xy = rest
        res = result_from_path(xy, cf, PlannerConfig(weight=self.weight, robot=sim.robot))
        self.switches += xy is found.xy
        self.path = xy
        self.plans += 1
        self._track(res["waypoints"])

    def _rest_of_path(self, here: np.ndarray) -> np.ndarray | None:
        """(M, 2) m: the robot's position, then the current path's points ahead of its progress (None: no current
        path this episode, no margin, or none of it left ahead)."""
        if self.switch_margin <= 0 or self.plans == 0:
            return None
        tracker = self._tracker
        tracker.project(*here)
        ahead = tracker.xy[tracker.s > tracker.progress_m + 1e-6]
        return None if len(ahead) == 0 else np.vstack([here, ahead])

    def action(self, obs: np.ndarray) -> np.ndarray:
        """(2,) float32 action in [-1, 1]: the tracker's speed and yaw-rate commands over the robot's limits.
        ``obs`` is not read (the plan reads the env's sensed elevation, the pose is the simulator's)."""
        t = self.env.sim.time_s
        if self._new_episode():
            self.plans, self.switches, self._next_plan_s = 0, 0, -math.inf
        if t >= self._next_plan_s:
            self._replan()
            self._next_plan_s = t + self.replan_period_s
        return self._command()


__all__ = ["PlannedPathController", "SensedPlanController"]
