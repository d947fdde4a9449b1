"""The paper's Table I (real Scout 2.0 field trials) as reference data, and the comparisons against it.

:data:`PAPER_TABLE1` holds, per ``<terrain>_<speed>`` cell, the paper's number of windows, mean and 75th
percentile of the normalised ground truth, :data:`PAPER_TABLE1_SD` its standard deviations ("dirt+rocks" is
``dirt_rocks``). A dataset's cells (:func:`cells`) are compared with them by:

- :func:`compare`: the markdown page of the paper reproduction's "Table I against the paper" (per cell n, mean
  with a 95 % interval, the paper's mean with its interval, the ratio, the 75th percentiles; Spearman between the
  cell means, the cells within a factor of 2, growth with speed, the orderings the paper's table holds);
- :func:`run_bootstrap_intervals`: each cell mean's interval, resampling whole runs;
- :func:`paper_interval`: the paper's mean +- z standard errors;
- :func:`paper_sized_means`: the cell means at the paper's sample size, each draw divided by its own largest C3.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.stats import spearmanr

from stability_nav.estimator.labels.dataset import Dataset, load_dataset
from stability_nav.estimator.labels.stats import table1
from stability_nav.estimator.regression_metrics import resample_runs

#: The paper's Table I: terrain_speed -> (#windows, mean, 75th percentile). "dirt+rocks" is dirt_rocks.
PAPER_TABLE1: dict[str, tuple[int, float, float]] = {
    "pavement_0.5": (123, 0.000253, 0.0),
    "pavement_1.0": (82, 0.000548, 0.0),
    "pavement_1.5": (115, 0.006886, 0.0),
    "grass_0.5": (181, 0.000904, 0.0),
    "grass_1.0": (91, 0.053647, 0.076191),
    "grass_1.5": (175, 0.130626, 0.192160),
    "dirt_0.5": (241, 0.015030, 0.0),
    "dirt_1.0": (116, 0.109996, 0.147032),
    "dirt_1.5": (106, 0.238046, 0.336529),
    "dirt_rocks_0.5": (357, 0.032166, 0.0),
    "dirt_rocks_1.0": (166, 0.215782, 0.353867),
    "dirt_rocks_1.5": (47, 0.338978, 0.545717),
}
#: The paper's Table I standard deviation per terrain_speed.
PAPER_TABLE1_SD: dict[str, float] = {
    "pavement_0.5": 0.001719,
    "pavement_1.0": 0.004274,
    "pavement_1.5": 0.025879,
    "grass_0.5": 0.004865,
    "grass_1.0": 0.056334,
    "grass_1.5": 0.145167,
    "dirt_0.5": 0.051415,
    "dirt_1.0": 0.148408,
    "dirt_1.5": 0.245232,
    "dirt_rocks_0.5": 0.093634,
    "dirt_rocks_1.0": 0.238787,
    "dirt_rocks_1.5": 0.288741,
}
TERRAINS = ("pavement", "grass", "dirt", "dirt_rocks")
SPEEDS = ("0.5", "1.0", "1.5")


def _orderings(means: dict[str, float]) -> list[str]:
    lines = []
    for t in TERRAINS:
        vals = [means[f"{t}_{s}"] for s in SPEEDS]
        lines.append(
            f"- {t}: mean rises with speed: {'yes' if vals == sorted(vals) else 'no'} "
            f"({' < '.join(f'{v:.4f}' for v in vals)})"
        )
    for s in SPEEDS:
        vals = [means[f"{t}_{s}"] for t in TERRAINS]
        lines.append(f"- {s} m/s: pavement <= grass <= dirt <= dirt_rocks: {'yes' if vals == sorted(vals) else 'no'}")
    return lines


def _scale_note(rows: dict, fast: list[str]) -> str:
    """How much of the gap is the one number every cell is divided by (C3_max, the single largest window)."""
    moving = [k for k in fast if not k.startswith("pavement")]  # pavement is ~0 in both: no scale to fit
    ratios = np.array([rows[k].mean / PAPER_TABLE1[k][1] for k in moving])
    g = float(np.exp(np.log(ratios).mean()))
    within = sum(0.5 <= rows[k].mean / PAPER_TABLE1[k][1] / g <= 2 for k in fast)
    top = sorted((r.max for r in rows.values()), reverse=True)
    return (
        f"Scale: every cell is divided by C3_max, the single largest window's C3; the second-largest cell maximum "
        f"here is {top[1]:.2f} (the paper's cells reach 0.97-1.00 three times). The non-pavement 1.0/1.5 m/s means "
        f"are {g:.2f}x the paper's on geometric average; on a scale {1 / g:.2f}x this one, {within} of {len(fast)} "
        "would be within a factor of 2 (a diagnostic, not the criterion)."
    )


def _speed_note(means: dict[str, float]) -> str:
    """Scale-free: how much each terrain's mean grows from 0.5 to 1.0 and 1.5 m/s, here and in the paper."""
    parts = []
    for terrain in ("grass", "dirt", "dirt_rocks"):
        keys = [f"{terrain}_{v}" for v in ("0.5", "1.0", "1.5")]
        if all(k in means and means[k] > 0 for k in keys):
            sim = [means[k] / means[keys[0]] for k in keys[1:]]
            paper = [PAPER_TABLE1[k][1] / PAPER_TABLE1[keys[0]][1] for k in keys[1:]]
            parts.append(f"{terrain} {sim[0]:.1f}x / {sim[1]:.1f}x (paper {paper[0]:.1f}x / {paper[1]:.1f}x)")
    return (
        "Growth with speed (mean at 1.0 and 1.5 m/s over the mean at 0.5 m/s, independent of C3_max): "
        + "; ".join(parts)
        + ". The paper's 0.5 m/s cells are mostly zero (75th percentile 0), the simulated ones are not."
    )


def cells(data: Dataset) -> dict[str, np.ndarray]:
    """``terrain_speed -> window indices`` of every cell of the paper's Table I that the dataset has."""
    cells = {}
    for k in PAPER_TABLE1:
        terrain, speed = k.rsplit("_", 1)
        idx = np.flatnonzero((data.terrain == terrain) & np.isclose(data.speed, float(speed)))
        if idx.size:
            cells[k] = idx
    return cells


def paper_sized_means(data, draws: int = 1000, seed: int = 0) -> dict[str, np.ndarray]:
    """Table I's means at the paper's sample size: ``terrain_speed -> (draws,)`` cell means.

    Each draw takes, without replacement, as many windows from every cell as the paper's Table I has (all of a
    cell when it has fewer) and divides by the largest C3 of the draw, as the paper divides by the largest of
    its 1800 windows. The largest of n windows grows with n, so a grid several times the paper's size has
    smaller normalised means for the same world; these draws compare like with like.
    """
    rng = np.random.default_rng(seed)
    picked = cells(data)
    out = {k: np.empty(draws) for k in picked}
    for d in range(draws):
        picks = {k: rng.choice(i, size=min(PAPER_TABLE1[k][0], i.size), replace=False) for k, i in picked.items()}
        c3_max = max(float(data.c3[i].max()) for i in picks.values())
        for k, i in picks.items():
            out[k][d] = data.c3[i].mean() / c3_max if c3_max > 0 else 0.0
    return out


def run_bootstrap_intervals(data, draws: int = 2000, seed: int = 0, level: float = 0.95) -> dict[str, tuple]:
    """``terrain_speed -> (low, high)``: a ``level`` interval of each cell's mean normalised ground truth.

    Resamples the cell's runs (``data.run_id``) with replacement, ``draws`` times, and takes the mean over the
    windows of the drawn runs: the windows of one run share its terrain patch and overlap in time, so they are
    not independent draws. C3_max stays the dataset's (``data.y``), so the interval is the spread of the mean
    over which runs the grid happened to drive, not of the scale.
    """
    rng = np.random.default_rng(seed)
    tail = 100 * (1 - level) / 2
    out = {}
    for k, idx in cells(data).items():
        inverse, counts_drawn = resample_runs(data.run_id[idx], draws, rng)
        n_runs = counts_drawn.shape[1]
        sums = np.bincount(inverse, weights=data.y[idx], minlength=n_runs)
        windows = np.bincount(inverse, minlength=n_runs)
        means = (counts_drawn @ sums) / (counts_drawn @ windows)
        out[k] = tuple(float(v) for v in np.percentile(means, [tail, 100 - tail]))
    return out


def paper_interval(name: str, z: float = 1.96) -> tuple[float, float]:
    """The paper's cell mean +- ``z`` standard errors from its Table I (sd / sqrt(n)), the low end clipped at 0.

    It treats the paper's windows as independent; overlapping windows of one run are not, so the true interval
    is wider: this is the narrowest reading of the paper's own sampling error.
    """
    n, mean, _ = PAPER_TABLE1[name]
    half = z * PAPER_TABLE1_SD[name] / np.sqrt(n)
    return max(mean - half, 0.0), mean + half


def _interval_note(intervals: dict[str, tuple], off: list[str]) -> str:
    if not off:
        return "Every 1.0 / 1.5 m/s mean is within a factor of 2 of the paper's."
    parts = []
    for k in off:
        lo, hi = intervals[k]
        p_lo, p_hi = paper_interval(k)
        overlap = lo <= p_hi and p_lo <= hi
        parts.append(
            f"{k}: here [{lo:.4f}, {hi:.4f}], the paper's [{p_lo:.4f}, {p_hi:.4f}], "
            + ("overlapping" if overlap else "not overlapping")
        )
    return (
        "95 % intervals of the cells outside a factor of 2 (here: resampled runs; the paper's: +-1.96 sd / sqrt(n), "
        "which treats its overlapping windows as independent, so the narrowest reading): " + "; ".join(parts) + "."
    )


def _paper_sized_note(data, fast: list[str]) -> str:
    means = paper_sized_means(data)
    ratio = {k: np.median(v) / PAPER_TABLE1[k][1] for k, v in means.items()}
    inside = [k for k in fast if k in ratio and 0.5 <= ratio[k] <= 2]
    shared = [k for k in PAPER_TABLE1 if k in means]
    rho = spearmanr([np.median(means[k]) for k in shared], [PAPER_TABLE1[k][1] for k in shared]).statistic
    cells = ", ".join(f"{k} {ratio[k]:.2f}x" for k in fast if k in ratio)
    return (
        f"At the paper's sample size (`paper_sized_means`: 1000 seeded draws of each cell's Table I count, each "
        f"divided by its own largest window; median over draws): {len(inside)} of {len(fast)} means at 1.0 and "
        f"1.5 m/s within a factor of 2 of the paper's ({cells}); Spearman {rho:.3f}."
    )


def compare(dataset: Dataset | Path, title: str = "# Table I: simulated grid vs the paper") -> str:
    """The Table I comparison (markdown, headed ``title``) of ``dataset`` (a :class:`Dataset` or its ``.npz``)."""
    data = load_dataset(dataset) if isinstance(dataset, (str, Path)) else dataset
    rows = {r.name: r for r in table1(data)}
    out = [
        title,
        "",
        "| terrain_speed | n (sim) | n (paper) | mean (sim) | 95 % interval (sim, runs) | mean (paper) | "
        "95 % interval (paper) | sim / paper | 75% (sim) | 75% (paper) |",
        "|---|---:|---:|---:|---|---:|---|---:|---:|---:|",
    ]
    intervals = run_bootstrap_intervals(data)
    for name, (n_p, mean_p, q75_p) in PAPER_TABLE1.items():
        r = rows.get(name)
        if r is None:
            continue
        lo, hi = intervals[name]
        p_lo, p_hi = paper_interval(name)
        out.append(
            f"| {name} | {r.n} | {n_p} | {r.mean:.4f} | [{lo:.4f}, {hi:.4f}] | {mean_p:.4f} | "
            f"[{p_lo:.4f}, {p_hi:.4f}] | {r.mean / mean_p:.2f} | {r.q75:.4f} | {q75_p:.4f} |"
        )
    means = {k: r.mean for k, r in rows.items()}
    shared = [k for k in PAPER_TABLE1 if k in means]
    rho = spearmanr([means[k] for k in shared], [PAPER_TABLE1[k][1] for k in shared]).statistic
    fast = [k for k in shared if not k.endswith("_0.5")]
    off_keys = [k for k in fast if not 0.5 <= means[k] / PAPER_TABLE1[k][1] <= 2]
    off = [f"{k} ({means[k] / PAPER_TABLE1[k][1]:.2f}x)" for k in off_keys]
    n_sim, n_paper = sum(rows[k].n for k in shared), sum(PAPER_TABLE1[k][0] for k in shared)
    out += [
        "",
        f"Spearman between the {len(shared)} cell means (sim vs paper): **{rho:.3f}**. Windows: {n_sim} here, "
        f"{n_paper} in the paper.",
        f"Means at 1.0 and 1.5 m/s within a factor of 2 of the paper's: {len(fast) - len(off)} of {len(fast)}"
        + (f"; outside: {', '.join(off)}." if off else "."),
        _interval_note(intervals, off_keys),
        _scale_note(rows, fast),
        _paper_sized_note(data, fast),
        _speed_note(means),
        "",
        "Orderings in the simulated grid (the paper's hold in every line):",
        *_orderings(means),
        "",
    ]
    return "\n".join(out)
