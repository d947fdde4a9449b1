"""JSON of numpy values: one conversion for every JSON file and checkpoint metadata the package writes.

>>> json.dumps({"x": np.float32(0.5), "a": np.arange(3)}, default=json_default)   # '{"x": 0.5, "a": [0, 1, 2]}'
>>> to_jsonable({"v": (np.nan, 1.0), "p": Path("a")}, nan="null")                  # {'v': [None, 1.0], 'p': 'a'}

Converted: numpy scalars (``.item()``), numpy arrays (``.tolist()``, shape kept), :class:`~pathlib.Path` (``str``);
:func:`to_jsonable` also turns tuples into lists and dict keys into strings. Anything else that JSON does not know
raises ``TypeError`` naming its type. NaN and infinities follow an explicit policy (:data:`NAN_POLICIES`):
``"keep"`` leaves them as floats (``json.dumps`` writes ``NaN`` / ``Infinity``, which Python reads back but strict
JSON parsers refuse), ``"null"`` writes ``None``.
"""

from __future__ import annotations

import math
from pathlib import PurePath

import numpy as np

#: What :func:`to_jsonable` does with NaN and infinities: keep them as floats, or write None (JSON ``null``).
NAN_POLICIES: tuple[str, ...] = ("keep", "null")

_PLAIN = (str, int, bool, type(None))


def json_default(obj: object) -> object:
    """``json.dumps(..., default=json_default)``: numpy scalars and arrays, Paths.

    Raises:
        TypeError: A type JSON does not know (the message names it).
    """
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, PurePath):
        return str(obj)
    raise TypeError(f"Object of type {type(obj).__name__} is not JSON serialisable; convert it to numbers or strings.")


def to_jsonable(obj: object, nan: str = "keep") -> object:
    """A copy of ``obj`` made of dicts (string keys), lists, strings, numbers, booleans and None.

    Args:
        obj: Nested dicts, lists and tuples of plain values, numpy scalars and arrays, and Paths.
        nan: One of :data:`NAN_POLICIES`: ``"keep"`` NaN / inf as floats, ``"null"`` as None.

    Raises:
        TypeError: A value of a type JSON does not know (the message names it).
        ValueError: An unknown ``nan`` policy.
    """
    if nan not in NAN_POLICIES:
        raise ValueError(f"nan policy must be one of {list(NAN_POLICIES)}, got {nan!r}.")
    return _convert(obj, nan == "null")


def _convert(obj: object, null_nan: bool) -> object:
    if isinstance(obj, dict):
        return {str(k): _convert(v, null_nan) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_convert(v, null_nan) for v in obj]
    if isinstance(obj, np.generic | np.ndarray | PurePath):  # before float: np.float64 is a float
        return _convert(json_default(obj), null_nan)
    if isinstance(obj, float):
        return None if null_nan and not math.isfinite(obj) else obj
    if isinstance(obj, _PLAIN):
        return obj
    return json_default(obj)  # raises TypeError naming the type
