"""The paper's Table I reference data and the comparisons against it (``estimator.labels.paper_table1``)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from stability_nav.estimator.labels import paper_table1


def test_paper_sized_means_divide_each_draw_by_its_own_largest_window():
    """A cell with exactly the paper's count is drawn whole; one 10x the paper's is subsampled, so its rare
    largest window sets the scale only in some draws, and the median mean exceeds the whole-grid one."""
    n_dirt, n_rocks = paper_table1.PAPER_TABLE1["dirt_1.5"][0], paper_table1.PAPER_TABLE1["dirt_rocks_1.5"][0]
    rng = np.random.default_rng(0)
    rocks = rng.uniform(0.0, 1.0, 10 * n_rocks)
    rocks[0] = 50.0  # one extreme window among ten paper-sized cells' worth
    c3 = np.concatenate([np.full(n_dirt, 2.0), rocks])
    data = SimpleNamespace(
        c3=c3,
        terrain=np.array(["dirt"] * n_dirt + ["dirt_rocks"] * rocks.size),
        speed=np.full(c3.size, 1.5),
    )
    means = paper_table1.paper_sized_means(data, draws=200, seed=1)
    assert set(means) == {"dirt_1.5", "dirt_rocks_1.5"}
    whole_scale = c3.max()
    assert np.median(means["dirt_1.5"]) > 2.0 / whole_scale * 5  # the extreme window is missing from most draws
    assert np.all(means["dirt_1.5"] <= 1.0) and np.all(means["dirt_rocks_1.5"] <= 1.0)
    assert np.array_equal(means["dirt_1.5"], paper_table1.paper_sized_means(data, draws=200, seed=1)["dirt_1.5"])


def test_run_bootstrap_interval_resamples_runs_not_windows():
    """One run of four holds every event: resampling runs gives draws without it (low end 0), where resampling
    the 400 windows one by one would almost never miss all 10 events. A cell of equal runs has no spread."""
    y_rocks = np.zeros(400)
    y_rocks[:10] = 0.5  # run r0's first windows
    y = np.concatenate([y_rocks, np.full(400, 0.2)])
    data = SimpleNamespace(
        y=y,
        terrain=np.array(["dirt_rocks"] * 400 + ["dirt"] * 400),
        speed=np.full(y.size, 1.0),
        run_id=np.array([f"r{i // 100}" for i in range(400)] * 2),
    )
    iv = paper_table1.run_bootstrap_intervals(data, draws=500, seed=3)
    assert set(iv) == {"dirt_rocks_1.0", "dirt_1.0"}
    lo, hi = iv["dirt_rocks_1.0"]
    assert lo == 0.0 and hi > y_rocks.mean()
    assert iv["dirt_1.0"] == pytest.approx((0.2, 0.2))
    assert iv == paper_table1.run_bootstrap_intervals(data, draws=500, seed=3)


def test_paper_interval_is_mean_plus_minus_standard_errors_clipped_at_zero():
    lo, hi = paper_table1.paper_interval("pavement_1.5")
    half = 1.96 * 0.025879 / np.sqrt(115)
    assert (lo, hi) == pytest.approx((0.006886 - half, 0.006886 + half))
    assert paper_table1.paper_interval("pavement_1.0")[0] == 0.0  # 0.000548 - 1.96 * 0.004274 / sqrt(82) < 0
    assert set(paper_table1.PAPER_TABLE1_SD) == set(paper_table1.PAPER_TABLE1)


def test_compare_of_cells_ranked_as_the_papers_gives_spearman_one_and_every_ordering():
    """A dataset of the paper's 12 cells, every window at the paper's cell mean (rescaled), ranks them as the paper."""
    from stability_nav.estimator.labels.dataset import Dataset

    rows = []
    for name, (_, mean, _) in paper_table1.PAPER_TABLE1.items():
        terrain, speed = name.rsplit("_", 1)
        rows += [(terrain, float(speed), mean, f"{name}_r{r}") for r in range(3) for _ in range(4)]
    terrain, speed, y, run_id = (np.asarray(c) for c in zip(*rows, strict=True))
    y = (y / y.max()).astype(np.float32)
    n = len(y)
    data = Dataset(
        X=np.zeros((n, 8, 200), np.float32),
        y=y,
        c3=y * 10.0,
        coverage=np.ones(n),
        terrain=terrain,
        speed=speed,
        run_id=run_id,
        t_start_ns=np.zeros(n, np.int64),
        t_end_ns=np.zeros(n, np.int64),
        pose=np.zeros((n, 3)),
        c3_max=10.0,
    )
    assert set(paper_table1.cells(data)) == set(paper_table1.PAPER_TABLE1)
    page = paper_table1.compare(data, title="## Table I against the paper")
    assert page.startswith("## Table I against the paper\n")
    assert "**1.000**" in page  # Spearman of the cell means
    assert page.count(": yes") == 7  # every ordering of the paper's table holds
