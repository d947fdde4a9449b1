"""Tests of stability_nav.estimator.labels.stats: Table I against numpy and the ground-truth figure."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from stability_nav.errors import ConfigError, DatasetError
from stability_nav.estimator.labels.dataset import Dataset
from stability_nav.estimator.labels.stats import format_table1, plot_ground_truth, table1


def tiny() -> Dataset:
    terrain = ["grass"] * 3 + ["pavement"] * 4 + ["pavement"] * 2 + ["my_sand"]
    speed = [1.0] * 3 + [1.5] * 4 + [0.5] * 2 + [1.0]
    y = np.array([0.1, 0.4, 0.2, 0.0, 0.0, 0.3, 1.0, 0.05, 0.0, 0.7], np.float32)
    n = len(y)
    return Dataset(
        X=np.zeros((n, 8, 200), np.float32),
        y=y,
        c3=y * 4.0,
        coverage=np.ones(n),
        terrain=np.asarray(terrain),
        speed=np.asarray(speed),
        run_id=np.asarray(["r"] * n),
        t_start_ns=np.zeros(n, np.int64),
        t_end_ns=np.zeros(n, np.int64),
        pose=np.zeros((n, 3)),
        c3_max=4.0,
    )


def test_table1_matches_numpy():
    data = tiny()
    rows = table1(data)
    assert [r.name for r in rows] == ["pavement_0.5", "pavement_1.5", "grass_1.0", "my_sand_1.0"]
    pav = data.y[(data.terrain == "pavement") & (data.speed == 1.5)].astype(np.float64)
    r = rows[1]
    assert r.n == 4
    np.testing.assert_allclose(
        r.values(),
        [pav.mean(), pav.std(ddof=1), pav.min(), *np.percentile(pav, [25, 50, 75]), pav.max()],
        rtol=1e-12,
    )
    assert rows[0].mean == pytest.approx(0.025) and np.isnan(rows[3].std) and rows[3].n == 1


def test_formatters():
    rows = table1(tiny())
    md = format_table1(rows, "markdown", test_terrains=["grass"], digits=3)
    lines = md.splitlines()
    assert lines[0].startswith("| Terrain_Velocity | # windows | Mean |")
    assert "| pavement_1.5 | 4 | 0.325 |" in md
    assert (
        md.index("Training Data") < md.index("pavement_0.5") < md.index("Test Data") < md.index("grass_1.0")
    )
    txt = format_table1(rows, "text")
    assert "pavement_1.5" in txt and "0.325000" in txt and "|" not in txt
    with pytest.raises(ConfigError, match="Unknown table format 'latex'"):
        format_table1(rows, "latex")


def test_plot_ground_truth_writes_png(tmp_path: Path):
    path = plot_ground_truth(tiny(), tmp_path / "gt.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 5000
    assert [p.name for p in tmp_path.iterdir()] == ["gt.png"]


def test_empty_or_unnormalised_is_an_error():
    data = tiny()
    with pytest.raises(DatasetError, match="empty dataset"):
        table1(data.subset(np.zeros(len(data), bool)))
    nan_y = Dataset(**{**data.__dict__, "y": np.full(len(data), np.nan, np.float32), "c3_max": float("nan")})
    with pytest.raises(DatasetError, match="not normalised"):
        table1(nan_y)
