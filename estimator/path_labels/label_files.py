"""The output folder of ``stability-nav label-path``: tables, grid, Nav2 costmap, figure, all or nothing.

================================  ==========================================================================
file                              content
================================  ==========================================================================
``labels.parquet``, ``labels.csv``  one row per window, columns :data:`~.table.COLUMNS` (CSV: ``nan`` = none)
``grid.npz``                      :class:`~stability_nav.grid.Grid` file (``resolution``, ``origin``,
                                  ``frame_id``, ``layer_<name>``; layers of :mod:`~.grid`)
``nav2_costmap.yaml`` / ``.pgm``  map_server map of ``instability_mean``: ``round(1 + 251 r)`` where observed,
                                  255 (no information) elsewhere, ``mode: raw``
``path.png``                      the path coloured by instability over the ``instability_mean`` grid
``meta.json``                     settings, pose convention, frame origin, speed levels, per-drive summaries
``costmap.npz``                   (written by the CLI) the grid as a ``StabilityCostmap`` file
================================  ==========================================================================

Everything is written into a staging folder beside ``out`` and renamed into place at the end
(:func:`stability_nav.io.outputs.staged_output`), so an interrupted or failing run leaves ``out`` as it was.
``out`` must be absent, empty or (with ``overwrite``) an earlier label-path output; a folder holding other
files is refused, as :func:`check_out_dir` says.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from stability_nav.errors import ConfigError
from stability_nav.estimator.path_labels.table import COLUMNS, PathLabels
from stability_nav.grid import Grid, nav2_cost_values, write_map_server
from stability_nav.io.jsonio import json_default
from stability_nav.io.outputs import check_owned_folder, final_path, staged_output

#: Files a label-path output folder may hold.
OUTPUT_FILES: tuple[str, ...] = (
    "labels.parquet",
    "labels.csv",
    "grid.npz",
    "nav2_costmap.yaml",
    "nav2_costmap.pgm",
    "path.png",
    "meta.json",
    "costmap.npz",
)

#: Nav2 cost values (conventions.md): 1..252 graded by instability, 255 no information.


def check_out_dir(out: Path, overwrite: bool) -> None:
    """Refuse an output location before any work.

    Raises:
        ConfigError: ``out`` is a file, or a folder holding files that are not label-path outputs.
        OutputExistsError: ``out`` holds label-path results and ``overwrite`` is False.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {str(out)!r} is a file; label-path writes a folder, so name a new or empty one.")
    check_owned_folder(out, OUTPUT_FILES, "label-path", "label-path results", overwrite)


# --------------------------------------------------------------------------------------------------------
# Writers (into the staged folder)
# --------------------------------------------------------------------------------------------------------


def _csv_cell(fmt: str, value) -> str:
    if fmt != "%d" and not np.isfinite(value):
        return "nan"
    return fmt % value


def write_labels_csv(path: Path, columns: dict[str, np.ndarray]) -> None:
    """The per-window table as CSV (header = :data:`COLUMNS`, ``nan`` where a value does not exist)."""
    names = list(COLUMNS)
    rows = zip(*(columns[n].tolist() for n in names), strict=True)
    fmts = [COLUMNS[n] for n in names]
    lines = [",".join(names)] + [",".join(_csv_cell(f, v) for f, v in zip(fmts, row, strict=True)) for row in rows]
    Path(path).write_text("\n".join(lines) + "\n")


def write_labels_parquet(path: Path, columns: dict[str, np.ndarray]) -> None:
    """The per-window table as Parquet (pyarrow; int64 and float64 columns, NaN where none)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.table({n: pa.array(np.asarray(columns[n])) for n in COLUMNS})
    pq.write_table(table, path)


def read_labels(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read ``labels.parquet`` or ``labels.csv`` back into column arrays."""
    path = Path(path)
    if path.suffix == ".parquet":
        import pyarrow.parquet as pq

        table = pq.read_table(path)
        return {n: table.column(n).to_numpy() for n in table.column_names}
    raw = np.genfromtxt(path, delimiter=",", names=True, dtype=None, encoding="ascii")
    return {n: np.asarray(raw[n]) for n in raw.dtype.names}


def plot_path(grid: Grid, labels: Sequence[PathLabels], path: Path, dpi: int = 120) -> None:
    """PNG of the ``instability_mean`` grid with the window centres coloured by their instability."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    xmin, ymin = grid.origin_m
    w, h = grid.size_m
    fig = Figure(figsize=(float(np.clip(5.5 * w / h + 1.8, 4.0, 12.0)), 6.0), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    layer = grid.layers["instability_mean"]
    vmax = max(float(np.nanmax(layer)) if np.isfinite(layer).any() else 1.0, 1e-3)
    img = ax.imshow(
        np.ma.masked_invalid(layer),
        origin="lower",
        extent=(xmin, xmin + w, ymin, ymin + h),
        cmap="viridis",
        vmin=0.0,
        vmax=vmax,
        alpha=0.55,
        interpolation="nearest",
    )
    for lab in labels:
        ax.plot(lab.track.xy[:, 0], lab.track.xy[:, 1], color="0.4", lw=0.6)
        c = lab.columns
        ax.scatter(c["x"], c["y"], c=c["instability"], cmap="viridis", vmin=0.0, vmax=vmax, s=9, edgecolors="none")
    fig.colorbar(img, ax=ax, label="predicted instability (mean per cell)")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_aspect("equal")
    n = sum(len(lab) for lab in labels)
    ax.set_title(f"path labels: {n} windows, {grid.resolution_m:g} m cells")
    fig.savefig(path, format="png", dpi=dpi)


def write_outputs(
    out: Path,
    labels: Sequence[PathLabels],
    columns: dict[str, np.ndarray],
    grid: Grid,
    meta: dict,
    *,
    extra: Callable[[Path], None] | None = None,
) -> list[Path]:
    """Write every output file into a staged folder, then swap it in as ``out`` (see the module docstring).

    Args:
        out: Output folder (checked with :func:`check_out_dir` by the caller, before any work).
        labels: The labelled drives (for the figure's tracks).
        columns: Their table (:func:`~.table.concat_columns`).
        grid: The path-label grid.
        meta: JSON-ready description (``meta.json``).
        extra: ``extra(staged_folder)`` writes more files (e.g. the CLI's ``costmap.npz``) before the rename.

    Returns:
        The paths written, inside ``out``.
    """
    with staged_output(out, kind="dir", overwrite=True, check=check_out_dir, replace_all=True) as tmp:
        write_labels_parquet(tmp / "labels.parquet", columns)
        write_labels_csv(tmp / "labels.csv", columns)
        grid.save(tmp / "grid.npz")
        write_map_server(
            tmp / "nav2_costmap.yaml",
            nav2_cost_values(grid.layers["instability_mean"]),
            grid.resolution_m,
            grid.origin_m,
            mode="raw",
        )
        plot_path(grid, labels, tmp / "path.png")
        (tmp / "meta.json").write_text(json.dumps(meta, indent=2, default=json_default) + "\n")
        if extra is not None:
            extra(tmp)
        written = sorted(p.name for p in tmp.iterdir())
    return [final_path(out) / n for n in written]
