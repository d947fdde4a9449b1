"""The ground-truth pipeline: recordings -> 8 x 200 windows -> C3 labels -> one dataset -> Table I.

Public API, by module (import from the module; this package imports nothing, so it stays light):

- :mod:`.build`: :func:`~.build.build_dataset` (the one way to build a dataset: CLI, demo, paper reproduction),
  :class:`~.build.DatasetConfig`, :class:`~.build.BuildReport`, :func:`~.build.windows_from_recording`,
  :func:`~.build.assemble_dataset`, :func:`~.build.format_dataset_report`.
- :mod:`.inputs`: :func:`~.inputs.expand_inputs` (folders searched at any depth), :class:`~.inputs.ReadOptions`,
  :class:`~.inputs.MarkerOptions`.
- :mod:`.dataset`: :class:`~.dataset.Dataset`, :func:`~.dataset.save_dataset`, :func:`~.dataset.load_dataset`,
  :func:`~.dataset.balance_speeds`, :func:`~.dataset.stratified_split`, :func:`~.dataset.leave_one_terrain_out`.
- :mod:`.windows` (:func:`~.windows.make_windows`), :mod:`.velocity` (body velocity from GNSS, odometry or
  wheels), :mod:`.outliers` (:func:`~.outliers.find_outliers`).
- :mod:`.c3` (Algorithm 1: :func:`~.c3.label_recording`, :class:`~.c3.C3Labeller`, :func:`~.c3.dataset_c3_max`),
  :mod:`.aruco` (marker detection, PnP distance).
- :mod:`.tables` (the CSVs of ``stability-nav label``: :func:`~.tables.label_recordings`), :mod:`.tasks`
  (running tasks over processes), :mod:`.stats` (Table I: :func:`~.stats.table1`, :func:`~.stats.format_table1`).
"""
