"""Running the pipeline over many recordings: in order or over a process pool, with progress and warnings.

A task is a frozen dataclass with a ``source`` (it travels to worker processes); a task function
``fn(task, progress) -> value`` raises a :class:`~stability_nav.errors.StabilityNavError` for a problem with
its recording. :func:`run_tasks` collects values, errors and warnings per task; :func:`settle` decides what
a failure means: an error with one input or ``strict``, else a skipped input.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from stability_nav import parallel
from stability_nav.estimator.labels.c3 import image_frames
from stability_nav.parallel import TaskResult, in_process
from stability_nav.recording import ImageSource, Recording


def source_name(source: object) -> str:
    """Short name of a task source: a path's last part, or that of a recording's ``source``."""
    return Path(str(getattr(source, "source", source))).name


#: Where :func:`settle` reports notes and skipped inputs (``print`` in the CLI).
Log = Callable[[str], None]


class FrameProgress:
    """A frame-level tqdm bar for sequential runs (one recording after another)."""

    def __init__(self) -> None:
        self._bar = tqdm(desc="frames", unit="frame", leave=False, disable=None)

    def start(self, name: str, n_frames: int) -> None:
        self._bar.reset(total=n_frames)
        self._bar.set_postfix_str(name)

    def tick(self) -> None:
        self._bar.update(1)

    def close(self) -> None:
        self._bar.close()


class TickingImages:
    """An :class:`~stability_nav.recording.ImageSource` that calls ``tick()`` after each frame it yields."""

    def __init__(self, inner: ImageSource, tick: Callable[[], None]) -> None:
        self._inner, self._tick = inner, tick

    def __len__(self) -> int:
        return len(self._inner)

    def stamps(self) -> np.ndarray:
        return self._inner.stamps()

    def frames(self) -> Iterator[tuple[int, np.ndarray]]:
        for item in self._inner.frames():
            yield item
            self._tick()

    def lazy_frames(self, grey: bool = False) -> Iterator[tuple[int, Any]]:
        """The inner source's ``lazy_frames(grey)`` (or ``frames()``), ticking as each frame is read."""
        for item in image_frames(self._inner, grey):
            yield item
            self._tick()


def with_progress(recording: Recording, progress: FrameProgress | None) -> Recording:
    if progress is None or recording.images is None:
        return recording
    progress.start(source_name(recording), len(recording.images))
    return dataclasses.replace(recording, images=TickingImages(recording.images, progress.tick))


def run_tasks(
    fn: Callable[..., Any], tasks: Sequence[Any], jobs: int, desc: str, cluster: str | None = None
) -> list[TaskResult]:
    """``fn(task, progress)`` for every task over :func:`stability_nav.parallel.run_tasks`; results in task order.

    A StabilityNavError and the warnings of a task come back in its result; ``progress`` is a frame-level bar
    when the tasks run in this process, None in worker processes.
    """
    progress = FrameProgress() if cluster is None and in_process(jobs, len(tasks)) else None
    try:
        return parallel.run_tasks(
            functools.partial(fn, progress=progress),
            tasks,
            jobs=jobs,
            cluster=cluster,
            desc=desc,
            unit="recording",
            label=lambda task: source_name(task.source),
        )
    finally:
        if progress is not None:
            progress.close()


def settle(results: Sequence[TaskResult], strict: bool, log: Log = print) -> list[TaskResult]:
    """Report notes and skipped inputs through ``log``; return the results that succeeded (maybe none).

    Raises:
        StabilityNavError: With ``strict``, the first failure (in task order).
    """
    failed = [r for r in results if r.error is not None]
    for r in results:
        for note in r.notes:
            log(f"note: {note}")
    if failed and strict:
        raise failed[0].error  # type: ignore[misc]
    for r in failed:
        log(f"skipped {r.task.source}: {r.error}")
    return [r for r in results if r.error is None]
