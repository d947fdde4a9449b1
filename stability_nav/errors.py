"""Error types of stability-nav.

Every user-facing error derives from :class:`StabilityNavError`; the CLI catches exactly these, prints
``ERROR: <message>`` on one line and exits non-zero. Messages name the problem and the fix.
"""

from __future__ import annotations


class StabilityNavError(Exception):
    """Base class of all errors a user can fix (bad input, missing dependency, bad configuration)."""


class ConfigError(StabilityNavError):
    """A configuration value or file is invalid (unknown terrain, malformed spec, speed out of range)."""


class RecordingError(StabilityNavError):
    """A recording (bag, video, CSV) cannot be read or lacks what is needed."""


class OutputExistsError(StabilityNavError):
    """The output location already holds results and overwriting was not requested."""


class RenderError(StabilityNavError):
    """No working OpenGL backend for offscreen rendering."""


class LabelError(StabilityNavError):
    """C3 labelling cannot proceed (marker never detected, no distance source, ...)."""


class DatasetError(StabilityNavError):
    """A dataset cannot be built or read (empty window set, schema mismatch, missing terrain)."""


class ModelError(StabilityNavError):
    """A model or checkpoint is invalid or does not match the expected window spec."""
