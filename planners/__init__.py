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
================================  ===================================================================

Nothing is imported here, so ``import stability_nav.planners`` stays cheap (OMPL loads with ``plan``).
"""
