"""The hand-off format for near-to-far training: path labels as a PyTorch ``Dataset``.

A near-to-far learner (camera or lidar traversability) needs, for places the robot drove, *where* and *how
fast* it drove and *how unstable* it was. ``stability-nav label-path ... --out DIR`` writes that; this module
serves it to a training loop in one of two shapes:

``mode="rows"`` (default): one item per labelled window,
    ``(pose, speed, label)`` with ``pose`` a (3,) float32 tensor ``[x (m), y (m), heading (rad)]`` in the
    label frame (ENU around ``meta.json``'s origin, or the odometry frame), ``speed`` a () float32 tensor
    (m/s, mean planar speed of the window) and ``label`` a () float32 tensor (``instability`` in [0, 1], or
    ``c3_norm``). ``dataset.t_ns[i]`` is item ``i``'s window centre time (ns), the instant its pose stands for
    (see :mod:`stability_nav.estimator.path_labels.table`), to pair it with the camera frame or lidar scan of
    that instant; ``dataset.columns`` holds every column of ``labels.parquet`` for the kept rows.
``mode="patches"``: one item per labelled window,
    ``(patch, label)`` with ``patch`` a (C, P, P) float32 tensor cut from a grid around the window's pose
    (``P = patch_cells``, axis-aligned, row = y, column = x, NaN outside the grid or unobserved), C the
    ``layers`` in order. The grid is any :class:`~stability_nav.grid.Grid` in the same frame, e.g. an
    elevation map or your exteroceptive features; by default the label grid ``DIR/grid.npz`` itself.

Rows without a pose (NaN ``x``/``y``) or without the label (NaN ``c3_norm`` where the camera saw no marker) are
left out; ``len(dataset)`` counts the kept rows.

>>> ds = PathLabelDataset.from_folder("labels_out")
>>> pose, speed, label = ds[0]
>>> loader = torch.utils.data.DataLoader(ds, batch_size=64, shuffle=True)
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from stability_nav.errors import ConfigError, DatasetError
from stability_nav.grid import Grid, cut_patches
from stability_nav.limits import check_allocation, check_range

#: Dataset modes.
MODES: tuple[str, ...] = ("rows", "patches")

#: Columns every dataset needs besides its label (pose and speed).
REQUIRED_COLUMNS: tuple[str, ...] = ("x", "y", "heading", "speed")

#: Peak bytes per patch value while patches are cut: the gathered float64 values, the mask and the float32 output.
PATCH_BYTES_PER_VALUE = 24

#: Label columns a dataset may serve.
LABEL_COLUMNS: tuple[str, ...] = ("instability", "c3_norm", "c3")


class PathLabelDataset(Dataset):
    """Path labels as (pose, speed, label) rows or (grid patch, label) pairs (see the module docstring).

    Args:
        columns: Per-window columns (``read_labels`` of ``labels.parquet``, or ``concat_columns``).
        mode: ``"rows"`` or ``"patches"``.
        label: Column served as the label: ``instability`` (default), ``c3_norm`` or ``c3``.
        grid: Grid the patches are cut from, or its ``.npz`` path (``mode="patches"`` only).
        layers: Grid layers stacked into a patch, in order; default ``("instability_mean", "count")``.
        patch_cells: Patch side ``P`` in cells (odd keeps the pose's cell in the middle).

    Raises:
        ConfigError: an unknown mode or label, a missing grid or layer, a patch size < 1 or one whose patches
            would not fit in the memory budget, a bad grid file.
        DatasetError: columns without the pose, speed or time columns; no row has both a pose and the label.
    """

    def __init__(
        self,
        columns: dict[str, np.ndarray],
        *,
        mode: str = "rows",
        label: str = "instability",
        grid: Grid | str | os.PathLike | None = None,
        layers: Sequence[str] = ("instability_mean", "count"),
        patch_cells: int = 15,
    ) -> None:
        if mode not in MODES:
            raise ConfigError(f"PathLabelDataset mode must be one of {MODES}, got {mode!r}.")
        if label not in LABEL_COLUMNS or label not in columns:
            raise ConfigError(f"PathLabelDataset label must be a column of {LABEL_COLUMNS}, got {label!r}.")
        missing = [k for k in REQUIRED_COLUMNS if k not in columns]
        if missing:
            raise DatasetError(
                f"Path-label columns lack {missing} (they hold {sorted(columns)}); pass the columns of a "
                "`stability-nav label-path` labels.parquet (read_labels)."
            )
        if mode == "patches":
            grid = _as_grid(grid)
            check_patch_size(patch_cells, len(columns["x"]), len(layers), grid)
        x, y, target = (np.asarray(columns[k], np.float64) for k in ("x", "y", label))
        keep = np.isfinite(x) & np.isfinite(y) & np.isfinite(target)
        if not keep.any():
            raise DatasetError(f"No path-label row has both a pose and a finite {label!r}; nothing to train on.")
        self.columns = {k: np.asarray(v)[keep] for k, v in columns.items()}
        self.mode, self.label_name = mode, label
        heading = np.nan_to_num(self.columns["heading"].astype(np.float64))
        pose = np.column_stack([self.columns["x"], self.columns["y"], heading])
        self._pose = torch.from_numpy(pose.astype(np.float32))
        self._speed = torch.from_numpy(self.columns["speed"].astype(np.float32))
        self._label = torch.from_numpy(self.columns[label].astype(np.float32))
        self._patches = None
        if mode == "patches":
            self._patches = torch.from_numpy(_cut_patches(grid, layers, patch_cells, self.columns))

    @property
    def t_ns(self) -> np.ndarray:
        """(N,) int64 window centre times (ns) of the kept rows."""
        return self.columns["t_ns"]

    def __len__(self) -> int:
        return len(self._label)

    def __getitem__(self, i: int):
        if self._patches is not None:
            return self._patches[i], self._label[i]
        return self._pose[i], self._speed[i], self._label[i]

    @classmethod
    def from_folder(cls, folder: str | os.PathLike, **kwargs) -> PathLabelDataset:
        """A dataset from a ``label-path`` output folder (``labels.parquet``, and ``grid.npz`` for patches unless
        ``grid=`` is given)."""
        from stability_nav.estimator.path_labels.label_files import read_labels

        folder = Path(folder)
        table = folder / "labels.parquet"
        if not table.is_file():
            raise DatasetError(f"No labels.parquet in {str(folder)!r}; run `stability-nav label-path ... --out DIR`.")
        if kwargs.get("mode") == "patches" and kwargs.get("grid") is None:
            kwargs["grid"] = Grid.load(folder / "grid.npz")
        return cls(read_labels(table), **kwargs)


def _as_grid(grid) -> Grid | None:
    """A Grid, or one loaded from a grid npz path (``Grid.load`` checks it)."""
    if grid is None or isinstance(grid, Grid):
        return grid
    if isinstance(grid, str | os.PathLike):
        return Grid.load(grid)
    raise ConfigError(f"PathLabelDataset grid must be a Grid or a grid .npz path, got {type(grid).__name__}.")


def check_patch_size(patch_cells: object, n_rows: int, n_layers: int, grid: Grid | None) -> int:
    """``patch_cells`` as an int >= 1, refused first if the (N, C, P, P) patches would not fit in the budget.

    Raises:
        ConfigError: not a whole number >= 1, or the estimate above ``stability_nav.limits.MEMORY_BUDGET_BYTES``.
    """
    p = int(check_range("patch_cells", patch_cells, 1, math.inf, integer=True))
    h, w = grid.shape if grid is not None else (0, 0)
    check_allocation(
        f"Cutting {n_rows} patches of {n_layers} layers at patch_cells={p} ({p} x {p} cells)",
        PATCH_BYTES_PER_VALUE * n_rows * n_layers * p * p + 4 * n_layers * (h + p) * (w + p),
        "use a smaller patch_cells (15 by default)",
    )
    return p


def _cut_patches(grid: Grid | None, layers: Sequence[str], patch_cells: int, columns: dict) -> np.ndarray:
    """(N, C, P, P) float32 patches of ``layers`` centred on the rows' cells; NaN outside the grid."""
    if grid is None:
        raise ConfigError("PathLabelDataset(mode='patches') needs a grid to cut patches from (grid=...).")
    return cut_patches(grid, layers, columns["x"], columns["y"], patch_cells)
