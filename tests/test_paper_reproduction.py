"""The paper reproduction's fine-tuning stage gives the same models on one process and on two."""

from __future__ import annotations

import argparse
import importlib
from pathlib import Path

import numpy as np

from stability_nav.estimator import protocol
from stability_nav.estimator.train import TrainConfig

SCRIPT_DIR = Path(__file__).resolve().parents[1] / "experiments" / "paper_reproduction"


def test_stage_train_on_two_processes_matches_one(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(SCRIPT_DIR))  # spawned workers import the script as `run` too
    monkeypatch.syspath_prepend(str(Path(__file__).parent / "estimator"))
    run = importlib.import_module("run")
    synthetic_dataset = importlib.import_module("test_protocol_cli").synthetic_dataset
    assert Path(run.__file__).parent == SCRIPT_DIR
    data = synthetic_dataset()
    pcfg = protocol.ProtocolConfig(test_terrain="grass", train=TrainConfig(epochs=1, batch_size=16, num_threads=1))
    parts = protocol.split(data, pcfg)
    out = {}
    for jobs in (1, 2):
        work = tmp_path / f"jobs{jobs}"
        work.mkdir()
        args = argparse.Namespace(jobs=jobs, threads=None)
        preds, val_preds, timings = run.stage_train(args, work, parts, pcfg, None, data.c3_max)
        assert set(preds) == set(run.VARIANTS) == {p.stem for p in work.glob("*.pt")}
        assert all(p.shape == (len(parts.test),) for p in preds.values())
        assert all(t["epochs"] == 1 for t in timings.values())
        out[jobs] = preds, val_preds
    for name in run.VARIANTS:
        np.testing.assert_array_equal(out[1][0][name], out[2][0][name])
        np.testing.assert_array_equal(out[1][1][name], out[2][1][name])
