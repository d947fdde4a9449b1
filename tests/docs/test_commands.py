"""Every shell command shown in README.md and docs/*.md runs.

Each line of a fenced ```bash block is one case (lines ending in a backslash are joined). A command runs with
the real ``stability-nav`` CLI and this interpreter's ``python`` on PATH, from a scratch copy of the repository
root: a temporary folder whose entries link to the repository's (so ``experiments/...`` and
``../shared/testdata/...`` resolve as they do in the repository) but with its own, empty ``runs/``, so every
``runs/...`` output lands in the temporary folder. Commands of one page share that folder, in page order: a case
first runs the fast commands above it on its page that have not run yet, so ``-k`` can pick any one case.

A trailing ``# slow`` comment marks a command that does not fit CI's time (the full demo, trial grids, long
training, experiments): it gets ``pytest.mark.slow`` and runs only with ``-m slow``. The set-up commands (``make``,
``pip``, ``.ci/run``) are the ones CI runs itself; they are listed and skipped here.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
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
    """The scratch repository root of one page and which of its commands have run (and how)."""

    def __init__(self, root: Path):
        self.repo = root / "repo"
        self.repo.mkdir(parents=True)
        for entry in REPO.iterdir():
            if entry.name not in NOT_LINKED:
                (self.repo / entry.name).symlink_to(entry, target_is_directory=entry.is_dir())
        (root / "shared").symlink_to(SHARED, target_is_directory=True)
        self.results: dict[int, subprocess.CompletedProcess] = {}

    def run(self, cmd: Command) -> subprocess.CompletedProcess:
        if cmd.index not in self.results:
            env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
            env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
            self.results[cmd.index] = subprocess.run(
                ["bash", "-c", cmd.text], cwd=self.repo, env=env, capture_output=True, text=True, timeout=TIMEOUT_S
            )
        return self.results[cmd.index]


WORKSPACES: dict[str, Workspace] = {}


def _report(cmd: Command, res: subprocess.CompletedProcess) -> str:
    return f"`{cmd.text}` exited {res.returncode}\n--- stdout\n{res.stdout[-3000:]}\n--- stderr\n{res.stderr[-3000:]}"


def test_pages_show_commands():
    pages = {cmd.page for cmd in COMMANDS}
    assert "README.md" in pages and len(pages) >= 5, pages
    assert any(not cmd.slow and not cmd.setup for cmd in COMMANDS)


@pytest.mark.parametrize("cmd", [_param(cmd) for cmd in COMMANDS])
def test_command_runs(cmd: Command, tmp_path_factory):
    if cmd.setup:
        pytest.skip("a set-up command: CI runs it itself")
    if "../shared/" in cmd.text and not SHARED.is_dir():
        pytest.skip(f"shared test data not found at {SHARED}")
    if cmd.page not in WORKSPACES:
        WORKSPACES[cmd.page] = Workspace(tmp_path_factory.mktemp(Path(cmd.page).stem))
    ws = WORKSPACES[cmd.page]
    for prior in COMMANDS:
        if prior.page == cmd.page and prior.index < cmd.index and not (prior.slow or prior.setup):
            res = ws.run(prior)
            assert res.returncode == 0, "a command above it on the page failed: " + _report(prior, res)
    res = ws.run(cmd)
    assert res.returncode == 0, _report(cmd, res)
