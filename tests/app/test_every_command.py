"""Every command of the CLI, enumerated from the typer app, against the output policy of ``io.outputs``.

A command is found by walking ``app.registered_commands`` and ``app.registered_groups``; a new command is
covered without editing this file, except that a command with ``--out`` needs its arguments in
:data:`ARGS` (the test says so). For every command with ``--out``: ``--out`` under a regular file, an
earlier result without ``--overwrite``, and a second run while the output's lock is held each give one
``ERROR:`` line, exit 2, and leave the output and its parent as they were. SIGINT is sent to a subset
(``plan``, ``label-path``, ``rl train``, ``simulate --jobs 2``) running in a subprocess on real inputs, once
it has started working: exit 130, the one line ``ERROR: interrupted.``, nothing changed.

The refusals come from the output policy before any input is read, so the cheap cases use placeholders for
the checkpoint, dataset and run-folder inputs; the simulated bag and the cost map are real.
"""

from __future__ import annotations

import fcntl
import inspect
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from stability_nav.app.cli import app, main
from stability_nav.io.outputs import PAUSE_ENV, lock_path_for, output_spec


def walk(group, prefix: tuple[str, ...] = ()) -> Iterator[tuple[tuple[str, ...], Callable]]:
    """``(command path, callback)`` of every command of a typer app, groups included, recursively."""
    for cmd in group.registered_commands:
        yield (*prefix, cmd.name or cmd.callback.__name__.replace("_", "-")), cmd.callback
    for sub in group.registered_groups:
        yield from walk(sub.typer_instance, (*prefix, sub.name))


COMMANDS = dict(walk(app))
WRITERS = sorted(" ".join(path) for path, cb in COMMANDS.items() if "out" in inspect.signature(cb).parameters)


@pytest.fixture(scope="session")
def inputs(sim_bag, tmp_path_factory) -> dict[str, Path]:
    """Real inputs (the simulated bag, a 10 m cost map) and placeholders for those never read here."""
    root = tmp_path_factory.mktemp("inputs")
    assert main(["costmap", "build", "--random-map", "5", "--size", "10", "--out", str(root / "cm.npz")]) == 0
    for name in ("ds.npz", "a.pt", "b.pt"):
        (root / name).write_bytes(b"placeholder")
    (root / "run").mkdir()
    (root / "run" / "policy.zip").write_bytes(b"placeholder")
    return {"bag": sim_bag, "costmap": root / "cm.npz", "root": root}


#: Per command with --out: the arguments besides --out, the --out name and an earlier result inside/beside it.
ARGS: dict[str, tuple[Callable[[dict], list[str]], str, str]] = {
    "simulate": (lambda i: ["--terrain", "dirt", "--resolution", "424x240"], "bags", "bags/dirt_r0/metadata.yaml"),
    "label": (lambda i: [str(i["bag"])], "labels.csv", "labels.csv"),
    "dataset": (lambda i: [str(i["bag"])], "ds.npz", "ds.npz"),
    "train": (lambda i: [str(i["root"] / "ds.npz")], "m.pt", "m.pt"),
    "evaluate": (lambda i: [str(i["root"] / "a.pt"), str(i["root"] / "ds.npz")], "ev", "ev/metrics.json"),
    "ensemble": (lambda i: [str(i["root"] / "a.pt"), str(i["root"] / "b.pt")], "e.pt", "e.pt"),
    "demo": (lambda i: ["--quick"], "demo", "demo/report.md"),
    "label-path": (lambda i: [str(i["bag"])], "pl", "pl/meta.json"),
    "plan": (lambda i: ["--costmap", str(i["costmap"]), "--start", "1,1", "--goal", "8,8"], "plan", "plan/plan.json"),
    "costmap build": (lambda i: ["--random-map", "5", "--size", "10"], "c.npz", "c_terrain.npz"),
    "rl train": (lambda i: ["--timesteps", "64", "--maps", "1", "--map-size", "10"], "run", "run/policy.zip"),
    "rl evaluate": (lambda i: [str(i["root"] / "run"), "--map-seeds", "1000"], "r.json", "r.json"),
    "near2far collect": (lambda i: ["--map-seeds", "1", "--size", "12", "--duration", "5"], "col", "col/samples.npz"),
    "near2far train": (lambda i: ["--data", str(i["root"] / "ds.npz")], "n.pt", "n.md"),
    "near2far predict": (
        lambda i: ["--model", str(i["root"] / "a.pt"), "--elevation", str(i["costmap"])],
        "pred",
        "pred/prediction.npz",
    ),
}


def argv(command: str, inputs: dict, out: Path) -> list[str]:
    assert command in ARGS, f"{command!r} writes (--out) but has no arguments in ARGS of {__file__}; add them"
    extra, _, _ = ARGS[command]
    return [*command.split(), *extra(inputs), "--out", str(out)]


def snapshot(folder: Path) -> dict[str, bytes | None]:
    """Every entry under ``folder``: file contents, None for a folder."""
    return {
        str(p.relative_to(folder)): (None if p.is_dir() else p.read_bytes()) for p in sorted(folder.rglob("*"))
    }


def refused(command: str, args: list[str], capsys, where: Path, match: str) -> None:
    before = snapshot(where)
    code = main(args)
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2, (command, err)
    assert len(err) == 1 and err[0].startswith("ERROR: ") and match in err[0], (command, err)
    assert snapshot(where) == before, command


def test_the_enumeration_finds_every_command():
    found = sorted(" ".join(p) for p in COMMANDS)
    print("commands:", ", ".join(found))
    assert {"simulate", "plan", "costmap build", "rl train", "rl evaluate", "label-path", "dataset-stats"} <= set(
        found
    )


@pytest.mark.parametrize("path", sorted(COMMANDS), ids=" ".join)
def test_every_command_carries_the_output_policy(path):
    """A command that writes goes through writes_output; one that has none must not have an --out."""
    cb = COMMANDS[path]
    spec = output_spec(cb)
    assert spec is not None, f"{' '.join(path)}: every command writes, so it needs writes_output"
    assert spec.option in inspect.signature(cb).parameters
    if spec.option == "out":
        assert "overwrite" in inspect.signature(cb).parameters, f"{' '.join(path)} has --out but no --overwrite"


@pytest.mark.parametrize("command", WRITERS)
def test_out_under_a_regular_file_is_one_line(command, inputs, tmp_path, capsys):
    (tmp_path / "afile").write_text("not a folder\n")
    out = tmp_path / "afile" / ARGS.get(command, (None, "x", None))[1]
    refused(command, argv(command, inputs, out), capsys, tmp_path, "is a file, not a folder")


@pytest.mark.parametrize("command", WRITERS)
def test_an_earlier_result_without_overwrite_is_one_line(command, inputs, tmp_path, capsys):
    _, name, result = ARGS.get(command, (None, "x", "x"))
    (tmp_path / result).parent.mkdir(parents=True, exist_ok=True)
    (tmp_path / result).write_text("an earlier result\n")
    refused(command, argv(command, inputs, tmp_path / name), capsys, tmp_path, "--overwrite")


@pytest.mark.parametrize("command", WRITERS)
def test_a_second_run_while_the_lock_is_held_is_one_line(command, inputs, tmp_path, capsys):
    out = tmp_path / ARGS.get(command, (None, "x", None))[1]
    lock = lock_path_for(out)
    fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)  # as the policy takes it
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        os.pwrite(fd, b"12345\n", 0)
        refused(command, argv(command, inputs, out), capsys, tmp_path, "in use by another stability-nav run")
    finally:
        os.close(fd)


# --------------------------------------------------------------------------------------------------------
# SIGINT mid-run, in a subprocess (its own process group, as a terminal's Ctrl-C reaches all of it)
# --------------------------------------------------------------------------------------------------------

_MAIN = "import sys; from stability_nav.app.cli import run; sys.argv[0] = 'stability-nav'; run()"


def _staged_files(parent: Path, name: str) -> bool:
    """Whether a staging folder of ``name`` beside it already holds files (the run is working)."""
    return any(p.is_file() for s in parent.glob(f".{name}.*.stage") for p in s.rglob("*"))


def _partial_bag(parent: Path, name: str) -> bool:
    return any((parent / name).glob(".partial-*"))


#: command -> (extra arguments, pause before the swap-in, when the run counts as working)
SIGINT_CASES = {
    "plan": ([], True, _staged_files),
    "label-path": (["--no-c3"], True, _staged_files),
    "rl train": (["--timesteps", "100000", "--maps", "1", "--map-size", "10"], False, _staged_files),
    "simulate": (["--terrain", "dirt,grass", "--resolution", "424x240", "--jobs", "2"], False, _partial_bag),
}


@pytest.mark.parametrize("command", sorted(SIGINT_CASES))
def test_sigint_mid_run_leaves_nothing_and_prints_one_line(command, inputs, tmp_path):
    extra, pause, working = SIGINT_CASES[command]
    base, name, _ = ARGS[command]
    args = [*command.split(), *base(inputs), *extra, "--out", str(tmp_path / name)]
    if command == "rl train":
        args = [*command.split(), *extra, "--out", str(tmp_path / name)]
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "OMP_NUM_THREADS": "1"}
    if pause:
        env[PAUSE_ENV] = "60"
    before = snapshot(tmp_path)
    proc = subprocess.Popen(
        [sys.executable, "-c", _MAIN, *args],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        start_new_session=True,
    )
    try:
        deadline = time.monotonic() + 120
        while not working(tmp_path, name):
            assert proc.poll() is None, f"{command} ended before it was interrupted: {proc.stderr.read()}"
            assert time.monotonic() < deadline, f"{command} did not start working in 120 s"
            time.sleep(0.2)
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130, err
    lines = [ln for ln in err.strip().splitlines() if not ln.startswith("trials:")]  # simulate's progress bar
    assert lines == ["ERROR: interrupted."], err
    assert snapshot(tmp_path) == before
