"""The labelled dataset: windows + normalised C3 ground truth (paper Sec. IV-C, IV-D), its file and splits.

A :class:`Dataset` holds N windows (8 x 200) with their labels and provenance; it is built from recordings
by :func:`~stability_nav.estimator.labels.build.build_dataset`. ``y = c3 / c3_max`` with ``c3_max`` the
largest C3 over all terrains (the paper's ``C3_max``), so ``y`` lies in [0, 1].

Balancing (:func:`balance_speeds`) downsamples every speed level of a terrain to the smallest level's count;
:func:`stratified_split` keeps the ground-truth distribution equal in train and validation;
:func:`leave_one_terrain_out` holds out one terrain for testing.
File format (:func:`save_dataset` / :func:`load_dataset`): one ``np.savez_compressed`` archive, written
atomically and readable with ``allow_pickle=False``. Keys: ``X`` (N, 8, 200) float32, ``y`` (N,) float32,
``c3`` (N,) float64 raw C3, ``coverage`` (N,) float64, ``terrain`` (N,) unicode, ``speed`` (N,) float64
commanded speed (m/s), ``run_id`` (N,) unicode, ``t_start_ns`` / ``t_end_ns`` (N,) int64, ``pose`` (N, 3)
float64 (x m, y m, yaw rad; ENU at window start), ``channels`` (8,) unicode, ``window_spec`` (JSON),
``c3_max`` float64, ``schema_version`` int64, ``metadata`` (JSON).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from stability_nav.errors import ConfigError, DatasetError, DatasetNotFoundError
from stability_nav.io.atomic import atomic_open
from stability_nav.io.jsonio import json_default
from stability_nav.io.npz import Field, Schema, load_npz
from stability_nav.spec import WINDOW_SPEC, WindowSpec

#: Version of the dataset file layout; bump on any incompatible change.
SCHEMA_VERSION = 1

_PER_WINDOW = ("X", "y", "c3", "coverage", "terrain", "speed", "run_id", "t_start_ns", "t_end_ns", "pose")


@dataclass(frozen=True)
class Dataset:
    """Labelled windows. Per-window arrays share their first dimension N.

    Attributes:
        X: (N, 8, 200) float32 windows (channels ``spec.channels``).
        y: (N,) float32 normalised ground truth ``c3 / c3_max`` in [0, 1] (NaN while ``c3_max`` is NaN).
        c3: (N,) float64 raw C3 score.
        coverage: (N,) float64 fraction of the window's frames with a marker detection.
        terrain: (N,) unicode terrain name.
        speed: (N,) float64 commanded speed (m/s).
        run_id: (N,) unicode run (recording) id.
        t_start_ns, t_end_ns: (N,) int64 first / last IMU stamp of each window (ns).
        pose: (N, 3) float64 x, y (m, ENU) and yaw (rad) at window start.
        c3_max: Normaliser (the largest C3 over all terrains); NaN for a not yet normalised part.
        spec: Window spec of ``X``.
        metadata: JSON-serialisable extra information (build reports, configs).
    """

    X: np.ndarray
    y: np.ndarray
    c3: np.ndarray
    coverage: np.ndarray
    terrain: np.ndarray
    speed: np.ndarray
    run_id: np.ndarray
    t_start_ns: np.ndarray
    t_end_ns: np.ndarray
    pose: np.ndarray
    c3_max: float
    spec: WindowSpec = WINDOW_SPEC
    metadata: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = self.X.shape[0] if self.X.ndim == 3 else -1
        if self.X.ndim != 3 or self.X.shape[1:] != self.spec.shape:
            raise DatasetError(
                f"Dataset X has shape {self.X.shape}, expected (N, {self.spec.n_channels}, "
                f"{self.spec.length}); rebuild the dataset with this version."
            )
        bad = [name for name in _PER_WINDOW[1:] if getattr(self, name).shape[:1] != (n,)]
        if bad:
            raise DatasetError(f"Dataset arrays {bad} do not have N={n} rows like X; rebuild the dataset.")
        if not np.isfinite(self.X).all():
            raise DatasetError(
                f"Dataset X holds {int((~np.isfinite(self.X)).sum())} NaN/inf values; "
                "rebuild it from recordings without NaN."
            )
        if np.isfinite(self.c3_max) and not np.isfinite(self.y).all():
            raise DatasetError("Dataset y holds NaN/inf values; relabel the recordings.")
        if np.isfinite(self.c3_max) and self.y.size and not (self.y.min() >= 0.0 and self.y.max() <= 1.0 + 1e-6):
            raise DatasetError(
                f"Dataset y spans [{float(self.y.min()):.4g}, {float(self.y.max()):.4g}], but y = C3 / C3_max must lie "
                "in [0, 1]; rebuild the dataset (stability-nav dataset) so C3_max is the largest C3."
            )

    def __len__(self) -> int:
        return int(self.X.shape[0])

    @property
    def terrains(self) -> list[str]:
        """Sorted terrain names present."""
        return sorted({str(t) for t in self.terrain})

    def content_digest(self) -> str:
        """SHA-256 (hex) of the windows, labels and per-window fields, the window spec and C3_max.

        Not of ``metadata`` (input paths, build settings): two datasets with the same digest hold the same
        windows and labels, so they train and test the same, wherever and however they were built.
        """
        h = hashlib.sha256()
        for name in _PER_WINDOW:
            a = np.ascontiguousarray(getattr(self, name))
            a = _as_unicode(a) if a.dtype.kind in "OU" else a
            h.update(f"{name}:{a.dtype.str}:{a.shape}".encode())
            h.update(a.tobytes())
        h.update(json.dumps(self.spec.to_dict(), sort_keys=True).encode())
        h.update(np.float64(self.c3_max).tobytes())
        return h.hexdigest()

    def subset(self, mask: np.ndarray) -> Dataset:
        """Frames selected by a boolean mask (N,) or an index array; ``c3_max`` and metadata are kept."""
        return replace(self, **{name: getattr(self, name)[mask] for name in _PER_WINDOW})

    def with_c3_max(self, c3_max: float) -> Dataset:
        """Renormalise: ``y = c3 / c3_max``.

        Raises:
            DatasetError: ``c3_max`` is not positive or is below the largest C3 (y would exceed 1).
        """
        c3_max = float(c3_max)
        top = float(self.c3.max()) if len(self) else 0.0
        if not (np.isfinite(c3_max) and c3_max > 0):
            raise DatasetError(
                f"c3_max must be a positive number, got {c3_max!r}; every C3 label is 0, so "
                "there is nothing to normalise by: pass c3_max explicitly."
            )
        if top > c3_max * (1 + 1e-9):
            raise DatasetError(
                f"c3_max {c3_max!r} is below the largest C3 in the data ({top!r}); "
                "pass c3_max=None to use the data's maximum."
            )
        return replace(self, y=(self.c3 / c3_max).astype(np.float32), c3_max=c3_max)

    @staticmethod
    def concat(datasets: Sequence[Dataset]) -> Dataset:
        """Concatenate datasets with the same window spec and ``c3_max``.

        Raises:
            DatasetError: nothing to concatenate, different window specs, or different ``c3_max`` (fix:
                renormalise all with ``ds.with_c3_max(max of their c3_max)``).
        """
        if not datasets:
            raise DatasetError("Nothing to concatenate: the list of datasets is empty.")
        first = datasets[0]
        c3_maxes = [d.c3_max for d in datasets]
        if not all(_same_c3_max(first.c3_max, c) for c in c3_maxes):
            raise DatasetError(
                f"Cannot merge datasets with different c3_max {c3_maxes!r}; renormalise them first "
                "with ds.with_c3_max(max(c3_max))."
            )
        if any(d.spec != first.spec for d in datasets):
            raise DatasetError(f"Cannot merge datasets with different window specs {[d.spec for d in datasets]!r}.")
        arrays = {name: np.concatenate([getattr(d, name) for d in datasets]) for name in _PER_WINDOW}
        return Dataset(**arrays, c3_max=first.c3_max, spec=first.spec, metadata=dict(first.metadata))


def _same_c3_max(a: float, b: float) -> bool:
    return (np.isnan(a) and np.isnan(b)) or bool(np.isclose(a, b, rtol=1e-9, atol=0.0))


def empty_dataset(spec: WindowSpec = WINDOW_SPEC) -> Dataset:
    """A dataset with no windows (for accumulating)."""
    z = np.zeros(0)
    return Dataset(
        X=np.zeros((0,) + spec.shape, np.float32),
        y=z.astype(np.float32),
        c3=z,
        coverage=z,
        terrain=np.zeros(0, "<U1"),
        speed=z,
        run_id=np.zeros(0, "<U1"),
        t_start_ns=z.astype(np.int64),
        t_end_ns=z.astype(np.int64),
        pose=np.zeros((0, 3)),
        c3_max=float("nan"),
        spec=spec,
    )


# --------------------------------------------------------------------------------------------------------
# Balancing and splits
# --------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class BalanceReport:
    """Windows per ``(terrain, speed)`` before and after :func:`balance_speeds`."""

    before: dict[tuple[str, float], int]
    after: dict[tuple[str, float], int]

    def summary(self) -> str:
        return "\n".join(f"{t}_{s:g}: {self.before[(t, s)]} -> {self.after[(t, s)]}" for t, s in self.before)


def _group_counts(terrain: np.ndarray, speed: np.ndarray) -> dict[tuple[str, float], int]:
    """Windows per ``(terrain, speed)``, terrains sorted, speeds ascending."""
    out: dict[tuple[str, float], int] = {}
    for t in sorted({str(v) for v in terrain}):  # loop over terrains, not windows
        levels, counts = np.unique(speed[terrain == t], return_counts=True)
        out.update({(t, float(s)): int(c) for s, c in zip(levels, counts, strict=True)})
    return out


def balance_speeds(data: Dataset, rng: np.random.Generator) -> tuple[Dataset, BalanceReport]:
    """Equal window counts per speed level within each terrain (paper Sec. IV-D).

    Every ``(terrain, speed)`` group is randomly downsampled to the size of the smallest speed group of the
    same terrain; the kept windows stay in their original order.

    Args:
        data: Dataset.
        rng: Seeded generator.
    """
    keep = np.zeros(len(data), bool)
    for terrain in data.terrains:  # loop over groups, not windows
        in_t = data.terrain == terrain
        levels = np.unique(data.speed[in_t])
        idx = [np.flatnonzero(in_t & (data.speed == s)) for s in levels]
        n_min = min(len(i) for i in idx)
        for i in idx:
            keep[rng.choice(i, size=n_min, replace=False)] = True
    return data.subset(keep), BalanceReport(
        _group_counts(data.terrain, data.speed), _group_counts(data.terrain[keep], data.speed[keep])
    )


def stratified_split(
    y: np.ndarray, val_fraction: float = 0.15, n_bins: int = 10, *, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Split indices so train and validation share the ground-truth distribution (paper Sec. IV-D).

    ``y`` is cut into ``n_bins`` equal-width bins over ``[min(y), max(y)]``; from each bin
    ``round(val_fraction * count)`` random members go to validation, the rest to training.

    Args:
        y: (N,) ground truth.
        val_fraction: Validation fraction in (0, 1).
        n_bins: Number of bins (>= 1).
        rng: Seeded generator.

    Returns:
        ``(train_idx, val_idx)``: sorted int64 index arrays that partition ``range(N)``.
    """
    y = np.asarray(y, np.float64)
    if not 0 < val_fraction < 1:
        raise ConfigError(f"val_fraction must lie in (0, 1), got {val_fraction!r}; the paper uses 0.15.")
    if n_bins < 1:
        raise ConfigError(f"n_bins must be >= 1, got {n_bins!r}.")
    if y.size == 0 or not np.isfinite(y).all():
        raise DatasetError(
            f"Cannot split {y.size} ground-truth values with NaN/inf or none at all; rebuild the dataset."
        )
    span = y.max() - y.min()
    bins = (
        np.zeros(y.size, np.int64)
        if span == 0
        else np.minimum(((y - y.min()) / span * n_bins).astype(np.int64), n_bins - 1)
    )
    val = [
        rng.permutation(np.flatnonzero(bins == b))[: int(round(val_fraction * (bins == b).sum()))]
        for b in range(n_bins)
    ]
    val_idx = np.sort(np.concatenate(val)).astype(np.int64)
    train_idx = np.setdiff1d(np.arange(y.size), val_idx).astype(np.int64)
    return train_idx, val_idx


def leave_one_terrain_out(data: Dataset, test_terrain: str) -> tuple[Dataset, Dataset]:
    """``(train, test)``: test holds every window of ``test_terrain``, train the others.

    Raises:
        DatasetError: ``test_terrain`` is not in the dataset (lists the terrains present).
    """
    is_test = data.terrain == test_terrain
    if not is_test.any():
        raise DatasetError(
            f"Test terrain {test_terrain!r} is not in the dataset; terrains present: "
            f"{', '.join(data.terrains) or 'none'}."
        )
    return data.subset(~is_test), data.subset(is_test)


# --------------------------------------------------------------------------------------------------------
# File
# --------------------------------------------------------------------------------------------------------


def _as_unicode(a: np.ndarray) -> np.ndarray:
    return np.asarray([str(v) for v in a], dtype=str) if len(a) else np.zeros(0, "<U1")


def save_dataset(data: Dataset, path: str | Path) -> Path:
    """Write ``data`` to one compressed ``.npz`` atomically (temp file in the same folder + ``os.replace``).

    Returns:
        The path written.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {name: getattr(data, name) for name in _PER_WINDOW}
    arrays.update(terrain=_as_unicode(data.terrain), run_id=_as_unicode(data.run_id))
    arrays.update(
        channels=np.asarray(data.spec.channels, dtype=str),
        window_spec=np.asarray(json.dumps(data.spec.to_dict())),
        c3_max=np.float64(data.c3_max),
        schema_version=np.int64(SCHEMA_VERSION),
        metadata=np.asarray(json.dumps(data.metadata, default=json_default)),
    )
    with atomic_open(path) as fh:
        np.savez_compressed(fh, **arrays)
    return path


_REQUIRED = _PER_WINDOW + ("channels", "window_spec", "c3_max", "schema_version", "metadata")

#: Kinds and shapes of a dataset file's members; presence and the schema version are checked after reading, so an
#: older file is told to be rebuilt.
DATASET_SCHEMA: Schema = {
    **{k: Field("number", required=False) for k in ("X", "y", "c3", "coverage", "speed", "pose")},
    **{k: Field("text", required=False) for k in ("terrain", "run_id", "channels")},
    **{k: Field("integer", required=False) for k in ("t_start_ns", "t_end_ns")},
    "window_spec": Field("text", "scalar", required=False),
    "metadata": Field("text", "scalar", required=False),
    "c3_max": Field("number", "scalar", required=False),
    "schema_version": Field("integer", "scalar", required=False),
}


def load_dataset(path: str | Path, expect_spec: WindowSpec | None = WINDOW_SPEC) -> Dataset:
    """Read a dataset written by :func:`save_dataset`.

    Args:
        path: The ``.npz`` file.
        expect_spec: Window spec the caller needs (None: accept any).

    Raises:
        DatasetError: missing or corrupt file, other schema version (says expected and found), missing keys,
            or a window spec other than ``expect_spec``.
    """
    path = Path(path)
    npz = load_npz(
        path,
        DATASET_SCHEMA,
        "dataset",
        error=DatasetError,
        missing_error=DatasetNotFoundError,
        fix="build it with `stability-nav dataset`",
    )
    found = int(npz["schema_version"].reshape(-1)[0]) if "schema_version" in npz else None
    if found != SCHEMA_VERSION:
        raise DatasetError(
            f"Dataset {str(path)!r} has schema version {found!r}, expected {SCHEMA_VERSION}; "
            "rebuild it with this version."
        )
    missing = [k for k in _REQUIRED if k not in npz]
    if missing:
        raise DatasetError(f"Dataset {str(path)!r} lacks {missing}; rebuild it.")
    raw = {k: npz[k] for k in _REQUIRED}
    return _from_arrays(raw, path, expect_spec)


def _from_arrays(raw: dict, path: Path, expect_spec: WindowSpec | None) -> Dataset:
    try:
        spec = WindowSpec.from_dict(json.loads(str(raw["window_spec"])))
        metadata = json.loads(str(raw["metadata"]))
    except (json.JSONDecodeError, KeyError, TypeError) as err:
        raise DatasetError(f"Dataset {str(path)!r} has a malformed window_spec/metadata entry; rebuild it.") from err
    if expect_spec is not None and spec != expect_spec:
        raise DatasetError(
            f"Dataset {str(path)!r} has window spec {spec.to_dict()!r}, expected "
            f"{expect_spec.to_dict()!r}; rebuild it with the current window spec."
        )
    per_window = {k: raw[k] for k in _PER_WINDOW}
    return Dataset(**per_window, c3_max=float(raw["c3_max"]), spec=spec, metadata=metadata)
