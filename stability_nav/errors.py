"""Error types of stability-nav.

Every user-facing error derives from :class:`StabilityNavError` and is defined here, whichever layer raises it
(the planners' :class:`CostmapError` and :class:`PlanningError` too); the CLI catches exactly these, prints
``ERROR: <message>`` on one line and exits non-zero. Messages name the problem and the fix.

Each class also derives from the built-in exception of the same meaning, so code that knows nothing of
stability-nav catches them as it would numpy's or torch's errors:

===========================  ======================  ==========================================================
class                        built-in                raised for
===========================  ======================  ==========================================================
:class:`ConfigError`         ``ValueError``          an invalid setting, option or argument (value, range, shape)
:class:`RecordingError`      ``ValueError``          a recording that cannot be read or lacks what is needed
:class:`LabelError`          ``ValueError``          C3 labelling cannot proceed on this input
:class:`DatasetError`        ``ValueError``          a dataset that cannot be built or read (shape, schema)
:class:`ModelError`          ``ValueError``          a model, checkpoint or window batch of the wrong shape/spec
:class:`CostmapError`        ``ValueError``          a cost map or instability table that is invalid (a ConfigError)
:class:`PlanningError`       ``ValueError``          a planning request that cannot be planned (a ConfigError)
:class:`MissingFileError`    ``FileNotFoundError``   a path the caller named does not exist
:class:`OutputExistsError`   ``FileExistsError``     the output already holds results and no overwrite was asked
:class:`OutputBusyError`     ``BlockingIOError``     another run is writing into the same output (its lock is held)
:class:`RenderError`         ``RuntimeError``        no working OpenGL backend for offscreen rendering
===========================  ======================  ==========================================================

A missing input is both: :class:`RecordingNotFoundError` is a :class:`RecordingError` and a
:class:`MissingFileError` (hence a ``FileNotFoundError``); likewise :class:`DatasetNotFoundError`,
:class:`CheckpointNotFoundError` and :class:`ConfigFileNotFoundError`.
"""

from __future__ import annotations


class StabilityNavError(Exception):
    """Base class of all errors a user can fix (bad input, missing dependency, bad configuration)."""


class ConfigError(StabilityNavError, ValueError):
    """A configuration value or file is invalid (unknown terrain, malformed spec, speed out of range)."""


class MissingFileError(StabilityNavError, FileNotFoundError):
    """A file or folder the caller named does not exist."""


class RecordingError(StabilityNavError, ValueError):
    """A recording (bag, video, CSV) cannot be read or lacks what is needed."""


class RecordingNotFoundError(RecordingError, MissingFileError):
    """The recording (or input folder) named does not exist."""


class OutputExistsError(StabilityNavError, FileExistsError):
    """The output location already holds results and overwriting was not requested."""


class OutputBusyError(StabilityNavError, BlockingIOError):
    """Another run holds the lock of the output location (two runs into one ``--out``)."""


class RenderError(StabilityNavError, RuntimeError):
    """No working OpenGL backend for offscreen rendering."""


class LabelError(StabilityNavError, ValueError):
    """C3 labelling cannot proceed (marker never detected, no distance source, ...)."""


class DatasetError(StabilityNavError, ValueError):
    """A dataset cannot be built or read (empty window set, schema mismatch, missing terrain)."""


class DatasetNotFoundError(DatasetError, MissingFileError):
    """The dataset file named does not exist."""


class ModelError(StabilityNavError, ValueError):
    """A model or checkpoint is invalid or does not match the expected window spec."""


class CheckpointNotFoundError(ModelError, MissingFileError):
    """The checkpoint file named does not exist."""


class ConfigFileNotFoundError(ConfigError, MissingFileError):
    """A configuration file named (e.g. a terrain spec) does not exist."""


class CostmapError(ConfigError):
    """A cost map (file or array) or an instability table is invalid: shapes, ranges, speeds, classes."""


class PlanningError(ConfigError):
    """A planning request is invalid: start or goal outside the map or untraversable, bad threshold or planner."""


class NpzContentError(StabilityNavError, ValueError):
    """An ``.npz`` file whose content does not fit what its loader expects (members, headers, dtypes, shapes).

    Raised inside :func:`stability_nav.io.npz.load_npz` and re-raised as the loader's own error type, with the
    file's name and the fix.
    """
