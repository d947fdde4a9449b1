"""experiments/rl/run.py: runs made with another shipped estimator are stale, never silently reused."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[2] / "experiments" / "rl" / "run.py"


def _load(name: str, monkeypatch):
    """The script as module ``name`` (registered while the test runs: its dataclasses look their module up)."""
    spec = importlib.util.spec_from_file_location(name, SCRIPT)
    module = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, name, module)
    spec.loader.exec_module(module)
    return module


@pytest.fixture
def rl(tmp_path, monkeypatch):
    module = _load("rl_experiment", monkeypatch)
    monkeypatch.setattr(module, "HERE", tmp_path)
    monkeypatch.setattr(module, "estimator_sha256", lambda: "new")
    return module


def _result(path: Path, sha: str | None) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({} if sha is None else {"estimator_sha256": sha}))


def test_estimator_sha256_is_the_shipped_weights(monkeypatch):
    module = _load("rl_experiment_real", monkeypatch)
    sha = module.estimator_sha256()
    assert len(sha) == 64 and sha == module.estimator_sha256()


def test_current_results_are_kept_missing_ones_made(rl, tmp_path):
    _result(rl.run_dir("0.0", 0) / "eval.json", "new")
    for name in rl.REFERENCES:
        _result(tmp_path / "references" / f"{name}.json", "new")
    jobs, refs, sha = rl.pending(["0.0"], overwrite=False)
    assert sha == "new" and refs == []
    assert jobs == [("0.0", s) for s in rl.SEEDS if s != 0]


@pytest.mark.parametrize("old", ["old", None])
def test_stale_results_stop_the_command_and_overwrite_remakes_them(rl, tmp_path, capsys, old):
    run = rl.run_dir("3.0", 1)
    _result(run / "eval.json", old)  # None: an eval.json from before the field existed
    (run / "policy.zip").write_bytes(b"trained with the old estimator")
    ref = tmp_path / "references" / f"{next(iter(rl.REFERENCES))}.json"
    _result(ref, old)
    with pytest.raises(SystemExit) as err:
        rl.pending(["3.0"], overwrite=False)
    msg = str(err.value)
    assert "runs/w3.0_s1" in msg and ref.name in msg and "--overwrite" in msg and "\n" not in msg
    assert (run / "policy.zip").is_file() and ref.is_file()  # nothing touched without --overwrite
    jobs, refs, _ = rl.pending(["3.0"], overwrite=True)
    assert ("3.0", 1) in jobs and ref.stem in refs
    assert not run.exists() and not ref.exists()  # the old policy is not reused for the new estimator


def test_an_unevaluated_policy_is_reused_only_with_its_estimator(rl):
    run = rl.run_dir("3.0", 2)
    run.mkdir(parents=True)
    (run / "policy.zip").write_bytes(b"policy")
    assert not rl.reusable_policy(run, "new")  # no record of the estimator it was trained with
    (run / "estimator.sha256").write_text("old\n")
    assert not rl.reusable_policy(run, "new")
    (run / "estimator.sha256").write_text("new\n")
    assert rl.reusable_policy(run, "new")


def test_the_page_names_world_estimator_command_and_keeps_its_reading(rl, tmp_path):
    """A rebuilt page keeps the committed first line's form and the hand-written reading section."""
    import argparse
    import shutil

    here = SCRIPT.parent
    for name in ("reference.json", "results.md"):
        shutil.copy(here / name, tmp_path / name)
    shutil.copytree(here / "references", tmp_path / "references")
    shutil.copytree(here / "runs", tmp_path / "runs", ignore=shutil.ignore_patterns("*.zip", "logs"))
    rl.estimator_sha256 = lambda: "6bfdc2e9f78dc73390706f6d75cc7de250e0f162df1b739cd92613ad49a20ee0"
    results = json.loads((here / "results.json").read_text())
    timesteps = json.loads((here / "runs" / "w0.0_s0" / "config.json").read_text())["timesteps"]
    args = argparse.Namespace(timesteps=timesteps, arms=",".join(rl.DEFAULT_ARMS), workers=2)
    rl.report(results, timesteps, rl.command_line(args))
    page, committed = (tmp_path / "results.md").read_text(), (here / "results.md").read_text()
    assert page.splitlines()[0] == committed.splitlines()[0]
    assert page.count(rl.READING_HEADING) == 1 and rl.kept_reading(tmp_path / "results.md") == rl.kept_reading(
        here / "results.md"
    )
