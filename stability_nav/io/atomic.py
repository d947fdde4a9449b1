"""Atomic file output: write beside the target, then ``os.replace``; nothing half-written is ever left.

Every writer of the project goes through here: :func:`atomic_path` (a library writes to a path),
:func:`atomic_open` (we write to a file object) and :func:`atomic_write_texts` (several text files that
appear together or not at all).

Files get mode 0644 (``tempfile.mkstemp`` alone would leave them readable by the owner only).
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator, Sequence
from contextlib import ExitStack, contextmanager
from pathlib import Path
from typing import IO

FILE_MODE = 0o644


@contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; it replaces ``path`` only if the block succeeds.

    The temporary name keeps the target's suffix, so libraries that pick a format from it still work.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=f".tmp{path.suffix}")
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, FILE_MODE)
        os.replace(tmp, path)
    finally:
        Path(tmp).unlink(missing_ok=True)


@contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "wb") -> Iterator[IO]:
    """``open()`` for writing that replaces ``path`` only once the file is complete."""
    with atomic_path(path) as tmp, open(tmp, mode) as fh:
        yield fh


def atomic_write_texts(files: Sequence[tuple[str | os.PathLike, str]]) -> list[Path]:
    """Write every ``(path, text)``: all to temporary files first, then each renamed over its target.

    An error while writing the temporary files (disk full, no permission, no such folder) leaves every
    target unchanged and removes the temporary files; only a failing rename (a folder where a target file
    should be) can leave the targets renamed before it replaced.

    Returns:
        The target paths, in order.

    Raises:
        OSError: As raised by the file system.
    """
    with ExitStack() as stack:
        for path, text in files:
            stack.enter_context(atomic_path(path)).write_text(text)
    return [Path(path) for path, _ in files]
