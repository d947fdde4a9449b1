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
    synthetic_dataset = importlib.import_module("test_protocol_cli").synthetic_dataset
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
    data = importlib.import_module("test_protocol_cli").synthetic_dataset()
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


def _table1_module():
    import importlib.util

    path = Path(__file__).resolve().parents[2] / "experiments" / "paper_reproduction" / "table1_vs_paper.py"
    spec = importlib.util.spec_from_file_location("table1_vs_paper", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_paper_sized_means_divide_each_draw_by_its_own_largest_window():
    """A cell with exactly the paper's count is drawn whole; one 10x the paper's is subsampled, so its rare
    largest window sets the scale only in some draws, and the median mean exceeds the whole-grid one."""
    from types import SimpleNamespace

    t1 = _table1_module()
    n_dirt, n_rocks = t1.PAPER_TABLE1["dirt_1.5"][0], t1.PAPER_TABLE1["dirt_rocks_1.5"][0]
    rng = np.random.default_rng(0)
    rocks = rng.uniform(0.0, 1.0, 10 * n_rocks)
    rocks[0] = 50.0  # one extreme window among ten paper-sized cells' worth
    c3 = np.concatenate([np.full(n_dirt, 2.0), rocks])
    data = SimpleNamespace(
        c3=c3,
        terrain=np.array(["dirt"] * n_dirt + ["dirt_rocks"] * rocks.size),
        speed=np.full(c3.size, 1.5),
    )
    means = t1.paper_sized_means(data, draws=200, seed=1)
    assert set(means) == {"dirt_1.5", "dirt_rocks_1.5"}
    whole_scale = c3.max()
    assert np.median(means["dirt_1.5"]) > 2.0 / whole_scale * 5  # the extreme window is missing from most draws
    assert np.all(means["dirt_1.5"] <= 1.0) and np.all(means["dirt_rocks_1.5"] <= 1.0)
    assert np.array_equal(means["dirt_1.5"], t1.paper_sized_means(data, draws=200, seed=1)["dirt_1.5"])


def test_run_bootstrap_interval_resamples_runs_not_windows():
    """One run of four holds every event: resampling runs gives draws without it (low end 0), where resampling
    the 400 windows one by one would almost never miss all 10 events. A cell of equal runs has no spread."""
    from types import SimpleNamespace

    t1 = _table1_module()
    y_rocks = np.zeros(400)
    y_rocks[:10] = 0.5  # run r0's first windows
    y = np.concatenate([y_rocks, np.full(400, 0.2)])
    data = SimpleNamespace(
        y=y,
        terrain=np.array(["dirt_rocks"] * 400 + ["dirt"] * 400),
        speed=np.full(y.size, 1.0),
        run_id=np.array([f"r{i // 100}" for i in range(400)] * 2),
    )
    iv = t1.run_bootstrap_intervals(data, draws=500, seed=3)
    assert set(iv) == {"dirt_rocks_1.0", "dirt_1.0"}
    lo, hi = iv["dirt_rocks_1.0"]
    assert lo == 0.0 and hi > y_rocks.mean()
    assert iv["dirt_1.0"] == pytest.approx((0.2, 0.2))
    assert iv == t1.run_bootstrap_intervals(data, draws=500, seed=3)


def test_paper_interval_is_mean_plus_minus_standard_errors_clipped_at_zero():
    t1 = _table1_module()
    lo, hi = t1.paper_interval("pavement_1.5")
    half = 1.96 * 0.025879 / np.sqrt(115)
    assert (lo, hi) == pytest.approx((0.006886 - half, 0.006886 + half))
    assert t1.paper_interval("pavement_1.0")[0] == 0.0  # 0.000548 - 1.96 * 0.004274 / sqrt(82) < 0
    assert set(t1.PAPER_TABLE1_SD) == set(t1.PAPER_TABLE1)
