"""Outlier windows (paper Sec. IV-C): boot-up, stationary periods and alignment with the marker.

Outliers (paper: "boot-up, stationary periods, or when the robot is aligning with the ArUco marker") are
flagged by :func:`find_outliers` with the rules of :class:`OutlierConfig`; it returns a mask and per-rule
counts, it never drops silently.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Callable

import numpy as np

from stability_nav.errors import ConfigError
from stability_nav.estimator.labels.windows import Windows


@dataclass(frozen=True)
class OutlierConfig:
    """Outlier rules (paper Sec. IV-C). Set a threshold to ``None`` to disable its rule.

    Attributes:
        boot_s: ``"boot"``: windows starting less than this many seconds after the first IMU sample.
        min_speed_mps: ``"stationary"``: windows whose mean planar speed ``|v|`` is below this (m/s).
        max_yaw_rate_radps: ``"alignment"``: windows whose ``|mean gyro_z|`` exceeds this (rad/s).
        max_heading_change_rad: ``"alignment"``: windows whose heading changes by more than this (rad)
            from first to last sample.
    """

    boot_s: float | None = 1.0
    min_speed_mps: float | None = 0.2
    max_yaw_rate_radps: float | None = 0.25
    max_heading_change_rad: float | None = 0.3

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if value is not None and not value >= 0:
                raise ConfigError(f"OutlierConfig.{f.name} must be >= 0 or None, got {value!r}.")


@dataclass(frozen=True)
class OutlierReport:
    """Result of :func:`find_outliers`.

    Attributes:
        keep: (N,) bool, True for windows no rule flags.
        counts: Windows each rule flags (``"boot"``, ``"stationary"``, ``"alignment"``); a window may be
            flagged by several rules, so the counts may sum to more than ``n_dropped``.
    """

    keep: np.ndarray
    counts: dict[str, int]

    @property
    def n_total(self) -> int:
        return int(self.keep.size)

    @property
    def n_kept(self) -> int:
        return int(self.keep.sum())

    @property
    def n_dropped(self) -> int:
        return self.n_total - self.n_kept

    def summary(self) -> str:
        """One line: ``kept 12/20 (boot 2, stationary 6, alignment 1)``."""
        rules = ", ".join(f"{k} {v}" for k, v in self.counts.items())
        return f"kept {self.n_kept}/{self.n_total} ({rules})"


def _rule_boot(w: Windows, cfg: OutlierConfig) -> np.ndarray:
    if cfg.boot_s is None:
        return np.zeros(len(w), bool)
    return (w.t_start_ns - w.imu_t0_ns).astype(np.float64) * 1e-9 < cfg.boot_s


def _rule_stationary(w: Windows, cfg: OutlierConfig) -> np.ndarray:
    if cfg.min_speed_mps is None:
        return np.zeros(len(w), bool)
    return w.speed_abs < cfg.min_speed_mps


def _rule_alignment(w: Windows, cfg: OutlierConfig) -> np.ndarray:
    flag = np.zeros(len(w), bool)
    if cfg.max_yaw_rate_radps is not None:
        flag |= np.abs(w.yaw_rate) > cfg.max_yaw_rate_radps
    if cfg.max_heading_change_rad is not None:
        flag |= np.abs(w.heading_change) > cfg.max_heading_change_rad
    return flag


#: Outlier rules by name, applied in this order.
OUTLIER_RULES: dict[str, Callable[[Windows, OutlierConfig], np.ndarray]] = {
    "boot": _rule_boot,
    "stationary": _rule_stationary,
    "alignment": _rule_alignment,
}


def find_outliers(windows: Windows, cfg: OutlierConfig | None = None) -> OutlierReport:
    """Flag boot-up, stationary and alignment windows (rules of :class:`OutlierConfig`).

    Args:
        windows: Windows of one recording.
        cfg: Thresholds (default :class:`OutlierConfig`).

    Returns:
        The keep mask (N,) and the number of windows each rule flags.
    """
    cfg = cfg or OutlierConfig()
    flags = {name: rule(windows, cfg) for name, rule in OUTLIER_RULES.items()}
    drop = np.logical_or.reduce(list(flags.values())) if len(windows) else np.zeros(0, bool)
    return OutlierReport(keep=~drop, counts={k: int(v.sum()) for k, v in flags.items()})
