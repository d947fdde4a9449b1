"""The front of constant-speed references: measured instability against time to goal, and how far a point lies below.

A scripted controller at a constant fraction of the top speed gives one point (time to goal, measured C3) per
speed. Both are to be small, so the front is made of the points no other point beats in both (the faster
points' C3 must be higher), joined by straight lines: C3 as a piecewise linear, non-increasing function of the
time to goal. A policy that lies below it at its own time to goal is better than driving at a constant speed.

>>> front = speed_front(time_s=[7.6, 10.7, 20.6], c3=[0.19, 0.06, 0.01])
>>> front.at(9.0), front.below(9.0, 0.08)     # the front's C3 at 9 s, and the point's fraction below it
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from stability_nav.errors import ConfigError


@dataclass(frozen=True)
class SpeedFront:
    """The front's corner points.

    Attributes:
        time_s: (K,) times to goal (s), increasing.
        c3: (K,) measured C3 at them, decreasing (K = 1: a single point).
    """

    time_s: np.ndarray
    c3: np.ndarray

    def at(self, time_s: float | Sequence[float] | np.ndarray) -> np.ndarray:
        """The front's C3 at ``time_s`` (scalar or (N,)), linear between corners.

        Faster than the fastest corner it is that corner's C3 (a conservative bound: the front can only be higher
        there); slower than the slowest corner it is NaN (the references cannot say how low it would go).
        """
        t = np.asarray(time_s, np.float64)
        return np.interp(t, self.time_s, self.c3, left=self.c3[0], right=np.nan)

    def below(
        self, time_s: float | Sequence[float] | np.ndarray, c3: float | Sequence[float] | np.ndarray
    ) -> np.ndarray:
        """By what fraction of the front's C3 each point lies below it: ``(front(t) - c3) / front(t)``.

        Positive below the front (0.25: a quarter less C3 than constant speeds give at that time), negative above
        it; NaN where the front is undefined (:meth:`at`), zero, or the point is not finite.
        """
        front = self.at(time_s)
        c = np.asarray(c3, np.float64)
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(front > 0, (front - c) / front, np.nan)


def speed_front(time_s: Sequence[float] | np.ndarray, c3: Sequence[float] | np.ndarray) -> SpeedFront:
    """The front of constant-speed points (:class:`SpeedFront`) from their times to goal and measured C3.

    Points with a non-finite value (a reference that never reached the goal: NaN or None) are left out; a point
    that another beats in both (as fast or faster and no more C3, one of them strictly) is not on the front.

    Args:
        time_s: (K,) time to goal of each point (s).
        c3: (K,) measured C3 of each point.

    Raises:
        ConfigError: The two have different lengths, or no point has both values finite.
    """
    t = np.array([np.nan if v is None else v for v in np.ravel(np.asarray(time_s, object))], np.float64)
    c = np.array([np.nan if v is None else v for v in np.ravel(np.asarray(c3, object))], np.float64)
    if t.shape != c.shape:
        raise ConfigError(f"time_s and c3 must have one value per point, got {t.size} and {c.size}.")
    ok = np.isfinite(t) & np.isfinite(c)
    if not ok.any():
        raise ConfigError("No point has a finite time to goal and C3; the front needs at least one.")
    t, c = t[ok], c[ok]
    order = np.lexsort((c, t))  # by time, ties by C3
    t, c = t[order], c[order]
    best_before = np.minimum.accumulate(np.concatenate([[np.inf], c[:-1]]))
    keep = c < best_before  # lower C3 than every faster (or equally fast, listed first) point
    return SpeedFront(time_s=t[keep], c3=c[keep])


__all__ = ["SpeedFront", "speed_front"]
