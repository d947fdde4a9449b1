"""Planning with the stability estimator: cost maps, OMPL planning and Nav2 exports.

================================  ===================================================================
module                            holds
================================  ===================================================================
``planners.costmap``              :class:`StabilityCostmap` (npz, validation, velocity limit)
``planners.table``                :class:`InstabilityTable` r(class, v), measured from the estimator
``planners.field``                :class:`CostField`: per-cell cost rates, exact segment integrals
``planners.objective``            OMPL objective, motion validator, state validity, callback stats
``planners.ompl_setup``           one OMPL problem (R^2, Dubins, Reeds-Shepp), solved and released
``planners.plan``                 :func:`plan`, :class:`PlannerConfig`, :class:`PlanResult`
``planners.reference``            grid-optimal Dijkstra reference
``planners.nav2``                 Nav2 costmap / speed-filter exports, plan figure
``planners.run``                  what ``stability-nav plan`` and ``costmap build`` do (``stability_nav.app.cli.plan``)
``planners.closed_loop``          :func:`drive_plan`: a plan driven in MuJoCo by a pure-pursuit tracker, measured
``planners.env_tracking``         :class:`PlannedPathController`: the planner as a controller of RoughTerrainNav-v0
================================  ===================================================================

Nothing is imported here, so ``import stability_nav.planners`` stays cheap (OMPL loads with ``plan``); the
package holds only :data:`DEFAULT_THRESHOLD`, which the command line reads at import.
"""

#: Instability threshold in (0, 1] of the velocity limit when a caller names none: a cell is not driven at a speed
#: whose predicted instability exceeds it (``plan``, ``stability-nav plan``, the demo).
DEFAULT_THRESHOLD = 0.3

__all__ = ["DEFAULT_THRESHOLD"]
