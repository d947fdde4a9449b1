"""Per-cell evaluation of near-to-far predictions, and the baselines they are measured against.

A sample is one labelled cell: the window-centre cell of a drive at the window's speed, with the elevation sensed
ahead of it (:mod:`~stability_nav.estimator.near2far.samples`). :func:`cell_metrics` scores predictions of such
cells: MSE, R^2, Spearman (:mod:`stability_nav.estimator.regression_metrics`) and the AUROC of telling cells above
an instability threshold (the planner's, passed in: this layer does not import the planner) from those at or
below it. Baselines, each fitted on training samples only:

* :class:`ConstantPrior`: the mean training label everywhere (R^2 <= 0, Spearman and AUROC undefined);
  :func:`level_means`: the mean label per speed level (the instability expected of ground of unknown kind, which
  the closed loop lays under the prediction where nothing was sensed).
* :class:`RoughnessPrior`: :func:`roughness` (the standard deviation of a patch's sensed heights about their
  least-squares plane, m) through a monotone (isotonic) map per speed level, fitted with scikit-learn's
  ``IsotonicRegression``; a sample joins the level nearest to its speed.

The class-table oracle (the instability table of the cost map's terrain classes, looked up at each cell's true
class) needs the map's classes and the planner's table, so it is computed where both are at hand (the near-to-far
experiment) and scored with :func:`cell_metrics` like the others.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from stability_nav.errors import DatasetError, ModelError
from stability_nav.estimator.near2far.samples import Near2FarSamples
from stability_nav.estimator.path_labels.rasterise import speed_level_index
from stability_nav.estimator.regression_metrics import mse, r2, spearman

#: Columns of :func:`cell_metrics`, in table order.
METRIC_COLUMNS: tuple[str, ...] = ("n", "positives", "mse", "r2", "spearman", "auroc")


def auroc(label: np.ndarray, pred: np.ndarray, threshold: float) -> float:
    """Area under the ROC curve of ``pred`` telling ``label > threshold`` from the rest (NaN with one class)."""
    from sklearn.metrics import roc_auc_score

    positive = np.asarray(label) > threshold
    if positive.all() or not positive.any():
        return float("nan")
    return float(roc_auc_score(positive, np.asarray(pred, np.float64)))


def cell_metrics(label: np.ndarray, pred: np.ndarray, threshold: float) -> dict[str, float]:
    """``n, positives, mse, r2, spearman, auroc`` over the cells with a finite prediction (all NaN with none).

    Args:
        label: (N,) labels in [0, 1].
        pred: (N,) predictions (NaN: no prediction for that cell; such cells are left out and not counted in ``n``).
        threshold: Instability threshold of the AUROC (a cell is positive above it).
    """
    y, p = np.asarray(label, np.float64).ravel(), np.asarray(pred, np.float64).ravel()
    if y.shape != p.shape:
        raise DatasetError(f"Labels {y.shape} and predictions {p.shape} must be equally long.")
    ok = np.isfinite(p) & np.isfinite(y)
    y, p = y[ok], p[ok]
    if y.size == 0:
        return {"n": 0, "positives": 0, "mse": np.nan, "r2": np.nan, "spearman": np.nan, "auroc": np.nan}
    return {
        "n": int(y.size),
        "positives": int((y > threshold).sum()),
        "mse": mse(y, p),
        "r2": r2(y, p),
        "spearman": spearman(y, p),
        "auroc": auroc(y, p, threshold),
    }


class ConstantPrior:
    """The mean training label for every cell."""

    def __init__(self) -> None:
        self.value_: float | None = None

    def fit(self, samples: Near2FarSamples) -> ConstantPrior:
        if len(samples) == 0:
            raise DatasetError("ConstantPrior needs at least one training sample.")
        self.value_ = float(samples.label.mean())
        return self

    def predict(self, samples: Near2FarSamples) -> np.ndarray:
        if self.value_ is None:
            raise ModelError("ConstantPrior is not fitted; call fit(train_samples) first.")
        return np.full(len(samples), self.value_)


def level_means(samples: Near2FarSamples, levels_mps: Sequence[float], strict: bool = True) -> np.ndarray:
    """(K,) mean label of ``samples`` (near-to-far pairs) at each speed level (their speeds' nearest level): the
    constant baseline per level, the instability expected of ground of unknown kind.

    Raises:
        DatasetError: with ``strict``, a level that no sample is nearest to (without: NaN there).
    """
    index = speed_level_index(samples.speed, levels_mps)
    counts = np.bincount(index, minlength=len(levels_mps))
    if strict and (counts == 0).any():
        empty = [float(v) for v, c in zip(levels_mps, counts, strict=True) if c == 0]
        raise DatasetError(f"No near-to-far pair lies at speed level(s) {empty} m/s; drive at every level.")
    sums = np.bincount(index, weights=samples.label, minlength=len(levels_mps))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)


def roughness(elevation: np.ndarray, resolution_m: float, min_cells: int = 4) -> np.ndarray:
    """(N,) standard deviation (m) of each (N, P, P) patch's sensed heights about their least-squares plane
    ``z = a + b x + c y``; NaN with fewer than ``min_cells`` sensed cells."""
    e = np.asarray(elevation, np.float64)
    n, p = e.shape[0], e.shape[1]
    m = np.isfinite(e)
    z = np.where(m, e, 0.0)
    g = (np.arange(p) - (p - 1) / 2) * resolution_m
    gy, gx = np.meshgrid(g, g, indexing="ij")
    basis = np.stack([np.ones_like(gx), gx, gy])  # (3, P, P)
    w = m[:, None, :, :] * basis[None]  # (N, 3, P, P)
    ata = np.einsum("nipq,jpq->nij", w, basis) + 1e-12 * np.eye(3)
    atz = np.einsum("nipq,npq->ni", w, z)
    coef = np.linalg.solve(ata, atz[..., None])[..., 0]  # (N, 3)
    resid = np.where(m, z - np.einsum("ni,ipq->npq", coef, basis), 0.0)
    count = m.sum(axis=(1, 2))
    out = np.sqrt((resid**2).sum(axis=(1, 2)) / np.maximum(count, 1))
    return np.where(count >= min_cells, out, np.nan) if n else np.zeros(0)


class RoughnessPrior:
    """:func:`roughness` through a fitted monotone map per speed level (see the module docstring).

    Args:
        speed_levels_mps: Levels the samples are grouped by; None: the samples' ``meta["speed_levels_mps"]``, else
            one level.
    """

    def __init__(self, speed_levels_mps: Sequence[float] | None = None) -> None:
        self.levels = None if speed_levels_mps is None else tuple(float(s) for s in speed_levels_mps)
        self.maps_: list | None = None
        self.fallback_: float = 0.0

    def _x(self, samples: Near2FarSamples) -> tuple[np.ndarray, np.ndarray]:
        r = roughness(samples.elevation, samples.resolution_m)
        level = speed_level_index(samples.speed, self.levels) if len(samples) else np.zeros(0, int)
        return r, level

    def fit(self, samples: Near2FarSamples) -> RoughnessPrior:
        from sklearn.isotonic import IsotonicRegression

        if len(samples) == 0:
            raise DatasetError("RoughnessPrior needs at least one training sample.")
        if self.levels is None:
            self.levels = tuple(samples.meta.get("speed_levels_mps") or (float(np.median(samples.speed)),))
        r, level = self._x(samples)
        y = samples.label
        self.fallback_ = float(y.mean())
        self.maps_ = []
        for k in range(len(self.levels)):
            sel = (level == k) & np.isfinite(r)
            if sel.sum() < 2:
                sel = np.isfinite(r)
            iso = IsotonicRegression(y_min=0.0, y_max=1.0, increasing=True, out_of_bounds="clip")
            self.maps_.append(iso.fit(r[sel], y[sel]) if sel.sum() >= 2 else None)
        return self

    def predict(self, samples: Near2FarSamples) -> np.ndarray:
        if self.maps_ is None:
            raise ModelError("RoughnessPrior is not fitted; call fit(train_samples) first.")
        r, level = self._x(samples)
        out = np.full(len(samples), self.fallback_)
        for k, iso in enumerate(self.maps_):
            sel = (level == k) & np.isfinite(r)
            if iso is not None and sel.any():
                out[sel] = iso.predict(r[sel])
        return out


def true_class_names(samples, terrain_map) -> np.ndarray:
    """(N,) true terrain class name under each sample, for the oracle baselines only (no model input holds it).

    ``terrain_map(i)`` gives the :class:`~stability_nav.maps.TerrainMap` of drive ``i`` (built only for the drives
    the samples hold)."""
    out = np.empty(len(samples), dtype=object)
    drive = samples.columns["drive"]
    for i in np.unique(drive):
        tmap = terrain_map(int(i))
        sel = drive == i
        idx = tmap.class_at(samples.columns["x"][sel], samples.columns["y"][sel])
        out[sel] = np.array(tmap.class_names, dtype=object)[idx]
    return out
