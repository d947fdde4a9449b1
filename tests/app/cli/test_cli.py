"""Tests of the stability_nav.app.cli package: lazy imports, one error line, one dataset pipeline."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from stability_nav.app.cli import app, main

HEAVY = ("torch", "mujoco", "cv2", "numpy", "scipy", "matplotlib", "sklearn")


def test_importing_the_cli_imports_no_heavy_library():
    code = f"import sys, stability_nav.app.cli; print(sorted(m for m in {HEAVY!r} if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_help_imports_no_heavy_library_and_lists_every_command():
    code = (
        "import sys, contextlib, io, stability_nav.app.cli as c\n"
        "buf = io.StringIO()\n"
        "with contextlib.redirect_stdout(buf): rc = c.main(['--help'])\n"
        f"print(rc, sorted(m for m in {HEAVY!r} if m in sys.modules)); print(buf.getvalue())"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.startswith("0 []")
    for command in ("simulate", "label", "dataset", "dataset-stats", "train", "evaluate", "ensemble", "demo"):
        assert f"  {command} " in out


def test_every_command_is_registered_once():
    names = [c.name for c in app.registered_commands]
    groups = [g.name for g in app.registered_groups]
    assert (
        sorted(names)
        == sorted(set(names))
        == sorted(
            ["simulate", "label", "dataset", "dataset-stats", "train", "evaluate", "ensemble", "demo"]
            + ["label-path", "plan"]
        )
    )
    assert sorted(groups) == sorted(set(groups)) == ["costmap", "near2far", "rl"]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["dataset", "--bogus"], "No such option: --bogus"),
        (["no-such-command"], "No such command 'no-such-command'"),
        (["train", "d.npz", "--out", "m.pt", "--epochs", "abc"], "Invalid value for '--epochs'"),
        (["dataset-stats", "missing.npz"], "Dataset file 'missing.npz' does not exist"),
        (["rl", "train", "--out", "r", "--cost-weight", "0.2", "--cost-warmup", "2"], "cost_warmup must be a fraction"),
        (["rl", "train", "--out", "r", "--end-penalty", "nan"], "out_of_arena_penalty"),
        (["rl", "train", "--out", "r", "--warm-start", "--demo-episodes", "0"], "Invalid value for '--demo-episodes'"),
    ],
)
def test_errors_are_one_line_and_exit_2(args, message, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith("ERROR: ") and message in err and err.count("\n") == 1
    assert not (tmp_path / "r").exists()  # nothing written for a refused run


def test_dataset_command_runs_the_library_pipeline(monkeypatch, tmp_path, capsys):
    """`stability-nav dataset` is a thin adapter: it calls labels.build.build_dataset once with its options."""
    from stability_nav.estimator.labels import build
    from stability_nav.estimator.labels.dataset import Dataset, load_dataset

    calls = []

    def fake_build(sources, label_fn=None, cfg=None, **kw):
        calls.append((list(sources), cfg, kw))
        n = 2
        data = Dataset(
            X=np.zeros((n, 8, 200), np.float32),
            y=np.array([0.5, 1.0], np.float32),
            c3=np.array([1.0, 2.0]),
            coverage=np.ones(n),
            terrain=np.array(["dirt", "dirt"]),
            speed=np.ones(n),
            run_id=np.array(["r", "r"]),
            t_start_ns=np.zeros(n, np.int64),
            t_end_ns=np.zeros(n, np.int64),
            pose=np.zeros((n, 3)),
            c3_max=2.0,
        )
        return data, build.BuildReport(c3_max=2.0)

    monkeypatch.setattr(build, "build_dataset", fake_build)
    rec = tmp_path / "trials" / "dirt_1.0_r000"
    rec.mkdir(parents=True)
    (rec / "metadata.yaml").write_text("{}\n")
    out = tmp_path / "ds.npz"
    args = ["dataset", str(tmp_path / "trials"), "--out", str(out), "--stride", "50", "--no-balance", "--seed", "3"]
    assert main(args) == 0
    (sources, cfg, kw) = calls[0]
    assert len(calls) == 1 and sources == [rec] and cfg.window.stride == 50
    assert kw["balance"] is False and kw["seed"] == 3 and kw["config"]["stride"] == 50
    assert len(load_dataset(out)) == 2 and "wrote 2 windows" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("args", "where"),
    [
        (["label-path", "--bogus"], "stability-nav label-path --help"),
        (["costmap", "build", "--bogus"], "stability-nav costmap build --help"),
        (["rl", "train", "--bogus"], "stability-nav rl train --help"),  # not the top-level `train`
    ],
)
def test_usage_errors_point_at_the_help_of_the_command_that_failed(args, where, capsys):
    assert main(args) == 2
    assert f"(see {where!r})" in capsys.readouterr().err
