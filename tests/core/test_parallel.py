"""The one task runner: ordered results, captured project errors and warnings, other errors re-raised."""

from __future__ import annotations

import functools
import time
import warnings

import pytest

from stability_nav.errors import ConfigError, RecordingError
from stability_nav.parallel import TaskResult, in_process, run_tasks


def _work(x: int, delay_s: float = 0.0) -> int:
    """Square ``x``; 3 is a bad input, 4 warns twice with one message, 5 is a bug."""
    time.sleep(delay_s * (6 - x))  # early tasks finish last in a pool
    if x == 3:
        raise RecordingError(f"input {x} is unreadable")
    if x == 4:
        for _ in range(2):
            warnings.warn("dropped 2 samples\nof 10", UserWarning, stacklevel=1)
    if x == 5:
        raise ZeroDivisionError("a bug")
    return x * x


def test_in_this_process_results_errors_and_notes_per_task():
    seen: list[str] = []
    results = run_tasks(
        _work, [0, 1, 2, 3, 4], desc=None, label=lambda x: f"t{x}", on_result=lambda r: seen.append(r.label)
    )
    assert [r.value for r in results] == [0, 1, 4, None, 16]
    assert [r.ok for r in results] == [True, True, True, False, True]
    assert isinstance(results[3].error, RecordingError) and str(results[3].error) == "input 3 is unreadable"
    assert results[4].notes == ("dropped 2 samples of 10",)  # one line, each message once
    assert results[0] == TaskResult(0, "t0", 0, None, ())
    assert seen == ["t0", "t1", "t2", "t3", "t4"]


def test_pool_keeps_task_order_and_captures_errors_and_warnings():
    fn = functools.partial(_work, delay_s=0.15)
    finished: list[int] = []
    results = run_tasks(fn, [0, 1, 3, 4], jobs=2, desc=None, on_result=lambda r: finished.append(r.task))
    assert [r.task for r in results] == [0, 1, 3, 4] and [r.label for r in results] == ["0", "1", "3", "4"]
    assert [r.value for r in results] == [0, 1, None, 16]
    assert isinstance(results[2].error, RecordingError) and "unreadable" in str(results[2].error)
    assert results[3].notes == ("dropped 2 samples of 10",)
    assert sorted(finished) == [0, 1, 3, 4]


@pytest.mark.parametrize("jobs", [1, 2])
def test_an_error_outside_catch_stops_the_run(jobs):
    with pytest.raises(ZeroDivisionError, match="a bug"):
        run_tasks(_work, [1, 5, 2], jobs=jobs, desc=None)
    with pytest.raises(RecordingError, match="input 3"):
        run_tasks(_work, [3], jobs=jobs, desc=None, catch=())


def test_warnings_pass_through_when_not_captured():
    with pytest.warns(UserWarning, match="dropped 2 samples"):
        results = run_tasks(_work, [4], desc=None, capture_warnings=False)
    assert results[0].notes == () and results[0].value == 16


def test_catch_selects_the_captured_types():
    def bad(_):
        raise ConfigError("bad value")

    (r,) = run_tasks(bad, ["x"], desc=None, catch=(ValueError,))  # project errors are ValueErrors too
    assert isinstance(r.error, ConfigError) and r.value is None


#: Process-wide state a task leaves behind (as OMPL's seeded-once generator is): set by :func:`_count_calls`.
_CALLS_IN_THIS_PROCESS = [0]


def _count_calls(_: int) -> tuple[int, int]:
    """(this process's id, how many tasks this process has run, this one included)."""
    import os

    _CALLS_IN_THIS_PROCESS[0] += 1
    return os.getpid(), _CALLS_IN_THIS_PROCESS[0]


@pytest.mark.parametrize("jobs", [1, 2])
def test_fresh_process_runs_every_task_in_a_process_of_its_own(jobs):
    import os

    got = [r.value for r in run_tasks(_count_calls, range(4), jobs=jobs, desc=None, fresh_process=True)]
    assert [n for _, n in got] == [1, 1, 1, 1]  # no task sees another's state, whatever jobs
    assert len({pid for pid, _ in got}) == 4 and os.getpid() not in {pid for pid, _ in got}
    shared = [r.value for r in run_tasks(_count_calls, range(4), jobs=2, desc=None)]
    assert max(n for _, n in shared) > 1  # a plain pool reuses its workers


def test_in_process_rule():
    assert in_process(1, 10) and in_process(4, 1) and in_process(0, 3) and not in_process(2, 2)


def test_a_cluster_without_ray_installed_is_one_config_error_with_the_install_hint(monkeypatch):
    import sys

    from stability_nav.parallel import RAY_INSTALL_HINT, check_cluster

    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    with pytest.raises(ConfigError, match="needs Ray, which is not installed") as err:
        run_tasks(_work, [1, 2], desc=None, cluster="auto")
    assert RAY_INSTALL_HINT in str(err.value) and "\n" not in str(err.value)
    assert check_cluster(None) is None
    with pytest.raises(ConfigError, match="'auto' or a Ray cluster address"):
        check_cluster(" ")


def test_cli_ray_without_ray_is_one_error_line(monkeypatch, tmp_path, capsys):
    import sys

    from stability_nav.app.cli import main

    monkeypatch.setitem(sys.modules, "ray", None)
    for argv in (
        ["label", str(tmp_path / "missing"), "--out", str(tmp_path / "out"), "--ray", "auto"],
        ["dataset", str(tmp_path / "missing"), "--out", str(tmp_path / "d.npz"), "--ray", "auto"],
        ["simulate", "--out", str(tmp_path / "bags"), "--ray", "auto"],
    ):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("ERROR:") and "stability-nav[cluster]" in err[0], err
    assert not (tmp_path / "out").exists() and not (tmp_path / "bags").exists()


def test_prefetch_keeps_order_reraises_where_the_source_failed_and_closes_it_early():
    import threading

    from stability_nav.parallel import prefetch

    assert list(prefetch(range(50), depth=3)) == list(range(50))

    def failing():
        yield 1
        yield 2
        raise RuntimeError("frame 3 is corrupt")

    got = []
    with pytest.raises(RuntimeError, match="frame 3 is corrupt"):
        for x in prefetch(failing()):
            got.append(x)
    assert got == [1, 2]  # everything before the failure arrives first

    closed = threading.Event()

    def endless():
        try:
            i = 0
            while True:
                yield i
                i += 1
        finally:
            closed.set()

    it = prefetch(endless(), depth=2)
    assert [next(it) for _ in range(5)] == [0, 1, 2, 3, 4]
    it.close()  # the caller stops early: the producer stops and the source generator is closed
    assert closed.is_set()
    assert not any(t.name == "prefetch" and t.is_alive() for t in threading.enumerate())
    with pytest.raises(ValueError, match="depth"):
        next(prefetch([1], depth=0))
