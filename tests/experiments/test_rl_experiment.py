"""experiments/rl/run.py: runs made with another shipped estimator are stale, never silently reused."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[2] / "experiments" / "rl" / "run.py"


@pytest.fixture
def rl(tmp_path, monkeypatch):
    spec = importlib.util.spec_from_file_location("rl_experiment", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    monkeypatch.setattr(module, "HERE", tmp_path)
    monkeypatch.setattr(module, "estimator_sha256", lambda: "new")
    return module


def _result(path: Path, sha: str | None) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({} if sha is None else {"estimator_sha256": sha}))


def test_estimator_sha256_is_the_shipped_weights():
    spec = importlib.util.spec_from_file_location("rl_experiment_real", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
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
