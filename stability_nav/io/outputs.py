"""Output locations: checked before the work starts, locked while it runs, no empty folder left on failure.

Every command that writes (``simulate``, ``label``, ``dataset``, ``dataset-stats --figure``, ``train``,
``evaluate``, ``demo``) enters :func:`prepare_output` before any work:

1. **Location.** ``kind="file"``: the path must not be a folder; ``kind="dir"``: it must not be a file. The
   nearest existing ancestor must be a folder (not a file) that can be written. Else :class:`ConfigError`.
2. **Earlier results.** Without ``overwrite``, an existing file target, or any of ``results`` that exists,
   is an :class:`OutputExistsError` ("pass --overwrite").
3. **Lock.** Folders that do not exist yet are created, then an exclusive ``fcntl.flock`` is taken on a
   lock file (``OUT/.stability-nav.lock`` for a folder, ``.<name>.stability-nav.lock`` beside a file). A second
   run into the same output is refused at once with :class:`OutputBusyError`, naming the holder's pid. The
   kernel releases the lock when the holder exits or is killed; the lock file is removed on exit.
4. **Failure.** When the block raises (or is interrupted), the folders this run created are removed again
   if they are empty, so a failed run leaves nothing behind. Files are written atomically
   (:mod:`stability_nav.io.atomic`), so no half-written file remains either.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
from collections.abc import Iterator, Sequence
from pathlib import Path

from stability_nav.errors import ConfigError, OutputBusyError, OutputExistsError

#: Name of the lock file inside a locked output folder.
LOCK_NAME = ".stability-nav.lock"

KINDS = ("file", "dir")


def lock_path_for(path: Path, kind: str) -> Path:
    """Where the lock of output ``path`` lives."""
    return path / LOCK_NAME if kind == "dir" else path.parent / f".{path.name}{LOCK_NAME}"


def _nearest_existing(path: Path) -> Path:
    p = path
    while not os.path.lexists(p) and p != p.parent:
        p = p.parent
    return p


def check_location(path: str | os.PathLike, kind: str = "file", option: str = "--out") -> Path:
    """Raise ConfigError unless ``path`` can become a ``kind`` output (see the module docstring, step 1)."""
    if kind not in KINDS:
        raise ConfigError(f"Output kind {kind!r} is not known; use one of {', '.join(KINDS)}.")
    path = Path(path)
    want = "a folder" if kind == "dir" else "a file"
    if kind == "dir" and path.exists() and not path.is_dir():
        raise ConfigError(f"{option} {str(path)!r} is a file, but {want} is expected here; choose another {option}.")
    if kind == "file" and path.is_dir():
        raise ConfigError(
            f"{option} {str(path)!r} is a folder, but {want} is expected here; name a file, e.g. {str(path / 'out')!r}."
        )
    base = _nearest_existing(path if kind == "dir" else path.parent)
    if not base.is_dir():
        raise ConfigError(
            f"{option} {str(path)!r} cannot be created: {str(base)!r} is a file, not a folder; choose another {option}."
        )
    if not os.access(base, os.W_OK | os.X_OK):
        raise ConfigError(f"{option} {str(path)!r} cannot be written: no write permission in {str(base)!r}.")
    return path


def check_results(results: Sequence[Path], overwrite: bool, option: str = "--out") -> None:
    """Raise OutputExistsError if any of ``results`` exists and ``overwrite`` is False."""
    existing = [p for p in results if os.path.lexists(p)]
    if existing and not overwrite:
        raise OutputExistsError(
            f"Output {str(existing[0])!r} already exists ({len(existing)} of {len(results)} outputs do); "
            f"pass --overwrite to replace it or choose another {option}."
        )


def _make_dirs(folder: Path, option: str) -> list[Path]:
    """Create ``folder`` and its missing parents; return the ones created (outermost first)."""
    missing = []
    p = folder
    while not p.exists():
        missing.append(p)
        p = p.parent
    created = []
    try:
        for d in reversed(missing):
            d.mkdir()
            created.append(d)
    except OSError as err:
        _remove_empty(created)
        raise ConfigError(f"{option} {str(folder)!r} cannot be created ({type(err).__name__}: {err}).") from err
    return created


def _remove_empty(created: Sequence[Path]) -> None:
    for d in reversed(created):
        with contextlib.suppress(OSError):
            d.rmdir()


def _acquire(lock: Path, target: Path, option: str) -> int:
    """An open fd holding an exclusive flock on ``lock`` (retried if the file was replaced meanwhile)."""
    while True:
        try:
            fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as err:
            raise ConfigError(
                f"{option} {str(target)!r} cannot be written ({type(err).__name__}: {err}); choose another {option}."
            ) from err
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "unknown"
            os.close(fd)
            raise OutputBusyError(
                f"{option} {str(target)!r} is in use by another stability-nav run (pid {holder}); wait for it "
                f"to finish or choose another {option}."
            ) from None
        try:
            same = os.path.samestat(os.fstat(fd), os.stat(lock))
        except FileNotFoundError:
            same = False
        if same:  # else the previous holder removed the file between our open and our lock: retry
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
            return fd
        os.close(fd)


@contextlib.contextmanager
def prepare_output(
    path: str | os.PathLike,
    *,
    kind: str = "file",
    overwrite: bool = False,
    results: Sequence[str | os.PathLike] | None = None,
    option: str = "--out",
) -> Iterator[Path]:
    """Check, lock and (on failure) clean up one output location; yields ``path`` as a Path.

    Args:
        path: The output file or folder.
        kind: ``"file"`` or ``"dir"``.
        overwrite: Replace earlier results instead of refusing.
        results: Paths that count as earlier results (default: ``[path]`` for a file, none for a folder).
        option: How the caller names the location in messages (``"--out"``, ``"--figure"``).

    Raises:
        ConfigError: A file where a folder is expected (or the reverse), or a place that cannot be written.
        OutputExistsError: Earlier results exist and ``overwrite`` is False.
        OutputBusyError: Another run holds the output's lock.
    """
    path = check_location(path, kind, option)
    check_results([Path(p) for p in (results if results is not None else [path] * (kind == "file"))], overwrite, option)
    created = _make_dirs(path if kind == "dir" else path.parent, option)
    lock = lock_path_for(path, kind)
    try:
        fd = _acquire(lock, path, option)
    except BaseException:
        _remove_empty(created)
        raise
    ok = False
    try:
        yield path
        ok = True
    finally:
        with contextlib.suppress(OSError):
            lock.unlink()
        os.close(fd)
        if not ok:
            _remove_empty(created)
