"""One task runner for every batch job (simulate, label, dataset): in this process, a process pool or Ray.

:func:`run_tasks` calls ``fn(task)`` for each task and returns one :class:`TaskResult` per task, **in task
order** whatever order they finish in::

    results = run_tasks(label_one, tasks, jobs=4, desc="label", unit="recording")
    for r in results:
        print(r.label, r.value if r.ok else f"failed: {r.error}")

* ``jobs <= 1`` (or a single task) runs everything here, one after another; otherwise ``min(jobs, len(tasks))``
  worker processes are started with the ``spawn`` method (safe with MuJoCo, OpenGL and torch threads). ``fn``
  and the tasks must then be picklable: a module-level function (or a ``functools.partial`` of one) and
  plain data, e.g. frozen dataclasses.
* Errors: an exception of a type in ``catch`` (default: the project's own
  :class:`~stability_nav.errors.StabilityNavError`) is captured in its task's result and the other tasks go
  on; any other exception (a bug, ``KeyboardInterrupt``) cancels the tasks not yet started and is re-raised
  in the caller. Pass ``catch=()`` to let every error stop the run.
* Warnings raised while a task runs are captured (``capture_warnings=True``) and returned as one-line
  ``notes``, each distinct message once, so the caller reports them per task and workers do not interleave
  them on stderr.
* Progress: a tqdm bar over the tasks on stderr named ``desc`` (``None``: no bar; tqdm hides it when
  stderr is not a terminal), and ``on_result(result)`` called in this process as each task finishes.
* ``cluster="auto"`` or a Ray address (``host:port``, ``ray://host:port``) runs each task as a Ray task
  (1 CPU each, all submitted at once; ``jobs`` is not used) instead: the same ordered results, captured
  errors and notes. ``"auto"`` joins the cluster of ``RAY_ADDRESS`` or of ``ray start`` on this machine, else
  starts a local instance for the run; a Ray session already initialised in this process is used as it is.
  Ray is the optional extra ``pip install 'stability-nav[cluster]'``; every node needs stability-nav
  installed, and tasks that write files need the output folder on a file system all nodes share. Worker
  processes get this process's :data:`FORWARDED_ENV` variables.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import queue
import signal
import threading
import warnings
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

from tqdm import tqdm

from stability_nav.errors import ConfigError, StabilityNavError
from stability_nav.io.validate import one_line

T = TypeVar("T")
R = TypeVar("R")

#: Start method of worker processes (``fork`` is unsafe with OpenGL contexts and threaded libraries).
START_METHOD = "spawn"

#: Environment variables a Ray instance started here hands to its workers (headless rendering, threads).
FORWARDED_ENV = ("MUJOCO_GL", "PYOPENGL_PLATFORM", "OMP_NUM_THREADS")

#: How to get Ray, in the error when it is missing.
RAY_INSTALL_HINT = "pip install 'stability-nav[cluster]' (or pip install 'ray>=2.9')"


@dataclass(frozen=True)
class TaskResult(Generic[R]):
    """What one task gave.

    Attributes:
        task: The task, as passed in.
        label: Its name in progress and messages (``label(task)``).
        value: ``fn(task)``'s return value; None when it failed.
        error: The captured exception (an instance of a ``catch`` type); None when it succeeded.
        notes: Distinct warning messages the task raised, one line each, in the order first raised.
    """

    task: Any
    label: str
    value: R | None = None
    error: BaseException | None = None
    notes: tuple[str, ...] = ()

    @property
    def ok(self) -> bool:
        """Whether the task finished without a captured error."""
        return self.error is None


def in_process(jobs: int, n_tasks: int) -> bool:
    """Whether :func:`run_tasks` runs ``n_tasks`` tasks in this process (no pool) for ``jobs``."""
    return jobs <= 1 or n_tasks <= 1


def _call(
    fn: Callable[[Any], Any], task: Any, catch: tuple[type[BaseException], ...], capture_warnings: bool
) -> tuple[Any, BaseException | None, tuple[str, ...]]:
    """``(value, error, notes)`` of ``fn(task)``; runs in a worker or in this process."""
    value, error = None, None
    with warnings.catch_warnings(record=capture_warnings) as caught:
        if capture_warnings:
            warnings.simplefilter("always")
        try:
            value = fn(task)
        except catch as err:
            error = err
    notes = tuple(dict.fromkeys(one_line(w.message) for w in caught or ()))
    return value, error, notes


def run_tasks(
    fn: Callable[[T], R],
    tasks: Sequence[T],
    *,
    jobs: int = 1,
    desc: str | None = "tasks",
    unit: str = "task",
    label: Callable[[T], str] = str,
    catch: tuple[type[BaseException], ...] = (StabilityNavError,),
    capture_warnings: bool = True,
    on_result: Callable[[TaskResult[R]], None] | None = None,
    cluster: str | None = None,
    fresh_process: bool = False,
) -> list[TaskResult[R]]:
    """Run ``fn(task)`` for every task, here, over ``jobs`` processes or on Ray; results in task order.

    Args:
        fn: The work for one task (module-level, or a ``functools.partial`` of one, when ``jobs > 1``).
        tasks: The tasks (picklable when ``jobs > 1``).
        jobs: Worker processes; ``<= 1`` runs in this process.
        desc: Name of the progress bar; None shows none.
        unit: What a task is, for the progress bar (``"recording"``, ``"trial"``).
        label: Short name of a task, for the progress bar and :attr:`TaskResult.label`.
        catch: Exception types captured per task; others stop the run and are re-raised here.
        capture_warnings: Return warnings as :attr:`TaskResult.notes` instead of letting them through.
        on_result: Called with each result as its task finishes (in finishing order), in this process.
        cluster: ``"auto"`` or a Ray address: run the tasks on Ray (see the module docstring); None: locally.
        fresh_process: Run every task in a worker process started for it alone (with ``jobs <= 1`` one worker at
            a time), so no task sees process-wide state another left behind: e.g. OMPL's generator, which takes
            its seed once per process, draws the same for a task whatever ran before it and whatever ``jobs``.

    Returns:
        One result per task, in the order of ``tasks``.

    Raises:
        Exception: The first exception of a type not in ``catch``, after cancelling the tasks not started.
        ConfigError: ``cluster`` is given and Ray is not installed, or the cluster cannot be reached.
    """
    tasks = list(tasks)
    ray = check_cluster(cluster)
    results: list[TaskResult[R] | None] = [None] * len(tasks)
    with tqdm(total=len(tasks), desc=desc, unit=unit, disable=None if desc else True) as bar:

        def finish(i: int, outcome: tuple[Any, BaseException | None, tuple[str, ...]]) -> None:
            value, error, notes = outcome
            results[i] = result = TaskResult(tasks[i], label(tasks[i]), value, error, notes)
            bar.set_postfix_str(result.label)
            bar.update(1)
            if on_result is not None:
                on_result(result)

        if ray is not None:
            _run_ray(ray, cluster, fn, tasks, catch, capture_warnings, finish, fresh_process)
        elif fresh_process:
            _run_pool(fn, tasks, max(1, min(jobs, len(tasks))), catch, capture_warnings, finish, tasks_per_worker=1)
        elif in_process(jobs, len(tasks)):
            for i, task in enumerate(tasks):
                finish(i, _call(fn, task, catch, capture_warnings))
        else:
            _run_pool(fn, tasks, min(jobs, len(tasks)), catch, capture_warnings, finish)
    return [r for r in results if r is not None]


def _run_pool(
    fn: Callable[[Any], Any],
    tasks: Sequence[Any],
    workers: int,
    catch: tuple[type[BaseException], ...],
    capture_warnings: bool,
    finish: Callable[[int, tuple], None],
    tasks_per_worker: int | None = None,
) -> None:
    pool = ProcessPoolExecutor(
        max_workers=workers,
        mp_context=mp.get_context(START_METHOD),
        initializer=_ignore_interrupt,
        max_tasks_per_child=tasks_per_worker,
    )
    try:
        with _interrupt_ignored():  # the workers start here and inherit it: no traceback of theirs on Ctrl-C
            futures: dict[Future, int] = {
                pool.submit(_call, fn, task, catch, capture_warnings): i for i, task in enumerate(tasks)
            }
        for fut in as_completed(futures):
            finish(futures[fut], fut.result())  # re-raises an uncaught worker error here
    except KeyboardInterrupt:  # Ctrl-C: the workers (which ignore it) are stopped, not waited for
        for proc in list((getattr(pool, "_processes", None) or {}).values()):
            proc.terminate()
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


@contextlib.contextmanager
def _interrupt_ignored() -> Iterator[None]:
    """SIGINT blocked for the block (processes started in it inherit the mask); a Ctrl-C meanwhile comes after."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


def _ignore_interrupt() -> None:
    """Pool worker set-up: Ctrl-C reaches the whole process group, but only the parent handles it."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def check_cluster(cluster: str | None):
    """The ``ray`` module when ``cluster`` is given (checked before any work), else None.

    Raises:
        ConfigError: ``cluster`` is empty, or Ray is not installed (with :data:`RAY_INSTALL_HINT`).
    """
    if cluster is None:
        return None
    if not str(cluster).strip():
        raise ConfigError("--ray needs 'auto' or a Ray cluster address (host:port or ray://host:port).")
    try:
        import ray
    except ImportError as err:
        raise ConfigError(f"--ray {cluster} needs Ray, which is not installed; {RAY_INSTALL_HINT}.") from err
    return ray


def _connect(ray, cluster: str) -> bool:
    """Initialise Ray for ``cluster`` unless this process already is; whether this call initialised it."""
    if ray.is_initialized():
        return False
    env = {k: os.environ[k] for k in FORWARDED_ENV if k in os.environ}
    try:
        ray.init(
            address=None if cluster == "auto" else cluster,
            runtime_env={"env_vars": env} if env else None,
            include_dashboard=False,
            logging_level="WARNING",
            log_to_driver=True,
        )
    except (ConnectionError, ValueError, RuntimeError) as err:
        raise ConfigError(
            f"Cannot reach the Ray cluster {cluster!r} ({one_line(err)}); start one with `ray start --head` "
            "or pass --ray auto for a local instance."
        ) from err
    return True


#: Longest wait (s) for force-cancelled Ray tasks to end after a failure, so a following call does not race
#: the killing of their workers (Ray's cancel is asynchronous).
CANCEL_SETTLE_S = 10.0


def _run_ray(
    ray,
    cluster: str,
    fn: Callable[[Any], Any],
    tasks: Sequence[Any],
    catch: tuple[type[BaseException], ...],
    capture_warnings: bool,
    finish: Callable[[int, tuple], None],
    fresh_process: bool = False,
) -> None:
    started = _connect(ray, cluster)
    try:
        # max_calls=1: Ray retires the worker after the task, so the next starts in a new process
        remote = ray.remote(num_cpus=1, max_retries=0, **({"max_calls": 1} if fresh_process else {}))(_call)
        fn_ref = ray.put(fn)
        pending = {remote.remote(fn_ref, task, catch, capture_warnings): i for i, task in enumerate(tasks)}
        try:
            while pending:
                (ref,), _ = ray.wait(list(pending), num_returns=1)
                i = pending.pop(ref)
                try:
                    outcome = ray.get(ref)
                except ray.exceptions.RayTaskError as err:  # an error outside ``catch``: the task's own
                    raise (err.cause if isinstance(err.cause, BaseException) else err) from None
                finish(i, outcome)
        finally:
            for ref in pending:
                ray.cancel(ref, force=True)
            if pending:  # let the kills land before the caller schedules more work on the same workers
                ray.wait(list(pending), num_returns=len(pending), timeout=CANCEL_SETTLE_S)
    finally:
        if started:
            ray.shutdown()


_END = object()


class _Producer(threading.Thread):
    """Iterates a source into a bounded queue until it ends, fails or :attr:`stop` is set."""

    def __init__(self, items: Iterable, depth: int) -> None:
        super().__init__(name="prefetch", daemon=True)
        self.items, self.queue, self.stop = items, queue.Queue(maxsize=depth), threading.Event()

    def put(self, item) -> bool:
        while not self.stop.is_set():
            try:
                self.queue.put(item, timeout=0.05)
                return True
            except queue.Full:
                continue
        return False

    def run(self) -> None:
        it = iter(self.items)
        try:
            for item in it:
                if not self.put((True, item)):
                    return
            self.put((True, _END))
        except BaseException as err:  # noqa: BLE001 - handed to the consumer
            self.put((False, err))
        finally:
            if hasattr(it, "close"):
                it.close()


def prefetch(items: Iterable[T], depth: int = 4) -> Iterator[T]:
    """Iterate ``items`` on a background thread, ``depth`` items ahead of the caller, in the same order.

    For I/O-bound sources whose work releases the GIL (bag reads, ``cv2.imdecode``) consumed by work that also
    releases it (``detectMarkers``): the two overlap. An exception raised by the source is re-raised here, at
    the position where it happened; closing this iterator early (``break``, an error in the caller) stops the
    thread and closes the source's generator.
    """
    if depth < 1:
        raise ValueError(f"prefetch depth must be >= 1, got {depth!r}.")
    producer = _Producer(items, depth)
    producer.start()
    try:
        while True:
            ok, item = producer.queue.get()
            if not ok:
                raise item
            if item is _END:
                return
            yield item
    finally:
        producer.stop.set()
        producer.join()
