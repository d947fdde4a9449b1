"""Checks every stream of a :class:`~stability_nav.recording.Recording` passes before anyone uses it.

A stream is one of the frozen dataclasses of :mod:`stability_nav.recording` (``ImuStream``, ``GpsStream``,
``OdomStream``, ``VelocityStream``): ``t_ns`` plus arrays whose first axis is the sample. The checks:

* stamps given as float seconds (CSV logs) that are NaN / inf or beyond the int64 nanosecond range ->
  error naming the count and the first index (:func:`stamps_from_seconds`; sorting cannot repair them);
* empty stream -> :class:`~stability_nav.errors.RecordingError`;
* NaN / inf in any sample -> error naming the stream, the field, the count and the first index and time;
* stamps not strictly increasing (backwards or duplicate) -> error with the counts and the fix
  (``sort=True`` / CLI ``--sort``), or, when sorting was asked for, :func:`sort_stream` fixes them and
  says how many samples it moved and dropped with a :class:`RecordingWarning`.

All messages are one line (the CLI prints them as ``ERROR: <message>``).
"""

from __future__ import annotations

import dataclasses
import warnings
from typing import Any

import numpy as np

from stability_nav.errors import RecordingError
from stability_nav.spec import RATE_TOLERANCE

#: Help text appended to every unsorted-stamps error.
SORT_HINT = "pass sort=True (CLI --sort) to sort the samples by stamp and drop duplicates"


class RecordingWarning(UserWarning):
    """A recording was read, but something was dropped or assumed (dropped fixes, sorted stamps, ...)."""


def one_line(text: object) -> str:
    """Collapse whitespace (newlines included) so a library's message fits an ``ERROR:`` line."""
    return " ".join(str(text).split())


def _sample_arrays(stream: Any) -> dict[str, np.ndarray]:
    """The per-sample arrays of a stream dataclass other than ``t_ns`` (None fields left out)."""
    return {
        f.name: getattr(stream, f.name)
        for f in dataclasses.fields(stream)
        if f.name != "t_ns" and isinstance(getattr(stream, f.name), np.ndarray)
    }


def _rel_s(t_ns: np.ndarray, i: int) -> float:
    return float(t_ns[i] - t_ns[0]) / 1e9


def check_finite(name: str, stream: Any, *, source: str) -> None:
    """Raise if any sample of any field is NaN or inf.

    Args:
        name: Stream name for the message (``"imu"``, ``"gps"``, ...).
        stream: Stream dataclass.
        source: Recording path or description for the message.

    Raises:
        RecordingError: Naming the field, the count of bad samples and the first one's index and time.
    """
    t_ns = stream.t_ns
    for field_name, values in _sample_arrays(stream).items():
        bad = ~np.isfinite(values.reshape(len(values), -1)).all(axis=1)
        if bad.any():
            i = int(np.argmax(bad))
            raise RecordingError(
                f"{source}: stream {name!r} has {int(bad.sum())} of {len(bad)} samples with NaN/inf in "
                f"{field_name!r}, first at index {i} (t = {_rel_s(t_ns, i):.3f} s from the stream start); "
                "clean the recording, or skip the stream by setting its topic to ''"
            )


#: Largest stamp magnitude (s) that fits int64 nanoseconds (about 292 years).
MAX_STAMP_S = float(np.iinfo(np.int64).max) / 1e9


def stamps_from_seconds(name: str, seconds: np.ndarray, *, source: str) -> np.ndarray:
    """Float seconds -> int64 nanosecond stamps (``round(t * 1e9)``), refusing values that are no time.

    Args:
        name: Stream name for the message.
        seconds: (N,) float times (s).
        source: Recording path or description for the message.

    Returns:
        (N,) int64 stamps (ns), in the given order (:func:`check_stamps` checks the order).

    Raises:
        RecordingError: NaN, inf or beyond +-292 years stamps (with the count and the first index); unlike
            unsorted stamps, these cannot be fixed by sorting.
    """
    seconds = np.asarray(seconds, dtype=np.float64)
    bad = ~(np.abs(seconds) < MAX_STAMP_S)  # NaN compares False: caught here too
    if bad.any():
        i = int(np.argmax(bad))
        raise RecordingError(
            f"{source}: stream {name!r} has {int(bad.sum())} of {len(bad)} stamps that are NaN, inf or "
            f"out of range, first at index {i} ({seconds[i]!r} s); repair or delete those rows "
            "(sorting cannot place a sample without a valid time)"
        )
    return np.rint(seconds * 1e9).astype(np.int64)


def check_stamps(name: str, t_ns: np.ndarray, *, source: str, hint: str = SORT_HINT) -> None:
    """Raise unless ``t_ns`` is non-empty and strictly increasing.

    Args:
        name: Stream name for the message.
        t_ns: (N,) int64 stamps (ns).
        source: Recording path or description for the message.
        hint: The fix quoted for unsorted stamps.

    Raises:
        RecordingError: Empty stream, or stamps going backwards or repeating (with counts and the fix).
    """
    if len(t_ns) == 0:
        raise RecordingError(f"{source}: stream {name!r} is empty; record it or skip it by setting its topic to ''")
    d = np.diff(t_ns)
    if (d <= 0).any():
        i = int(np.argmax(d <= 0)) + 1
        raise RecordingError(
            f"{source}: stream {name!r} stamps are not strictly increasing "
            f"({int((d < 0).sum())} go backwards, {int((d == 0).sum())} duplicates, "
            f"first at index {i}); {hint}"
        )


def sort_stream(name: str, stream: Any, *, source: str) -> Any:
    """Return ``stream`` sorted by stamp (stable) with exact-duplicate stamps dropped (first kept).

    Warns with a :class:`RecordingWarning` saying how many samples were out of order and how many were
    dropped; returns the stream unchanged (no warning) when it already was strictly increasing.
    """
    t_ns = stream.t_ns
    if len(t_ns) < 2 or (np.diff(t_ns) > 0).all():
        return stream
    order = np.argsort(t_ns, kind="stable")
    n_moved = int((order != np.arange(len(order))).sum())
    keep = np.concatenate(([True], np.diff(t_ns[order]) > 0))
    idx = order[keep]
    warnings.warn(
        f"{source}: stream {name!r}: sorted {n_moved} out-of-order samples and dropped "
        f"{int((~keep).sum())} with duplicate stamps",
        RecordingWarning,
        stacklevel=2,
    )
    return dataclasses.replace(stream, t_ns=t_ns[idx], **{k: v[idx] for k, v in _sample_arrays(stream).items()})


def check_stream(name: str, stream: Any, *, source: str, sort: bool = False) -> Any:
    """Run all checks on one stream and return it (sorted first when ``sort``).

    Args:
        name: Stream name for messages.
        stream: Stream dataclass.
        source: Recording path or description for messages.
        sort: Sort by stamp and drop duplicate stamps instead of refusing them.

    Returns:
        The (possibly sorted) stream.

    Raises:
        RecordingError: Empty stream, NaN/inf samples, or unsorted stamps (when not ``sort``).
    """
    if sort:
        stream = sort_stream(name, stream, source=source)
    check_stamps(name, stream.t_ns, source=source)
    check_finite(name, stream, source=source)
    return stream


def check_rate(
    name: str, rate_hz: float, expected_hz: float, *, source: str, tolerance: float = RATE_TOLERANCE
) -> None:
    """Raise unless ``rate_hz`` is within ``tolerance`` (relative) of ``expected_hz``.

    The default tolerance is :data:`stability_nav.spec.RATE_TOLERANCE` (2 %), shared with the windowing.

    Raises:
        RecordingError: Stating the measured rate and that ``resample=True`` (CLI ``--resample``) fixes it.
    """
    if abs(rate_hz - expected_hz) > tolerance * expected_hz:
        raise RecordingError(
            f"{source}: stream {name!r} runs at {rate_hz:.2f} Hz, expected {expected_hz:g} Hz "
            f"(±{tolerance:.0%}); pass resample=True (CLI --resample) to interpolate it onto a "
            f"{expected_hz:g} Hz grid"
        )
