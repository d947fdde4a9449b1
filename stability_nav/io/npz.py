"""The one reader of the package's npz files (cost maps, terrain maps, grids, datasets).

:func:`load_npz` checks an ``.npz`` file before and while it reads it, and refuses it with one line that names
the file, the problem and the fix:

1. the path is a file (a folder is called a folder, a missing path a missing file);
2. it is a zip archive whose members are all ``.npy`` arrays;
3. each member's ``.npy`` header is read first: its dtype holds no Python objects (nothing is unpickled), its
   declared size fits in what the member holds, and the declared sizes of all members together fit in the
   memory budget (:func:`stability_nav.limits.check_allocation`), so a header that declares 40 GB is refused
   before anything is allocated;
4. the declared keys, kinds and shapes match the caller's :data:`Schema` (required keys present, a number where
   a number is expected, one value where one value is expected);
5. only then is the data read, member by member, with the zip's CRC-32 checked at the end of each member.

>>> data = load_npz("costmap.npz", {"resolution": Field("number", "scalar")}, "cost map", error=CostmapError)
"""

from __future__ import annotations

import math
import os
import zipfile
import zlib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stability_nav.errors import ConfigError, NpzContentError
from stability_nav.limits import check_allocation

#: dtype kinds of each :class:`Field` kind.
KINDS: dict[str, str] = {"number": "iuf", "integer": "iu", "text": "US", "any": "biufcUSmMV"}

_KIND_TEXT = {"number": "numbers", "integer": "integers", "text": "text", "any": "an array"}


@dataclass(frozen=True)
class Field:
    """What one member of an npz file must be.

    Attributes:
        kind: ``"number"`` (integer or float), ``"integer"``, ``"text"`` or ``"any"`` (any non-object dtype).
        shape: None (any), ``"scalar"`` (exactly one value, of any number of dimensions), or a tuple of
            lengths with None for any length (``(None, None)``: a 2-D array).
        required: The member must be present.
    """

    kind: str = "any"
    shape: tuple[int | None, ...] | str | None = None
    required: bool = True


#: Member name (without ``.npy``) -> :class:`Field`; a name ending in ``*`` matches every member with that prefix.
Schema = Mapping[str, Field]


@dataclass(frozen=True)
class _Header:
    name: str
    shape: tuple[int, ...]
    dtype: np.dtype
    data_bytes: int  # bytes the member holds after its header


def _read_header(zf: zipfile.ZipFile, info: zipfile.ZipInfo) -> _Header:
    name = info.filename[:-4]
    try:
        with zf.open(info) as fh:
            version = np.lib.format.read_magic(fh)
            if version == (1, 0):
                shape, _, dtype = np.lib.format.read_array_header_1_0(fh)
            else:  # 2.0 and 3.0 share the layout (3.0 allows utf-8 field names)
                shape, _, dtype = np.lib.format.read_array_header_2_0(fh)
            held = info.file_size - fh.tell()
    except (OSError, EOFError, zipfile.BadZipFile, zlib.error) as err:
        raise NpzContentError(f"member {name!r} is corrupt ({err})") from err
    except ValueError as err:
        raise NpzContentError(f"member {name!r} has no valid .npy header ({err})") from err
    return _Header(name, tuple(int(n) for n in shape), dtype, held)


def _declared_bytes(h: _Header) -> int:
    return math.prod(h.shape) * h.dtype.itemsize


def _headers(zf: zipfile.ZipFile) -> list[_Header]:
    out = []
    for info in zf.infolist():
        if not info.filename.endswith(".npy"):
            raise NpzContentError(f"it holds {info.filename!r}, which is not an .npy array")
        h = _read_header(zf, info)
        if h.dtype.hasobject:
            raise NpzContentError(f"member {h.name!r} holds Python objects ({h.dtype}), which are never unpickled")
        out.append(h)
    return out


def _field_for(schema: Schema, name: str) -> Field | None:
    if name in schema:
        return schema[name]
    for key, f in schema.items():
        if key.endswith("*") and name.startswith(key[:-1]):
            return f
    return None


def _shape_problem(h: _Header, want: tuple[int | None, ...] | str | None) -> str:
    if want is None:
        return ""
    if want == "scalar":
        n = math.prod(h.shape)
        return "" if n == 1 else f"member {h.name!r} holds {n} values (shape {h.shape}), expected one value"
    ok = len(h.shape) == len(want) and all(w is None or w == n for w, n in zip(want, h.shape, strict=False))
    text = "(" + ", ".join("N" if w is None else str(w) for w in want) + ("," if len(want) == 1 else "") + ")"
    return "" if ok else f"member {h.name!r} has shape {h.shape}, expected {text}"


def _check_schema(headers: list[_Header], schema: Schema) -> None:
    names = [h.name for h in headers]
    missing = [k for k, f in schema.items() if f.required and not k.endswith("*") and k not in names]
    if missing:
        raise NpzContentError(f"it lacks {missing} (it holds {sorted(names)})")
    for h in headers:
        f = _field_for(schema, h.name)
        if f is None:
            continue
        if h.dtype.kind not in KINDS[f.kind]:
            raise NpzContentError(f"member {h.name!r} is of dtype {h.dtype}, expected {_KIND_TEXT[f.kind]}")
        problem = _shape_problem(h, f.shape)
        if problem:
            raise NpzContentError(problem)


def _read_members(zf: zipfile.ZipFile) -> dict[str, np.ndarray]:
    out = {}
    for info in zf.infolist():
        name = info.filename[:-4]
        try:
            with zf.open(info) as fh:
                out[name] = np.lib.format.read_array(fh, allow_pickle=False)
                fh.read(1)  # reach the member's end, where the zip checks its CRC-32
        except (ValueError, OSError, EOFError, zipfile.BadZipFile, zlib.error) as err:
            raise NpzContentError(f"member {name!r} is corrupt ({err})") from err
    return out


def _check_format(zf: zipfile.ZipFile, headers: list[_Header], key: str, expected: str, what: str) -> None:
    h = next((h for h in headers if h.name == key), None)
    found = ""
    if h is not None and h.dtype.kind in "US" and math.prod(h.shape) == 1 and h.data_bytes <= 4096:
        with zf.open(f"{key}.npy") as fh:
            found = str(np.lib.format.read_array(fh, allow_pickle=False).reshape(-1)[0])
    if found != expected:
        raise NpzContentError(f"it is not a {what} file (format {found!r}, expected {expected!r})")


def load_npz(
    path: str | os.PathLike,
    schema: Schema,
    what: str = "npz",
    *,
    error: type[Exception] = ConfigError,
    missing_error: type[Exception] | None = None,
    fix: str = "write it again",
    file_format: tuple[str, str] | None = None,
) -> dict[str, np.ndarray]:
    """All arrays of a checked npz file, by member name (see the module docstring for the checks).

    Args:
        path: The ``.npz`` file.
        schema: The members the caller needs (:data:`Schema`); members it does not name get the generic checks.
        what: What the file is, for messages (``"cost map"``).
        error: Exception raised for a bad file (a StabilityNavError).
        missing_error: Exception raised for a path that does not exist (default ``error``).
        fix: What the user can do, ending the message (``"rebuild it with `stability-nav costmap build`"``).
        file_format: ``(key, value)``: the file must hold this text under ``key`` (checked before the schema, so
            a foreign file is called foreign rather than incomplete).

    Returns:
        ``{name: array}``, the same arrays ``numpy.load(path, allow_pickle=False)`` gives for a good file.

    Raises:
        error: Any problem of steps 1-5 (the memory budget's too), in one line naming the file.
    """
    path = Path(path)
    where = f"{what[:1].upper()}{what[1:]} file {str(path)!r}"
    if not path.exists():
        raise (missing_error or error)(f"{where} does not exist; {fix}.")
    if path.is_dir():
        raise error(f"{where} is a folder, not a {what} file; pass the .npz file itself.")
    try:
        with zipfile.ZipFile(path) as zf:
            headers = _headers(zf)
            total = sum(_declared_bytes(h) for h in headers)
            try:
                check_allocation(f"{where} declares arrays that", total, f"{fix}, or check the file is the right one")
            except ConfigError as err:
                raise error(str(err)) from None
            for h in headers:
                if _declared_bytes(h) > h.data_bytes:
                    raise NpzContentError(
                        f"member {h.name!r} declares {h.shape} {h.dtype} ({_declared_bytes(h)} bytes) but holds "
                        f"{h.data_bytes} bytes (truncated)"
                    )
            if file_format is not None:
                _check_format(zf, headers, *file_format, what)
            _check_schema(headers, schema)
            return _read_members(zf)
    except NpzContentError as err:
        raise error(f"{where}: {err}; {fix}.") from None
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError) as err:
        raise error(f"{where} is corrupt or not an .npz archive (truncated, or not a zip: {err}); {fix}.") from None
