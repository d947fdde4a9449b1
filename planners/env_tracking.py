"""A planned path driven in ``RoughTerrainNav-v0``: the planner as a controller of the env (reference, teacher).

:class:`PlannedPathController` plans on the cost map of the episode's map (its true classes and an instability
table: an oracle of the map, which no robot has) and tracks the path by pure pursuit
(:class:`~stability_nav.planners.closed_loop.PathTracker`), reading the simulator's true pose. It has SB3's
``predict(obs, deterministic)`` and the scripted controllers' ``action(obs)``, so it evaluates like a policy
(built on each map's env: ``evaluate_controller(None, kw, maps, policy_for_env=PlannedPathController)``) and
demonstrates like GoalSeeker (:func:`~stability_nav.rl.warm_start.collect_demonstrations`).

>>> env = RoughTerrainNavEnv(map_seed=1000)
>>> run_episode(env, PlannedPathController(env, threshold=0.3), seed=0)
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from stability_nav.envs.nav_env import RoughTerrainNavEnv
from stability_nav.errors import PlanningError
from stability_nav.planners.plan import PlannerConfig


def _default_planner() -> PlannerConfig:
    return PlannerConfig(planner="bitstar", time_limit_s=2.0, extra_time_s=30.0)


@dataclass
class PlannedPathController:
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
        self._tracker = None
        self._last_t = float("inf")
        self._map = None

    def _replan(self) -> None:
        from stability_nav.planners.closed_loop import PathTracker, TrackerConfig
        from stability_nav.planners.costmap import StabilityCostmap
        from stability_nav.planners.plan import plan
        from stability_nav.planners.table import provisional_table

        tmap = self.env.terrain_map
        cm = StabilityCostmap.from_terrain_map(tmap, provisional_table() if self.table is None else self.table)
        self.plan = plan(cm, tmap.start, tmap.goal, self.threshold, self.planner)
        if not self.plan.solved:
            raise PlanningError(f"No plan on map {tmap.seed}: {self.plan.status}.")
        cfg = TrackerConfig(control_hz=self.env.control_hz, robot=self.env.sim.robot)
        self._tracker = PathTracker(self.plan.waypoints, cfg)
        self._map = tmap

    def action(self, obs: np.ndarray) -> np.ndarray:
        """(2,) float32 action in [-1, 1]: the tracker's speed and yaw-rate commands over the robot's limits.
        ``obs`` is not read (the pose is the simulator's)."""
        sim = self.env.sim
        t = sim.time_s
        if self._tracker is None or t < self._last_t or self.env.terrain_map is not self._map:
            self._replan()
        self._last_t = t
        x, y = (float(c) for c in sim.position_m[:2])
        v = float(sim.body_velocity[0][0])
        v_cmd, w_cmd = self._tracker.command(x, y, sim.yaw_rad, v)
        robot = sim.robot
        a = np.array([v_cmd / robot.max_linear_speed_mps, w_cmd / robot.max_angular_speed_radps], np.float32)
        return np.clip(a, -1.0, 1.0)

    def predict(self, obs: np.ndarray, deterministic: bool = True):
        return self.action(obs), None


__all__ = ["PlannedPathController"]
