"""Output locations: one policy for every writer, checked before the work, locked, staged, swapped in on success.

Every command that writes goes through :func:`writes_output` (applied to the command where it is defined, and
required by the CLI's registration for every command with an ``--out`` option); library functions that write
a folder or a file set go through :func:`staged_output` themselves, which is a no-op when the CLI has already
staged their output. The steps, in order, all before any work:

1. **Location.** ``kind="file"``: the path must not be a folder; ``kind="dir"``: it must not be a file. The
   nearest existing ancestor must be a folder (not a file) that can be written, and not on a virtual file
   system (``/proc``, ``/sys``, ``/dev``). Else :class:`ConfigError`.
2. **Earlier results.** Without ``overwrite``, any result that exists is an :class:`OutputExistsError`
   ("pass --overwrite"): for a file its path and its side files (``costmap build``'s ``<stem>_terrain.npz``),
   for a folder the ``results`` named (default: any entry in it).
3. **Lock.** Missing parent folders are created, then an exclusive ``fcntl.flock`` is taken on
   ``.<name>.stability-nav.lock`` beside the output. A second run into the same output is refused at once with
   :class:`OutputBusyError`, naming the holder's pid. The kernel releases the lock when the holder exits or is
   killed; the lock file is removed on exit.
4. **Staging.** The run writes into a hidden folder beside the output (``.<name>.<random>.stage``): a folder
   output is created there under its own name; a file output and its side files are written there. Stage folders
   of the same output that a killed run left behind are removed first (no live run holds the lock then).
5. **Swap-in on success.** The staged entries are renamed into place (same file system: each is one rename).
   A folder that did not exist is renamed whole; into an existing folder the staged entries are moved, and
   with ``overwrite`` earlier results the run did not write again are removed (``replace_all``: every earlier
   entry is). ``required`` names entries that must exist for a run to count as done (``rl train``'s
   ``policy.zip``).
6. **Failure or interrupt.** The staging folder, and the parent folders this run created, are removed: the
   output and its parent are as they were.

``stage=False`` (``simulate``, whose bags are each committed atomically and kept for ``--resume``) runs steps
1-3 and 6 and writes in place. :func:`prepare_output` is that unstaged form as a context manager.

Set :data:`PAUSE_ENV` to a number of seconds to make the staging step wait that long before the swap-in
(the tests interrupt a run there).
"""

from __future__ import annotations

import contextlib
import fcntl
import functools
import inspect
import os
import re
import shutil
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from stability_nav.errors import ConfigError, OutputBusyError, OutputExistsError

#: Suffix of the lock file beside a locked output (``.<name>.stability-nav.lock``).
LOCK_NAME = ".stability-nav.lock"

#: Seconds the staging step waits before the swap-in when set (a point at which tests interrupt a run).
PAUSE_ENV = "STABILITY_NAV_PAUSE_BEFORE_SWAP"

KINDS = ("file", "dir")

#: File systems no output may be written to.
VIRTUAL_ROOTS = ("/proc", "/sys", "/dev")

_STAGED: dict[Path, Path] = {}  # staged path -> final path, while a staged run is active in this process


def lock_path_for(path: Path, kind: str = "dir") -> Path:
    """Where the lock of output ``path`` lives (beside it, for files and folders alike)."""
    path = Path(path)
    return path.parent / f".{path.name}{LOCK_NAME}"


def final_path(path: str | os.PathLike) -> Path:
    """The output a staged path will become (``path`` itself when it is not staged): for messages."""
    path = Path(path)
    if path in _STAGED:
        return _STAGED[path]
    for staged, final in _STAGED.items():  # a file inside a staged folder, or a side file beside a staged file
        base = staged if staged.is_dir() else staged.parent
        if path.is_relative_to(base):
            return (final if staged.is_dir() else final.parent) / path.relative_to(base)
    return path


def is_staged(path: str | os.PathLike) -> bool:
    """Whether ``path`` is an output staged by :func:`staged_output` in this process."""
    return Path(path) in _STAGED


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
    real = os.path.realpath(path)
    if any(real == root or real.startswith(root + os.sep) for root in VIRTUAL_ROOTS):
        raise ConfigError(
            f"{option} {str(path)!r} is on a virtual file system ({real.split(os.sep)[1]!r}); choose a folder on disk."
        )
    base = _nearest_existing(path.parent)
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
        names = ", ".join(repr(p.name) for p in existing[:3]) + (", ..." if len(existing) > 3 else "")
        n = len(existing)
        raise OutputExistsError(
            f"{option} would replace {n} earlier result{'s' if n > 1 else ''} in {str(existing[0].parent)!r} "
            f"({names}); pass --overwrite to replace {'them' if n > 1 else 'it'} or choose another {option}."
        )


def _names(names: Sequence[str]) -> str:
    return ", ".join(names[:3]) + (", ..." if len(names) > 3 else "")


def _folder_results(path: Path, overwrite: bool, option: str) -> None:
    """Default results of a folder output: every entry in it."""
    names = sorted(p.name for p in path.iterdir()) if path.is_dir() else []
    if names and not overwrite:
        raise OutputExistsError(
            f"{option} {str(path)!r} already holds results ({_names(names)}); pass --overwrite to replace them or "
            f"choose another {option}."
        )


def check_owned_folder(
    path: Path, owned: Sequence[str], writer: str, results: str, overwrite: bool, option: str = "--out"
) -> None:
    """Refuse a folder output that a command replaces whole: entries it does not write (always), or its own
    earlier results without ``overwrite``.

    Args:
        path: The output folder (it may not exist yet).
        owned: The names of the entries ``writer`` writes.
        writer: Who writes it, for the messages (e.g. ``"the demo"``).
        results: What its results are called (e.g. ``"demo results"``).

    Raises:
        ConfigError: The folder holds entries ``writer`` did not write.
        OutputExistsError: It holds ``writer``'s results and ``overwrite`` is False.
    """
    if not path.is_dir():
        return
    names = sorted(p.name for p in path.iterdir())
    foreign = [n for n in names if n not in owned]
    if foreign:
        raise ConfigError(
            f"{option} {str(path)!r} holds files {writer} did not write ({_names(foreign)}); {writer} replaces the "
            f"whole folder, so choose a new or empty {option}."
        )
    if names and not overwrite:
        raise OutputExistsError(
            f"{option} {str(path)!r} already holds {results} ({_names(names)}); pass --overwrite to replace "
            f"them or choose another {option}."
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
def _locked(path: Path, option: str, created: list[Path]) -> Iterator[None]:
    """Create the missing parents of ``path`` (appended to ``created``) and hold its lock."""
    created.extend(_make_dirs(path.parent, option))
    lock = lock_path_for(path)
    fd = _acquire(lock, path, option)
    try:
        yield
    finally:
        with contextlib.suppress(OSError):
            lock.unlink()
        os.close(fd)


def _stale_stages(path: Path) -> list[Path]:
    """Stage folders of ``path`` left beside it by runs that were killed before they could remove them (a
    ``SIGKILL`` or an unhandled ``SIGTERM``): called under the output's lock, which no live run of it holds then."""
    pattern = re.compile(rf"\.{re.escape(path.name)}\.[A-Za-z0-9_]{{8}}\.stage")
    try:
        return [p for p in path.parent.iterdir() if pattern.fullmatch(p.name) and p.is_dir()]
    except OSError:
        return []


def _make_stage(path: Path, kind: str, option: str) -> tuple[Path, Path]:
    """``(stage folder, staged output)`` beside ``path``, after removing stale ones (:func:`_stale_stages`)."""
    for old in _stale_stages(path):
        shutil.rmtree(old, ignore_errors=True)
    try:
        stage = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".stage", dir=path.parent))
    except OSError as err:
        raise ConfigError(
            f"{option} {str(path)!r} cannot be written ({type(err).__name__}: {err}); choose another {option}."
        ) from err
    staged = stage / path.name
    if kind == "dir":
        staged.mkdir()
    return stage, staged


def _move(src: Path, dst: Path, trash: Path) -> None:
    """Rename ``src`` to ``dst``; an existing folder ``dst`` is moved into ``trash`` first."""
    if dst.is_dir() and not dst.is_symlink():
        os.rename(dst, trash / f"{dst.name}.{len(os.listdir(trash))}")
    os.replace(src, dst)


def _discard(path: Path, trash: Path) -> None:
    if os.path.lexists(path):
        os.rename(path, trash / f"{path.name}.{len(os.listdir(trash))}")


@dataclass(frozen=True)
class _Swap:
    kind: str
    overwrite: bool
    results: tuple[Path, ...] | None
    replace_all: bool
    required: tuple[str, ...]


def _ready(staged: Path, path: Path, how: _Swap) -> None:
    """Wait :data:`PAUSE_ENV` seconds if set; raise ConfigError if a ``required`` entry is missing."""
    pause = os.environ.get(PAUSE_ENV)
    if pause:
        time.sleep(float(pause))
    missing = [n for n in how.required if not (staged / n).exists()]
    if missing:
        raise ConfigError(f"The run wrote no {missing[0]}, so {str(path)!r} was left as it was; run it again.")


def _swap_in(stage: Path, staged: Path, path: Path, how: _Swap) -> None:
    """Rename the staged output into place (step 5 of the module docstring)."""
    _ready(staged, path, how)
    trash = stage / ".trash"
    trash.mkdir()
    if how.kind == "file":
        for p in sorted(stage.iterdir(), key=lambda p: p == staged):  # side files first, the output last
            if p != trash:
                _move(p, path.parent / p.name, trash)
        return
    if not path.exists():
        os.rename(staged, path)
        return
    written = {p.name for p in staged.iterdir()}
    if how.overwrite:
        old = list(path.iterdir()) if how.replace_all or how.results is None else list(how.results)
        for p in old:
            if p.name not in written:
                _discard(p, trash)
    for p in sorted(staged.iterdir()):
        _move(p, path / p.name, trash)


@contextlib.contextmanager
def staged_output(
    path: str | os.PathLike,
    *,
    kind: str = "file",
    overwrite: bool = False,
    results: Sequence[str | os.PathLike] | None = None,
    option: str = "--out",
    check: Callable[[Path, bool], Any] | None = None,
    replace_all: bool = False,
    required: Sequence[str] = (),
    stage: bool = True,
) -> Iterator[Path]:
    """Check, lock and stage one output; yields the path to write to (see the module docstring).

    Args:
        path: The output file or folder.
        kind: ``"file"`` or ``"dir"``.
        overwrite: Replace earlier results instead of refusing.
        results: Paths that count as earlier results (default: the file and nothing else; for a folder, any
            entry in it). For a file, its side files belong here too.
        option: How the caller names the location in messages (``"--out"``, ``"--figure"``).
        check: ``check(path, overwrite)`` runs before the lock and again under it (a command's own rule).
        replace_all: With ``overwrite``, the run's folder replaces every earlier entry.
        required: Entries of a folder output without which the run is not done (nothing is swapped in).
        stage: False writes in place (steps 1-3 and 6 only).

    Yields:
        The staged path (``path`` itself with ``stage=False``, or when ``path`` is already staged).

    Raises:
        ConfigError: A file where a folder is expected (or the reverse), or a place that cannot be written.
        OutputExistsError: Earlier results exist and ``overwrite`` is False.
        OutputBusyError: Another run holds the output's lock.
    """
    if is_staged(path):
        yield Path(path)
        return
    path = _check(path, kind, overwrite, results, option, check)
    created: list[Path] = []
    ok = False
    try:
        with _locked(path, option, created):
            if check is not None:
                check(path, overwrite)  # again under the lock: another run may have finished meanwhile
            if not stage:
                if kind == "dir":  # written in place: the folder is this run's to remove again if left empty
                    created.extend(_make_dirs(path, option))
                yield path
            else:
                how = _Swap(kind, overwrite, _paths(results), replace_all, tuple(required))
                yield from _staged(path, kind, option, how)
        ok = True
    finally:
        if not ok:  # after the lock file is gone
            _remove_empty(created)


def _paths(results) -> tuple[Path, ...] | None:
    return None if results is None else tuple(Path(p) for p in results)


def _check(path, kind, overwrite, results, option, check) -> Path:
    path = check_location(path, kind, option)
    if check is not None:
        check(path, overwrite)
    if results is not None:
        check_results([Path(p) for p in results], overwrite, option)
    elif kind == "file":
        check_results([path], overwrite, option)
    else:
        _folder_results(path, overwrite, option)
    return path


def _staged(path: Path, kind: str, option: str, how: _Swap) -> Iterator[Path]:
    stage, staged = _make_stage(path, kind, option)
    _STAGED[staged] = path
    try:
        yield staged
        _swap_in(stage, staged, path, how)
    finally:
        _STAGED.pop(staged, None)
        shutil.rmtree(stage, ignore_errors=True)


@contextlib.contextmanager
def prepare_output(
    path: str | os.PathLike,
    *,
    kind: str = "file",
    overwrite: bool = False,
    results: Sequence[str | os.PathLike] | None = None,
    option: str = "--out",
) -> Iterator[Path]:
    """The unstaged policy (check, lock, clean up created folders on failure); yields ``path`` as a Path."""
    if results is None and kind == "dir":
        results = []
    with staged_output(path, kind=kind, overwrite=overwrite, results=results, option=option, stage=False) as p:
        yield p


# --------------------------------------------------------------------------------------------------------
# The command wrapper
# --------------------------------------------------------------------------------------------------------


Params = dict[str, Any]


@dataclass(frozen=True)
class OutputSpec:
    """How a command's output is checked and staged (see :func:`writes_output`)."""

    kind: str | Callable[[Path], str]
    option: str = "out"
    results: Sequence[str] | Callable[[Path, Params], Sequence[Path]] | None = None
    side_files: Callable[[Path, Params], Sequence[Path]] | None = None
    default: Callable[[Params], Path] | None = None
    check: Callable[[Path, bool], Any] | None = None
    replace_all: bool = False
    required: Sequence[str] = ()
    stage: bool = True
    overwrite: bool | None = None

    def flag(self) -> str:
        return "--" + self.option.replace("_", "-")

    def resolve(self, p: Params) -> tuple[Path | None, dict]:
        """The output path of a call and the keywords of :func:`staged_output` for it."""
        out = p.get(self.option)
        if out is None and self.default is not None:
            out = self.default(p)
        if out is None:
            return None, {}
        out = Path(out)
        kind = self.kind(out) if callable(self.kind) else self.kind
        results: list[Path] | None = None
        if callable(self.results):
            results = list(self.results(out, p))
        elif self.results is not None:
            results = [out / n for n in self.results] if kind == "dir" else [out, *map(Path, self.results)]
        if self.side_files is not None:
            results = [*(results if results is not None else [out] * (kind == "file")), *self.side_files(out, p)]
        overwrite = self.overwrite if self.overwrite is not None else bool(p.get("overwrite", False))
        return out, dict(
            kind=kind,
            overwrite=overwrite,
            results=results,
            option=self.flag(),
            check=self.check,
            replace_all=self.replace_all,
            required=self.required,
            stage=self.stage,
        )


def writes_output(kind: str | Callable[[Path], str] = "dir", **spec: Any) -> Callable:
    """Wrap a command so its output goes through :func:`staged_output` before the command body runs.

    The wrapped command gets the staged path in place of its output parameter (``out``, or ``option``) and
    writes there; it is swapped in when the command returns. Keywords are the fields of :class:`OutputSpec`
    (``results``/``side_files`` callables get the output path and the command's arguments by name).
    """
    output = OutputSpec(kind, **spec)

    def wrap(func: Callable) -> Callable:
        sig = inspect.signature(func)
        if output.option not in sig.parameters:
            raise TypeError(f"{func.__name__} has no parameter {output.option!r} to write to")

        @functools.wraps(func)
        def command(*args: Any, **kwargs: Any) -> Any:
            bound = sig.bind(*args, **kwargs)
            bound.apply_defaults()
            p = dict(bound.arguments)
            out, how = output.resolve(p)
            if out is None:  # an optional output not asked for
                return func(**p)
            with staged_output(out, **how) as staged:
                p[output.option] = staged
                return func(**p)

        command.__output_spec__ = output  # type: ignore[attr-defined]
        return command

    return wrap


def output_spec(func: Callable) -> OutputSpec | None:
    """The :class:`OutputSpec` of a command wrapped by :func:`writes_output`, else None."""
    return getattr(func, "__output_spec__", None)
