"""Per-class, per-speed instability tables r(class, v): the estimator's mean prediction on traversals.

A table turns a :class:`~stability_nav.maps.TerrainMap` into a cost map. It is measured, not guessed:
:func:`table_from_windows` runs a :class:`~stability_nav.estimator.runtime.StabilityEstimator` (default: the
shipped one, ``load_default()``) on 8 x 200 windows recorded while driving each class at each speed, and keeps
the provenance (estimator, data, counts) with the numbers.

JSON file (:meth:`InstabilityTable.save` / :meth:`InstabilityTable.load`)::

    {"format": "stability_nav.instability_table/1",
     "classes": ["pavement", ...],            # C names
     "speeds_mps": [0.5, 1.0, 1.5],           # K levels, ascending
     "instability": [[...K...], ...],         # C x K mean predicted instability in [0, 1]
     "std": [[...]], "n_windows": [[...]],    # optional: spread and window counts per cell
     "provenance": {...}}
"""

from __future__ import annotations

import importlib.resources
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from stability_nav.errors import CostmapError
from stability_nav.io.atomic import atomic_path
from stability_nav.spec import WINDOW_SPEC

TABLE_FORMAT = "stability_nav.instability_table/1"

#: The provisional table shipped with the planner (see its ``provenance``).
PROVISIONAL_TABLE = "tables/provisional.json"


@dataclass(frozen=True, eq=False)
class InstabilityTable:
    """Mean predicted instability per terrain class and speed level.

    Attributes:
        classes: C class names.
        speeds_mps: (K,) ascending speed levels (m/s).
        instability: (C, K) values in [0, 1].
        std: (C, K) standard deviation of the per-window predictions (NaN if unknown).
        n_windows: (C, K) number of windows behind each value (0 if unknown).
        provenance: Estimator, data and command that produced the table.
    """

    classes: tuple[str, ...]
    speeds_mps: np.ndarray
    instability: np.ndarray
    std: np.ndarray | None = None
    n_windows: np.ndarray | None = None
    provenance: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "classes", tuple(str(c) for c in self.classes))
        speeds = np.asarray(self.speeds_mps, dtype=np.float64).reshape(-1)
        if speeds.size == 0 or np.any(speeds <= 0) or np.any(np.diff(speeds) <= 0):
            raise CostmapError(f"Instability table speeds must be > 0 and strictly ascending, got {speeds.tolist()}.")
        shape = (len(self.classes), speeds.size)
        values = np.asarray(self.instability, dtype=np.float64)
        if values.shape != shape:
            raise CostmapError(
                f"Instability table values must have shape {shape} (classes x speeds), got {values.shape}."
            )
        if not np.all(np.isfinite(values)) or values.min() < 0 or values.max() > 1:
            raise CostmapError("Instability table values must be finite and lie in [0, 1].")
        set_(self, "speeds_mps", speeds)
        set_(self, "instability", values)
        set_(self, "std", np.full(shape, np.nan) if self.std is None else np.asarray(self.std, dtype=float))
        set_(self, "n_windows", np.zeros(shape, int) if self.n_windows is None else np.asarray(self.n_windows, int))

    def values_for(self, class_names) -> np.ndarray:
        """(len(class_names), K) rows for the given classes, in that order.

        Raises:
            CostmapError: a class the table does not cover (with the fix).
        """
        missing = [c for c in class_names if c not in self.classes]
        if missing:
            raise CostmapError(
                f"Instability table has no rows for terrain classes {missing} (it covers {list(self.classes)}); "
                "measure them with stability_nav.planners.table.table_from_windows."
            )
        return self.instability[[self.classes.index(c) for c in class_names]]

    def to_dict(self) -> dict:
        def clean(a):
            return [[None if not np.isfinite(v) else float(v) for v in row] for row in np.asarray(a, dtype=float)]

        return {
            "format": TABLE_FORMAT,
            "classes": list(self.classes),
            "speeds_mps": self.speeds_mps.tolist(),
            "instability": clean(self.instability),
            "std": clean(self.std),
            "n_windows": np.asarray(self.n_windows).astype(int).tolist(),
            "provenance": self.provenance,
        }

    @classmethod
    def from_dict(cls, d: dict) -> InstabilityTable:
        if not isinstance(d, dict) or d.get("format") != TABLE_FORMAT:
            raise CostmapError(f"Not an instability table (format must be {TABLE_FORMAT!r}).")
        try:
            std = None if d.get("std") is None else np.array(d["std"], dtype=float)
            return cls(
                d["classes"], d["speeds_mps"], d["instability"], std, d.get("n_windows"), d.get("provenance", {})
            )
        except (KeyError, TypeError, ValueError) as err:
            raise CostmapError(f"Instability table is malformed: {err!r}.") from err

    def save(self, path: str | os.PathLike) -> Path:
        path = Path(path)
        with atomic_path(path) as tmp:
            tmp.write_text(json.dumps(self.to_dict(), indent=1) + "\n")
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> InstabilityTable:
        path = Path(path)
        if not path.is_file():
            raise CostmapError(f"No instability table at {str(path)!r}.")
        try:
            d = json.loads(path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as err:
            raise CostmapError(f"Instability table {str(path)!r} is not JSON: {err}.") from err
        try:
            return cls.from_dict(d)
        except CostmapError as err:
            raise CostmapError(f"{str(path)!r}: {err}") from err


def provisional_table() -> InstabilityTable:
    """The provisional table shipped in ``stability_nav/planners/tables/provisional.json``."""
    ref = importlib.resources.files("stability_nav.planners").joinpath(PROVISIONAL_TABLE)
    with importlib.resources.as_file(ref) as path:
        return InstabilityTable.load(path)


def table_from_windows(windows: dict[tuple[str, float], np.ndarray], estimator=None, **provenance) -> InstabilityTable:
    """Measure a table: the estimator's mean prediction on the windows of each (class, speed) cell.

    Args:
        windows: ``(class_name, speed_mps) -> (N, 8, 200)`` raw windows in WINDOW_SPEC order and units, recorded
            while driving that class at that speed, cut by the estimator's own windowing
            (``stability_nav.estimator.labels.windows.make_windows(recording).X``; see
            ``experiments/planner/instability_table.py``). Every class needs every speed.
        estimator: Anything with ``predict((N, 8, 200)) -> (N,)`` in [0, 1], or what
            :func:`~stability_nav.estimator.runtime.resolve_estimator` resolves (``"default"``, a checkpoint path);
            None: the shipped weights.
        **provenance: Extra provenance (data source, seed, command) stored with the table.

    Raises:
        CostmapError: an empty cell or a (class, speed) grid with holes.
    """
    if estimator is None or isinstance(estimator, str | os.PathLike):
        from stability_nav.estimator.runtime import resolve_estimator

        estimator = resolve_estimator("default" if estimator is None else estimator, num_threads=1)
    classes = list(dict.fromkeys(c for c, _ in windows))
    speeds = sorted({float(v) for _, v in windows})
    holes = [(c, v) for c in classes for v in speeds if (c, v) not in {(a, float(b)) for a, b in windows}]
    if holes:
        raise CostmapError(f"Instability table needs windows for every class at every speed; missing {holes}.")
    mean, std, count = (np.zeros((len(classes), len(speeds))) for _ in range(3))
    for (c, v), x in windows.items():
        x = np.asarray(x, dtype=np.float32)
        if x.ndim != 3 or x.shape[0] == 0 or x.shape[1:] != WINDOW_SPEC.shape:
            raise CostmapError(f"Windows for ({c!r}, {v} m/s) must be a non-empty (N, 8, 200) array, got {x.shape}.")
        pred = np.asarray(estimator.predict(x), dtype=np.float64)
        i, k = classes.index(c), speeds.index(float(v))
        mean[i, k], std[i, k], count[i, k] = pred.mean(), pred.std(), pred.size
    est_info = {}
    ckpt = getattr(estimator, "checkpoint", None)
    if ckpt is not None:
        est_info = {"c3_max": getattr(estimator, "c3_max", None)}
    prov = {"method": "mean estimator prediction per (class, speed)", "estimator": est_info, **provenance}
    return InstabilityTable(tuple(classes), speeds, np.clip(mean, 0, 1), std, count.astype(int), prov)


def table_from_labels(
    class_names, speed_mps, label, speeds_mps, *, min_count: int = 1, **provenance
) -> InstabilityTable:
    """A table from labelled positions: the mean label of each (class, speed level) cell.

    For a class-table oracle on the labels another predictor learns from (e.g. the path labels of drives on
    terrain maps, each window at the true class under its position): the same estimator and speed levels as that
    predictor, whatever the shipped table was measured with. Each sample joins the level nearest to its speed
    (ties to the lower level), as path-label grids assign them.

    Args:
        class_names: (N,) terrain class under each sample.
        speed_mps: (N,) its speed (m/s).
        label: (N,) its label (instability in [0, 1]).
        speeds_mps: (K,) ascending speed levels (m/s).
        min_count: Samples a cell needs (at least 1).
        **provenance: Extra provenance stored with the table.

    Raises:
        CostmapError: arrays of different lengths, labels outside [0, 1], or a (class, level) cell with fewer than
            ``min_count`` samples (naming them: drive more, or use a measured table).
    """
    names = np.asarray(class_names, dtype=object).reshape(-1)
    v = np.asarray(speed_mps, dtype=np.float64).reshape(-1)
    y = np.asarray(label, dtype=np.float64).reshape(-1)
    if not (len(names) == len(v) == len(y)):
        raise CostmapError(f"table_from_labels: {len(names)} classes, {len(v)} speeds and {len(y)} labels differ.")
    if not np.all(np.isfinite(y)) or np.any((y < 0) | (y > 1)):
        raise CostmapError("table_from_labels: labels must be finite and lie in [0, 1].")
    if isinstance(min_count, bool) or not isinstance(min_count, int) or min_count < 1:
        raise CostmapError(f"table_from_labels: min_count must be a whole number >= 1, got {min_count!r}.")
    levels = np.asarray(speeds_mps, dtype=np.float64).reshape(-1)
    k = np.argmin(np.abs(v[:, None] - levels[None, :]), axis=1) if len(v) else np.zeros(0, int)
    classes = sorted({str(c) for c in names})
    mean, std, count = (np.zeros((len(classes), len(levels))) for _ in range(3))
    for i, c in enumerate(classes):
        for j in range(len(levels)):
            sel = y[(names == c) & (k == j)]
            count[i, j] = sel.size
            mean[i, j], std[i, j] = (sel.mean(), sel.std()) if sel.size else (np.nan, np.nan)
    rows, cols = np.nonzero(count < min_count)
    holes = [(classes[i], float(levels[j])) for i, j in zip(rows, cols, strict=True)]
    if holes or not classes:
        raise CostmapError(
            f"table_from_labels: cells with fewer than {min_count} samples: {holes or 'every cell (no samples)'}; "
            "label longer or more drives, or use a measured table."
        )
    prov = {"method": "mean label per (class, nearest speed level)", "samples": int(len(y)), **provenance}
    return InstabilityTable(tuple(classes), levels, mean, std, count.astype(int), prov)
