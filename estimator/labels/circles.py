"""The concentric circles of the paper's Algorithm 1 and the count of those a marker centre jumped (CC).

Shared by the paper's C3 (:mod:`stability_nav.estimator.labels.c3`) and the steering-compensated C3
(:mod:`stability_nav.estimator.labels.compensation`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stability_nav.errors import ConfigError

#: Centre jumps are rounded to this many decimals (px) before being compared with the radii.
DIST_DECIMALS = 9


@dataclass(frozen=True)
class CircleSpec:
    """The concentric circles of Algorithm 1.

    Attributes:
        n: Number of circles (paper: 20).
        r_min: Radius of the innermost circle (px; paper: 2).
        r_max: Radius of the outermost circle (px; paper: 40). Radii are ``linspace(r_min, r_max, n)``.
    """

    n: int = 20
    r_min: float = 2.0
    r_max: float = 40.0

    def __post_init__(self) -> None:
        if int(self.n) != self.n or self.n < 1:
            raise ConfigError(f"Circle count {self.n!r} must be a positive integer (paper: 20).")
        if not (0.0 < self.r_min <= self.r_max and np.isfinite(self.r_max)):
            raise ConfigError(
                f"Circle radii r_min={self.r_min!r}, r_max={self.r_max!r} px must satisfy 0 < r_min <= r_max "
                "(paper: 2 and 40)."
            )
        if self.n > 1 and self.r_min == self.r_max:
            raise ConfigError(f"{self.n!r} circles need r_min < r_max, got both {self.r_min!r} px.")

    def radii(self) -> np.ndarray:
        """(n,) float64 circle radii (px), increasing."""
        return np.linspace(float(self.r_min), float(self.r_max), int(self.n))


def circles_crossed_many(prev_uv: np.ndarray, cur_uv: np.ndarray, spec: CircleSpec | None = None) -> np.ndarray:
    """Vectorised CC: circles around each previous centre that the current centre lies strictly beyond.

    Args:
        prev_uv: (N, 2) previous-frame centres (px); NaN rows for missing detections.
        cur_uv: (N, 2) current-frame centres (px); NaN rows for missing detections.
        spec: The circles; the paper's 20 circles of 2..40 px when None.

    Returns:
        (N,) float64 counts in ``0 .. spec.n``; NaN where either centre is missing.
    """
    spec = spec if spec is not None else CircleSpec()
    delta = np.asarray(cur_uv, np.float64) - np.asarray(prev_uv, np.float64)
    # Rounded to 1e-9 px so float noise (e.g. from shifting every centre) cannot flip a count at a circle.
    dist = np.round(np.hypot(delta[..., 0], delta[..., 1]), DIST_DECIMALS)
    # searchsorted(side="left") = number of radii strictly below dist (a centre on a circle does not count).
    cc = np.searchsorted(spec.radii(), dist, side="left").astype(np.float64)
    cc[~np.isfinite(dist)] = np.nan
    return cc


__all__ = ["DIST_DECIMALS", "CircleSpec", "circles_crossed_many"]
