"""Ground-truth statistics of a dataset: the paper's Table I and its per-terrain ground-truth figure.

Table I has one row per ``<terrain>_<commanded speed>`` with the number of windows (the paper's "dataframes") and the
mean, sample standard deviation (``ddof=1``, as ``pandas.DataFrame.describe``; NaN for a single window), min, 25th
percentile, median, 75th percentile and max of the normalised ground truth ``y`` (numpy's default linear
percentile interpolation). Rows are ordered by terrain (the paper's classes first, in
:data:`~stability_nav.terrain.TERRAIN_NAMES` order, then others alphabetically) and then by speed.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from stability_nav.errors import ConfigError, DatasetError
from stability_nav.estimator.labels.dataset import Dataset
from stability_nav.io.atomic import atomic_open
from stability_nav.terrain import TERRAIN_NAMES

#: Column headers of Table I, in order.
TABLE1_COLUMNS: tuple[str, ...] = (
    "Terrain_Velocity",
    "# windows",
    "Mean",
    "Std dev",
    "Min",
    "25%ile",
    "median",
    "75%ile",
    "Max",
)


@dataclass(frozen=True)
class StatsRow:
    """One row of Table I (statistics of ``y`` over the frames of one terrain and commanded speed)."""

    terrain: str
    speed: float
    n: int
    mean: float
    std: float
    min: float
    q25: float
    median: float
    q75: float
    max: float

    @property
    def name(self) -> str:
        """``<terrain>_<speed>``, e.g. ``dirt_1.5``."""
        return f"{self.terrain}_{self.speed:.1f}"

    def values(self) -> tuple[float, ...]:
        """The seven statistics in column order (mean .. max)."""
        return (self.mean, self.std, self.min, self.q25, self.median, self.q75, self.max)


def check_normalised(data: Dataset, tol: float = 1e-6) -> None:
    """Raise DatasetError unless every label ``y = C3 / C3_max`` lies in [0, 1] (within ``tol``)."""
    y = np.asarray(data.y, np.float64)
    lo, hi = float(np.nanmin(y, initial=0.0)), float(np.nanmax(y, initial=0.0))
    if lo < -tol or hi > 1 + tol:
        raise DatasetError(
            f"Dataset labels y = C3 / C3_max lie in [{lo:.4g}, {hi:.4g}], {'above 1' if hi > 1 + tol else 'below 0'}: "
            "they must lie in [0, 1] (C3_max is the largest C3); rebuild the dataset with `stability-nav dataset`."
        )


def terrain_order(names: Sequence[str]) -> list[str]:
    """Paper classes first (roughness order), then any others alphabetically."""
    known = [t for t in TERRAIN_NAMES if t in set(names)]
    return known + sorted(set(names) - set(known))


def _row(terrain: str, speed: float, y: np.ndarray) -> StatsRow:
    q25, med, q75 = np.percentile(y, [25, 50, 75])
    std = float(np.std(y, ddof=1)) if y.size > 1 else float("nan")
    return StatsRow(
        terrain,
        float(speed),
        int(y.size),
        float(y.mean()),
        std,
        float(y.min()),
        float(q25),
        float(med),
        float(q75),
        float(y.max()),
    )


def table1(data: Dataset) -> list[StatsRow]:
    """Ground-truth statistics per terrain and commanded speed (paper Table I).

    Raises:
        DatasetError: the dataset is empty or not normalised (``y`` NaN).
    """
    if len(data) == 0:
        raise DatasetError("Cannot compute Table I of an empty dataset; build it from recordings first.")
    if not np.isfinite(data.y).all():
        raise DatasetError("Dataset y is not normalised (NaN); build it with build_dataset or call with_c3_max.")
    check_normalised(data)
    rows = []
    y = data.y.astype(np.float64)
    for terrain in terrain_order(data.terrains):  # loop over groups, not frames
        in_t = data.terrain == terrain
        for speed in np.unique(data.speed[in_t]):
            rows.append(_row(terrain, speed, y[in_t & (data.speed == speed)]))
    return rows


def _cells(row: StatsRow, digits: int) -> list[str]:
    return [row.name, str(row.n)] + [f"{v:.{digits}f}" for v in row.values()]


def _sections(rows: Sequence[StatsRow], test_terrains: Sequence[str]) -> list[tuple[str | None, list[StatsRow]]]:
    if not test_terrains:
        return [(None, list(rows))]
    train = [r for r in rows if r.terrain not in test_terrains]
    test = [r for r in rows if r.terrain in test_terrains]
    return [(title, part) for title, part in (("Training Data", train), ("Test Data (unseen terrain)", test)) if part]


def _fmt_markdown(rows: Sequence[StatsRow], test_terrains: Sequence[str], digits: int) -> str:
    lines = ["| " + " | ".join(TABLE1_COLUMNS) + " |", "|" + "|".join(["---"] + ["---:"] * 8) + "|"]
    for title, part in _sections(rows, test_terrains):
        if title:
            lines.append(f"| **{title}** |" + " |" * 8)
        lines += ["| " + " | ".join(_cells(r, digits)) + " |" for r in part]
    return "\n".join(lines) + "\n"


def _fmt_text(rows: Sequence[StatsRow], test_terrains: Sequence[str], digits: int) -> str:
    table = [list(TABLE1_COLUMNS)] + [_cells(r, digits) for r in rows]
    widths = [max(len(r[i]) for r in table) for i in range(len(TABLE1_COLUMNS))]

    def fmt(cells: list[str]) -> str:
        return "  ".join([cells[0].ljust(widths[0])] + [c.rjust(w) for c, w in zip(cells[1:], widths[1:], strict=True)])

    rule = "-" * len(fmt(table[0]))
    lines = [fmt(table[0]), rule]
    for title, part in _sections(rows, test_terrains):
        if title:
            lines += [title, rule]
        lines += [fmt(_cells(r, digits)) for r in part]
    return "\n".join(lines) + "\n"


_FORMATTERS: dict[str, Callable[[Sequence[StatsRow], Sequence[str], int], str]] = {
    "markdown": _fmt_markdown,
    "text": _fmt_text,
}


def format_table1(
    rows: Sequence[StatsRow], fmt: str = "markdown", *, test_terrains: Sequence[str] = (), digits: int = 6
) -> str:
    """Render Table I.

    Args:
        rows: Output of :func:`table1`.
        fmt: ``"markdown"`` or ``"text"``.
        test_terrains: When given, rows are split into "Training Data" and "Test Data (unseen terrain)"
            sections as in the paper.
        digits: Decimals of the statistics.
    """
    if fmt not in _FORMATTERS:
        raise ConfigError(f"Unknown table format {fmt!r}; valid: {', '.join(_FORMATTERS)}.")
    return _FORMATTERS[fmt](rows, test_terrains, digits)


def _panel(ax, data: Dataset, terrain: str) -> None:
    """Ground truth of one terrain's frames, sorted by commanded speed (stable: time order within a speed)."""
    idx = np.flatnonzero(data.terrain == terrain)
    idx = idx[np.argsort(data.speed[idx], kind="stable")]
    x = np.arange(idx.size)
    for speed in np.unique(data.speed[idx]):
        sel = data.speed[idx] == speed
        ax.scatter(x[sel], data.y[idx][sel], s=6, label=f"{speed:g} m/s")
    ax.set_title(terrain)
    ax.set_xlabel("window (sorted by input velocity)")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_ylim(-0.05, 1.05)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper left")


def plot_ground_truth(data: Dataset, path: str | Path, *, dpi: int = 120) -> Path:
    """PNG of the normalised ground truth per window, one panel per terrain (paper Fig. "Normalized
    Ground Truth values for each terrain class"), written atomically.

    Args:
        data: Normalised dataset.
        path: Output ``.png``.
        dpi: Resolution.

    Returns:
        The path written.
    """
    if len(data) == 0 or not np.isfinite(data.y).all():
        raise DatasetError("Cannot plot the ground truth of an empty or unnormalised dataset; build it first.")
    terrains = terrain_order(data.terrains)
    fig = Figure(figsize=(3.2 * len(terrains), 3.0), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, len(terrains), sharey=True, squeeze=False)[0]
    for ax, terrain in zip(axes, terrains, strict=True):
        _panel(ax, data, terrain)
    axes[0].set_ylabel("normalised ground truth (C3 / C3_max)")
    path = Path(path)
    with atomic_open(path) as fh:
        fig.savefig(fh, format="png", dpi=dpi)
    return path
