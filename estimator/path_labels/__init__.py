"""Retrospective path labels for near-to-far learning: the estimator slid along a drive, per window and per cell.

Public API (by module; this package imports nothing at import time beyond numpy-level code on use):

- :mod:`~stability_nav.estimator.path_labels.table`: :class:`PathLabelConfig`, :func:`label_drive` (one
  :class:`~stability_nav.recording.Recording`, from a bag or a simulated drive in memory, -> :class:`PathLabels`),
  :data:`COLUMNS` and the pose convention (a window's pose is taken at its centre time).
- :mod:`~stability_nav.estimator.path_labels.rasterise`: :class:`GridConfig`, :func:`build_grid` (layers
  ``count``, ``instability_mean``, ``instability_max``, ``speed_mean``; NaN = unobserved).
- :mod:`~stability_nav.estimator.path_labels.label_files`: the output folder (``labels.parquet`` / ``.csv``,
  ``grid.npz``, Nav2 costmap PGM + YAML, ``path.png``, ``meta.json``), :func:`read_labels`,
  :func:`check_out_dir`.
- :mod:`~stability_nav.estimator.path_labels.pipeline`: :func:`label_paths` (what ``stability-nav label-path``
  runs), :func:`grid_speed_levels`.

The grid becomes a cost map with ``StabilityCostmap.from_grid(grid, speeds)`` (``stability_nav.planners``;
the estimator layer does not import the planner). Training pairs: :mod:`stability_nav.estimator.path_dataset`.
"""
