"""Error types of the planning layer (both are configuration errors a user can fix; the CLI prints them)."""

from __future__ import annotations

from stability_nav.errors import ConfigError


class CostmapError(ConfigError):
    """A cost map (file or array) or an instability table is invalid: shapes, ranges, speeds, classes."""


class PlanningError(ConfigError):
    """A planning request is invalid: start or goal outside the map or untraversable, bad threshold or planner."""
