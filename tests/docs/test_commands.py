"""Every shell command shown in README.md and docs/*.md runs.

Each line of a fenced ```bash block is one case (lines ending in a backslash are joined). A command runs with
the real ``stability-nav`` CLI and this interpreter's ``python`` on PATH, from a scratch copy of the repository
root: a temporary folder whose entries link to the repository's (so ``experiments/...`` and
``../shared/testdata/...`` resolve as they do in the repository) but with its own, empty ``runs/``, so every
``runs/...`` output lands in the temporary folder.

All pages share that one folder, so the simulate -> dataset -> train chain that several pages show runs once: a
command is run once per test session, keyed by its text, and every case with the same text reports that one
result. The selected pages' fast commands start in the background, two pages at a time (``DOCS_COMMAND_JOBS``),
each page's in its order, and every case waits for its own command's result; a case's page runs the fast
commands above it first, so ``-k`` can pick any one case, and a page's command finds what another page's
commands wrote when the whole file runs. Two different commands never write the same ``--out`` (a test checks
it), so a shared output is always the same command's. A failing command fails its own cases and, as "a command
above it on the page failed", the cases below it.

A trailing ``# slow`` comment marks a command that does not fit CI's time (the full demo, trial grids, long
training, experiments): it gets ``pytest.mark.slow`` and runs only with ``-m slow``. The set-up commands (``make``,
``pip``, ``.ci/run``) are the ones CI runs itself; they are listed and skipped here.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import threading
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
SHARED = REPO.parent / "shared"
PAGES = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
SLOW = re.compile(r"#\s*slow\s*$")
SETUP = ("make ", ".ci/run", "pip ", "python -m pip ")
NOT_LINKED = {"runs", ".git", "site", "build", "__pycache__", ".pytest_cache"}
TIMEOUT_S = 900
#: Pages whose commands run at the same time (the machine has 2 cores); DOCS_COMMAND_JOBS sets it.
JOBS = int(os.environ.get("DOCS_COMMAND_JOBS", "2"))


@dataclass(frozen=True)
class Command:
    page: str
    index: int
    text: str
    slow: bool

    @property
    def setup(self) -> bool:
        return self.text.startswith(SETUP)

    @property
    def id(self) -> str:
        return f"{self.page}:{self.index}:{self.text.split('#')[0].strip()[:70]}"


def bash_blocks(text: str) -> list[list[str]]:
    """The lines of every fenced ```bash block of a markdown text."""
    blocks, current = [], None
    for line in text.splitlines():
        fence = line.strip()
        if current is None and fence in ("```bash", "```sh", "```shell"):
            current = []
        elif current is not None and fence.startswith("```"):
            blocks.append(current)
            current = None
        elif current is not None:
            current.append(line)
    return blocks


def commands_of(page: Path) -> list[Command]:
    """The shell commands of one page, in order (continuation lines joined, comment-only lines dropped)."""
    name = str(page.relative_to(REPO))
    out: list[Command] = []
    for block in bash_blocks(page.read_text()):
        pending = ""
        for line in block:
            pending += line.rstrip()
            if pending.endswith("\\"):
                pending = pending[:-1] + " "
                continue
            text, pending = pending.strip(), ""
            if text and not text.startswith("#"):
                out.append(Command(name, len(out), text, bool(SLOW.search(text))))
    return out


COMMANDS = [cmd for page in PAGES for cmd in commands_of(page)]


def _param(cmd: Command):
    return pytest.param(cmd, id=cmd.id, marks=[pytest.mark.slow] if cmd.slow else [])


class Workspace:
    """The scratch repository root shared by every page, and the commands run in it (once each, by text).

    :meth:`start` runs the pages' fast commands in the background, :data:`JOBS` pages at a time, each page's in
    its order (a page stops at its first failure); :meth:`run` returns a command's result, waiting for it when
    another thread is running it and running it here when none has started it.
    """

    def __init__(self, root: Path):
        self.repo = root / "repo"
        self.repo.mkdir(parents=True)
        for entry in REPO.iterdir():
            if entry.name not in NOT_LINKED:
                (self.repo / entry.name).symlink_to(entry, target_is_directory=entry.is_dir())
        (root / "shared").symlink_to(SHARED, target_is_directory=True)
        self._results: dict[str, Future] = {}
        self._lock = threading.Lock()
        self._pool = ThreadPoolExecutor(max_workers=JOBS, thread_name_prefix="docs-commands")

    def run(self, cmd: Command) -> subprocess.CompletedProcess:
        with self._lock:
            owner = cmd.text not in self._results
            if owner:
                self._results[cmd.text] = Future()
            future = self._results[cmd.text]
        if owner:
            env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
            env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
            try:
                res = subprocess.run(
                    ["bash", "-c", cmd.text], cwd=self.repo, env=env, capture_output=True, text=True, timeout=TIMEOUT_S
                )
                future.set_result(res)
            except BaseException as err:  # a timeout: every case of this command reports it
                future.set_exception(err)
        return future.result()

    def _run_page(self, cmds: list[Command]) -> None:
        for cmd in cmds:
            if self.run(cmd).returncode != 0:
                return

    def start(self, pages: list[list[Command]]) -> None:
        for cmds in pages:
            self._pool.submit(self._run_page, cmds)

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


def _runnable(cmd: Command) -> bool:
    return not (cmd.slow or cmd.setup or ("../shared/" in cmd.text and not SHARED.is_dir()))


def _schedule(pages: list[list[Command]]) -> list[list[Command]]:
    """The pages in the order to start them: the longest first, then each time the one with the most commands
    no page before it has, so a worker seldom waits for a command another worker is running."""
    rest = sorted(pages, key=len, reverse=True)
    order: list[list[Command]] = []
    seen: set[str] = set()
    while rest:
        page = rest[0] if not order else max(rest, key=lambda cmds: len({c.text for c in cmds} - seen))
        rest.remove(page)
        order.append(page)
        seen |= {c.text for c in page}
    return order


@pytest.fixture(scope="session")
def workspace(request, tmp_path_factory):
    ws = Workspace(tmp_path_factory.mktemp("docs_commands"))
    params = (getattr(item, "callspec", None) for item in request.session.items)
    selected = {p.params["cmd"] for p in params if p is not None and isinstance(p.params.get("cmd"), Command)}
    last: dict[str, int] = {}  # page -> index of its last selected case
    for cmd in selected:
        if _runnable(cmd):
            last[cmd.page] = max(last.get(cmd.page, -1), cmd.index)
    pages = [[c for c in COMMANDS if c.page == page and c.index <= n and _runnable(c)] for page, n in last.items()]
    ws.start(_schedule(pages))
    yield ws
    ws.close()


def _report(cmd: Command, res: subprocess.CompletedProcess) -> str:
    return f"`{cmd.text}` exited {res.returncode}\n--- stdout\n{res.stdout[-3000:]}\n--- stderr\n{res.stderr[-3000:]}"


def _outputs(text: str) -> list[str]:
    """The ``--out`` values of a command line."""
    words = text.split("#")[0].split()
    return [words[i + 1] for i, w in enumerate(words[:-1]) if w == "--out"] + [
        w.split("=", 1)[1] for w in words if w.startswith("--out=")
    ]


def test_pages_show_commands():
    pages = {cmd.page for cmd in COMMANDS}
    assert "README.md" in pages and len(pages) >= 5, pages
    assert any(not cmd.slow and not cmd.setup for cmd in COMMANDS)


def test_outputs_not_shared_between_commands():
    """In the one shared folder, an ``--out`` is written by one command text only (``--resume`` and
    ``--overwrite`` say they mean to write over an earlier command's output, so they are left out)."""
    writers: dict[str, set[str]] = {}
    for cmd in COMMANDS:
        if "--resume" in cmd.text.split() or "--overwrite" in cmd.text.split():
            continue
        for out in _outputs(cmd.text):
            writers.setdefault(out, set()).add(cmd.text.split("#")[0].strip())
    shared = {out: sorted(texts) for out, texts in writers.items() if len(texts) > 1}
    assert not shared, f"different commands write the same --out (give each its own): {shared}"


@pytest.mark.parametrize("cmd", [_param(cmd) for cmd in COMMANDS])
def test_command_runs(cmd: Command, workspace: Workspace):
    if cmd.setup:
        pytest.skip("a set-up command: CI runs it itself")
    if "../shared/" in cmd.text and not SHARED.is_dir():
        pytest.skip(f"shared test data not found at {SHARED}")
    for prior in COMMANDS:
        if prior.page == cmd.page and prior.index < cmd.index and _runnable(prior):
            res = workspace.run(prior)
            assert res.returncode == 0, "a command above it on the page failed: " + _report(prior, res)
    res = workspace.run(cmd)
    assert res.returncode == 0, _report(cmd, res)
