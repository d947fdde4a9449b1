"""The paper reproduction: its fine-tuning stage gives the same models on one process and on two; Table I at the
paper's sample size."""

from __future__ import annotations

import argparse
import importlib
import sys
from pathlib import Path

import numpy as np
import pytest

from stability_nav.estimator import protocol
from stability_nav.estimator.train import TrainConfig

SCRIPT_DIR = Path(__file__).resolve().parents[2] / "experiments" / "paper_reproduction"


@pytest.fixture
def run(monkeypatch):
    """The reproduction script as module ``run`` (as its spawned workers import it), taken out of
    ``sys.modules`` afterwards so the generalisation study's own ``run`` can be imported by later tests."""
    monkeypatch.syspath_prepend(str(SCRIPT_DIR))  # spawned workers import the script as `run` too
    sys.modules.pop("run", None)
    yield importlib.import_module("run")
    sys.modules.pop("run", None)


def test_stage_train_on_two_processes_matches_one(tmp_path, run):
    from tests.estimator.test_protocol_cli import synthetic_dataset

    assert Path(run.__file__).parent == SCRIPT_DIR
    data = synthetic_dataset()
    pcfg = protocol.ProtocolConfig(test_terrain="grass", train=TrainConfig(epochs=1, batch_size=16, num_threads=1))
    parts = protocol.split(data, pcfg)
    out = {}
    for jobs in (1, 2):
        work = tmp_path / f"jobs{jobs}"
        work.mkdir()
        args = argparse.Namespace(jobs=jobs, threads=None, retrain=False)
        preds, val_preds, timings = run.stage_train(args, work, parts, pcfg, None, data.c3_max)
        assert set(preds) == set(run.VARIANTS) == {p.stem for p in work.glob("*.pt")}
        assert all(p.shape == (len(parts.test),) for p in preds.values())
        assert all(t["epochs"] == 1 for t in timings.values())
        out[jobs] = preds, val_preds
    for name in run.VARIANTS:
        np.testing.assert_array_equal(out[1][0][name], out[2][0][name])
        np.testing.assert_array_equal(out[1][1][name], out[2][1][name])


def test_stage_train_reuses_a_variant_made_from_the_same_inputs_and_retrains_on_a_change(tmp_path, run):
    """A reproduction stopped part-way resumes: a second run scores the saved networks (same predictions) instead
    of training; another recipe, or --retrain, trains again."""
    from tests.estimator.test_protocol_cli import synthetic_dataset

    data = synthetic_dataset()
    pcfg = protocol.ProtocolConfig(test_terrain="grass", train=TrainConfig(epochs=1, batch_size=16, num_threads=1))
    parts = protocol.split(data, pcfg)
    args = argparse.Namespace(jobs=1, threads=None, retrain=False)
    first, _, t_first = run.stage_train(args, tmp_path, parts, pcfg, None, data.c3_max)
    assert not any(t.get("reused") for t in t_first.values())
    again, _, t_again = run.stage_train(args, tmp_path, parts, pcfg, None, data.c3_max)
    assert all(t["reused"] for t in t_again.values())
    for name in run.VARIANTS:
        np.testing.assert_array_equal(first[name], again[name])
    longer = protocol.ProtocolConfig(test_terrain="grass", train=TrainConfig(epochs=2, batch_size=16, num_threads=1))
    _, _, t_longer = run.stage_train(args, tmp_path, parts, longer, None, data.c3_max)
    assert all(t["epochs"] == 2 and not t.get("reused") for t in t_longer.values())
    forced = argparse.Namespace(jobs=1, threads=None, retrain=True)
    _, _, t_forced = run.stage_train(forced, tmp_path, parts, longer, None, data.c3_max)
    assert not any(t.get("reused") for t in t_forced.values())


def test_results_page_first_line_names_the_world_the_estimator_and_the_command(run, tmp_path):
    import json

    r = json.loads((SCRIPT_DIR / "results.json").read_text())
    args = argparse.Namespace(**{**r["config"], "epochs": 5}, work=tmp_path / "w")
    page = run.results_markdown(r, "TABLE", "## Table I against the paper\n", command=run.command_line(args))
    first = page.splitlines()[0]
    assert first.startswith("# Paper reproduction — world: default (16.7 ms exposure, potholed pavement); ")
    assert "estimator: IMUNet, paper recipe; command: `python experiments/paper_reproduction/run.py --seed 0 " in first
    assert "--runs 28 --epochs 5 --work " in first and first.endswith(" --reuse --jobs 2`")
    assert "TABLE" in page and "## Table I against the paper" in page and "## The world" in page
    assert page.splitlines()[0] == (SCRIPT_DIR / "results.md").read_text().splitlines()[0].replace(
        "--work runs/exp_pot", f"--epochs 5 --work {tmp_path / 'w'}"
    )
