"""Checked ranges and memory budgets: the one way a numeric setting or a work size is validated.

Every numeric command-line option and library argument with a meaning in physical or computer units has a
documented closed range ``[lo, hi]`` and is checked with :func:`check_range` before any work starts: the
value must be a real, finite number (not complex, NaN or inf; integral where ``integer``) inside the range.
Work whose memory grows with a setting (resampling to a rate, a grid over a distance) is estimated first and
refused with the estimate by :func:`check_allocation` when it exceeds :data:`MEMORY_BUDGET_BYTES`, before anything
is allocated.

The CLI declares an option's range once with :func:`stability_nav.app.cli.options.ranged` (a typer callback that
calls :func:`check_range` with the option's name), so the message names ``--epochs``; the library checks the
same bounds (the constants live beside the setting) with its own argument name.
"""

from __future__ import annotations

import math
import numbers
from typing import NamedTuple

from stability_nav.errors import ConfigError

#: Largest memory (bytes) one piece of work may ask for before it is refused up front (4 GB).
MEMORY_BUDGET_BYTES: int = 4 * 10**9

#: The largest seed (numpy's ``default_rng`` and torch take seeds in [0, 2**32 - 1] here).
SEED_MAX: int = 2**32 - 1

#: Longest planning budget (s) of one request (``--time-limit``, ``--extra-time``): one hour.
PLAN_TIME_MAX_S: float = 3600.0

#: Worker processes any command may start.
JOBS_MAX: int = 256


def _fmt(x: float) -> str:
    return f"{x:g}" if isinstance(x, float) else str(x)


def check_range(
    name: str,
    value: object,
    lo: float,
    hi: float,
    unit: str = "",
    *,
    integer: bool = False,
    error: type[Exception] = ConfigError,
) -> float | int:
    """Return ``value`` (as int when ``integer``, else float) if it is a real finite number in ``[lo, hi]``.

    Args:
        name: What the value is, as the caller knows it (``"--epochs"``, ``"TrainConfig.epochs"``).
        value: The value to check (Python or numpy number).
        lo, hi: Inclusive bounds.
        unit: Unit for the message (``"m"``, ``"Hz"``), or ``""``.
        integer: The value must be a whole number.
        error: Exception type (a StabilityNavError that is a ValueError).

    Raises:
        error: Not a number, complex, NaN/inf, not whole (with ``integer``) or outside ``[lo, hi]``.
    """
    span = f"[{_fmt(lo)}, {_fmt(hi)}]{' ' + unit if unit else ''}"
    if isinstance(value, bool) or not isinstance(value, numbers.Number):
        raise error(f"{name} = {value!r} is not a number; pass a number in {span}.")
    if isinstance(value, numbers.Complex) and not isinstance(value, numbers.Real):
        raise error(f"{name} = {value!r} is complex; pass a real number in {span}.")
    x = float(value) if not isinstance(value, numbers.Integral) else int(value)
    if isinstance(x, float) and not math.isfinite(x):
        raise error(f"{name} = {value!r} is not a finite number; pass a number in {span}.")
    if integer and not float(x).is_integer():
        raise error(f"{name} = {value!r} is not a whole number; pass an integer in {span}.")
    if not lo <= x <= hi:
        raise error(f"{name} = {value!r} is out of range {span}; pass a value in that range.")
    return int(x) if integer else float(x)


def check_seed(name: str, value: object, error: type[Exception] = ConfigError) -> int:
    """``value`` as an int if it is a whole-number type (Python or numpy int, not bool or float) in
    ``[0, SEED_MAX]``, the range every generator of the package (numpy, torch) and every file that records a
    seed (int64) can hold.

    Raises:
        error: A float, a bool, a non-number, a negative seed or one above :data:`SEED_MAX`; the range is named.
    """
    span = f"[0, {SEED_MAX}]"
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise error(f"{name} = {value!r} is not an integer seed; pass a whole number in {span}.")
    if not 0 <= int(value) <= SEED_MAX:
        raise error(f"{name} = {value!r} is out of range {span}; pass a seed in that range.")
    return int(value)


def format_bytes(n_bytes: float) -> str:
    """``n_bytes`` in decimal units with three significant digits: ``"512 kB"``, ``"4 GB"``, ``"466 TB"``."""
    units = ("B", "kB", "MB", "GB", "TB", "PB", "EB")
    x, k = float(n_bytes), 0
    while abs(x) >= 1000 and k < len(units) - 1:
        x, k = x / 1000, k + 1
    return f"{x:.3g} {units[k]}"


def check_allocation(what: str, n_bytes: float, hint: str, budget: int = MEMORY_BUDGET_BYTES) -> None:
    """Refuse an allocation estimated to need more than ``budget`` bytes, before it is made.

    The one size check of the package: every size-bearing setting (map side by resolution, footprint by
    resolution, patch cells, heightfield samples, the arrays an npz file declares) is turned into a byte
    estimate and passed here first.

    Args:
        what: What would be allocated, with the settings that size it (``"A 20000 x 20000 terrain map (2000 m
            at 0.1 m cells)"``).
        n_bytes: The estimate (bytes); NaN or inf count as too large.
        hint: A fix that exists (``"use a coarser --resolution"``).
        budget: The budget (bytes), :data:`MEMORY_BUDGET_BYTES` by default.

    Raises:
        ConfigError: ``n_bytes > budget``, with the estimate, the budget and the hint in one line.
    """
    if not n_bytes <= budget:  # NaN too
        raise ConfigError(
            f"{what} would need about {format_bytes(n_bytes)} of memory, above the {format_bytes(budget)} budget; "
            f"{hint}."
        )



class Range(NamedTuple):
    """An inclusive range ``[lo, hi]`` of a setting, its unit and whether it is a whole number."""

    lo: float
    hi: float
    unit: str = ""
    integer: bool = False

    @property
    def text(self) -> str:
        """``[1, 100000]`` or ``[1, 100] m``, for help texts and the README."""
        return f"[{_fmt(self.lo)}, {_fmt(self.hi)}]{' ' + self.unit if self.unit else ''}"


#: The documented range of every numeric setting, by name (CLI option and library argument alike).
RANGES: dict[str, Range] = {
    "seed": Range(0, SEED_MAX, integer=True),
    "jobs": Range(1, JOBS_MAX, integer=True),
    "threads": Range(1, 256, integer=True),
    "runs": Range(1, 1000, integer=True),
    "marker_distance": Range(1.0, 100.0, "m"),
    "exposure_ms": Range(0.0, 16.7, "ms"),
    "marker_size": Range(0.01, 10.0, "m"),
    "marker_id": Range(0, 1023, integer=True),
    "speed": Range(0.01, 20.0, "m/s"),
    "stride": Range(1, 720_000, "samples", integer=True),
    "coverage_min": Range(0.0, 1.0),
    "epochs": Range(1, 100_000, integer=True),
    "batch_size": Range(1, 65_536, integer=True),
    "lr": Range(1e-15, 1.0),
    "weight_decay": Range(0.0, 1.0),
    "val_fraction": Range(0.01, 0.99),
    "time_shift_copies": Range(1, 64, integer=True),
    "clip_percentile": Range(50.0, 100.0, "%"),
    "rate_hz": Range(1.0, 100_000.0, "Hz"),
    "plan_time_s": Range(1e-6, PLAN_TIME_MAX_S, "s"),
    "plan_extra_time_s": Range(0.0, PLAN_TIME_MAX_S, "s"),
    "drive_s": Range(1.0, 36_000.0, "s"),
    "lookahead_m": Range(0.0, 100.0, "m"),
    "patch_cells": Range(3, 255, "cells", integer=True),
}


def check_setting(name: str, value: object, key: str, error: type[Exception] = ConfigError) -> float | int:
    """:func:`check_range` with the documented range ``RANGES[key]``; ``name`` is how the caller calls it."""
    lo, hi, unit, integer = RANGES[key]
    return check_range(name, value, lo, hi, unit, integer=integer, error=error)
