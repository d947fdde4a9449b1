"""Regression metrics for stability scores and per-group tables (e.g. per terrain x speed).

MSE is the paper's primary metric (0.0074 on unseen grass). Metrics that are undefined for a group
(R^2 with constant labels, Spearman with fewer than 2 points or a constant input) are NaN.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Mapping, Sequence

import numpy as np
import scipy.stats

from stability_nav.errors import DatasetError


def _pair(y_true: np.ndarray, y_pred: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    t = np.asarray(y_true, np.float64).ravel()
    p = np.asarray(y_pred, np.float64).ravel()
    if t.shape != p.shape or t.size == 0:
        raise DatasetError(f"y_true and y_pred must be non-empty and equally long, found {t.shape!r} and {p.shape!r}.")
    return t, p


def mse(y_true: np.ndarray, y_pred: np.ndarray) -> float:
    """Mean squared error."""
    t, p = _pair(y_true, y_pred)
    return float(np.mean((t - p) ** 2))


def mae(y_true: np.ndarray, y_pred: np.ndarray) -> float:
    """Mean absolute error."""
    t, p = _pair(y_true, y_pred)
    return float(np.mean(np.abs(t - p)))


def r2(y_true: np.ndarray, y_pred: np.ndarray) -> float:
    """Coefficient of determination ``1 - SS_res / SS_tot`` (NaN when the labels are constant)."""
    t, p = _pair(y_true, y_pred)
    ss_tot = float(np.sum((t - t.mean()) ** 2))
    return float("nan") if ss_tot == 0.0 else 1.0 - float(np.sum((t - p) ** 2)) / ss_tot


def spearman(y_true: np.ndarray, y_pred: np.ndarray) -> float:
    """Spearman rank correlation (NaN with < 2 points or a constant input)."""
    t, p = _pair(y_true, y_pred)
    if t.size < 2 or np.ptp(t) == 0 or np.ptp(p) == 0:
        return float("nan")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return float(scipy.stats.spearmanr(t, p).statistic)


def bias(y_true: np.ndarray, y_pred: np.ndarray) -> float:
    """Mean signed error ``mean(pred - true)`` (> 0: instability overestimated)."""
    t, p = _pair(y_true, y_pred)
    return float(np.mean(p - t))


#: Metrics by name, in table column order.
METRICS: dict[str, Callable[[np.ndarray, np.ndarray], float]] = {
    "mse": mse,
    "mae": mae,
    "r2": r2,
    "spearman": spearman,
    "bias": bias,
}


def resample_runs(run_id: np.ndarray, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Bootstrap over whole recordings: windows of one run share its terrain and overlap, so runs are drawn.

    Args:
        run_id: (N,) recording of each window.
        n: Number of resamples.
        rng: The seeded generator every draw comes from.

    Returns:
        ``inverse`` (N,): each window's run index in ``0..R-1``, and ``draws`` (n, R): how often each run is
        drawn in each resample (R runs drawn with replacement). A per-window sum over one resample is
        ``draws @ np.bincount(inverse, weights=w, minlength=R)``.
    """
    runs, inverse = np.unique(np.asarray(run_id), return_inverse=True)
    draws = rng.multinomial(len(runs), np.full(len(runs), 1.0 / len(runs)), size=n)
    return inverse, draws


def regression_metrics(y_true: np.ndarray, y_pred: np.ndarray) -> dict[str, float]:
    """All of :data:`METRICS` plus ``n``, ``mean_true`` and ``mean_pred``."""
    t, p = _pair(y_true, y_pred)
    return {
        "n": int(t.size),
        **{k: f(t, p) for k, f in METRICS.items()},
        "mean_true": float(t.mean()),
        "mean_pred": float(p.mean()),
    }


def group_table(y_true: np.ndarray, y_pred: np.ndarray, groups: Mapping[str, Sequence]) -> list[dict]:
    """Metrics per combination of group labels, plus a final ``"all"`` row.

    Args:
        y_true: (N,) labels.
        y_pred: (N,) predictions.
        groups: Column name -> (N,) group label per sample, e.g. ``{"terrain": terrain, "speed": speed}``.

    Returns:
        Rows (dicts) sorted by group labels (numeric or lexicographic per column); each holds the group
        columns and :func:`regression_metrics`.
    """
    t, p = _pair(y_true, y_pred)
    cols = {k: np.asarray(v) for k, v in groups.items()}
    for name, col in cols.items():
        if col.shape != t.shape:
            raise DatasetError(f"Group column {name!r} has shape {col.shape!r}, expected {t.shape!r}.")
    uniques, codes = [], []
    for col in cols.values():
        u, inv = np.unique(col, return_inverse=True)
        uniques.append(u)
        codes.append(inv.ravel())
    dims = tuple(len(u) for u in uniques)
    combo = np.ravel_multi_index(codes, dims) if cols else np.zeros(t.size, np.int64)
    rows = []
    for code in np.unique(combo):
        mask = combo == code
        idx = np.unravel_index(code, dims) if cols else ()
        labels = {name: uniques[i][j].item() for i, (name, j) in enumerate(zip(cols, idx, strict=True))}
        rows.append({**labels, **regression_metrics(t[mask], p[mask])})
    rows.append({**{name: "all" for name in cols}, **regression_metrics(t, p)})
    return rows


def format_markdown(rows: Sequence[Mapping[str, object]], digits: int = 4) -> str:
    """Render rows (e.g. from :func:`group_table`) as a markdown table, floats to ``digits`` significant."""
    if not rows:
        return ""
    cols = list(rows[0])

    def cell(v: object) -> str:
        return f"{v:.{digits}g}" if isinstance(v, float) else str(v)

    lines = ["| " + " | ".join(cols) + " |", "|" + "|".join("---" for _ in cols) + "|"]
    lines += ["| " + " | ".join(cell(r.get(c, "")) for c in cols) + " |" for r in rows]
    return "\n".join(lines)
