"""``stability-nav near2far collect | train | predict`` and ``costmap build --near2far``: one real chain (a short
MuJoCo drive on a small map), the layered map's override rule, and wrong files refused with one line."""

from __future__ import annotations

import re
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from stability_nav.app.cli import main
from stability_nav.grid import Grid
from stability_nav.planners.costmap import StabilityCostmap


def _ok(*args) -> None:
    assert main([str(a) for a in args]) == 0


@pytest.fixture(scope="module")
def chain(tmp_path_factory) -> SimpleNamespace:
    """collect (one 12 m map, 15 s) -> train (3 epochs) -> predict -> costmap build, prior and fused."""
    d = tmp_path_factory.mktemp("n2f")
    col, model = d / "col", d / "m.pt"
    _ok("near2far", "collect", "--map-seeds", "2", "--size", "12", "--duration", "15", "--out", col)
    _ok("near2far", "train", "--data", col, "--epochs", "3", "--out", model)
    _ok("near2far", "predict", "--model", model, "--elevation", col / "elevation_0.npz", "--out", d / "pred")
    elev = ["--near2far", model, "--elevation", col / "elevation_0.npz"]
    _ok("costmap", "build", *elev, "--out", d / "prior.npz")
    _ok("costmap", "build", *elev, "--path-labels", col / "path_labels_0.npz", "--out", d / "fused.npz")
    Grid(0.1, (0.0, 0.0), {"height": np.zeros((5, 5))}).save(d / "no_elevation.npz")
    StabilityCostmap([0.8], np.zeros((1, 5, 5), np.float32), 0.1).save(d / "other_speeds.npz")
    (d / "empty").mkdir()
    return SimpleNamespace(dir=d, col=col, model=model, elevation=col / "elevation_0.npz")


def test_collect_writes_pairs_elevation_and_path_labels(chain):
    names = sorted(p.name for p in chain.col.iterdir())
    assert names == ["elevation_0.npz", "meta.json", "path_labels_0.npz", "samples.npz"]
    elev = Grid.load(chain.elevation)
    assert {"elevation", "elevation_count"} <= set(elev.layers) and elev.resolution_m == pytest.approx(0.1)
    labels = StabilityCostmap.load(chain.col / "path_labels_0.npz")
    assert labels.speeds_mps.tolist() == [0.5, 1.0, 1.5] and labels.shape == elev.shape
    assert chain.model.with_suffix(".md").read_text().startswith("# Model card: near-to-far stability model (`m.pt`)")


def test_predict_and_the_prior_fill_every_level_and_leave_unsensed_cells_unknown(chain):
    pred = Grid.load(chain.dir / "pred" / "prediction.npz")
    assert {"instability_0", "instability_1", "instability_2", "known_fraction", "elevation"} <= set(pred.layers)
    assert (chain.dir / "pred" / "prediction.png").stat().st_size > 1000
    prior = StabilityCostmap.load(chain.dir / "prior.npz")
    elev = Grid.load(chain.elevation).layers["elevation"]
    assert prior.speeds_mps.tolist() == [0.5, 1.0, 1.5] and prior.shape == elev.shape
    known = np.isfinite(prior.instability)
    assert known.any() and np.array_equal(known[0], known[2])  # every level is filled where anything is
    far = np.ones_like(elev, bool)  # cells with no sensed cell within the patch are unknown
    sensed = np.argwhere(np.isfinite(elev))
    for r, c in sensed[:: max(1, len(sensed) // 2000)]:
        far[max(0, r - 8) : r + 9, max(0, c - 8) : c + 9] = False
    assert not known[0][far].any()
    np.testing.assert_allclose(prior.instability[1], pred.layers["instability_1"], equal_nan=True)
    assert prior.provenance["source"] == "near2far"


def test_fused_map_takes_the_path_labels_where_driven_and_the_prior_elsewhere(chain):
    prior = StabilityCostmap.load(chain.dir / "prior.npz")
    fused = StabilityCostmap.load(chain.dir / "fused.npz")
    observed = StabilityCostmap.load(chain.col / "path_labels_0.npz")
    seen = np.isfinite(observed.instability)  # same cells (the drive's elevation frame)
    assert seen.any()
    np.testing.assert_array_equal(fused.instability[seen], observed.instability[seen])
    np.testing.assert_array_equal(fused.instability[~seen], prior.instability[~seen])
    assert fused.provenance["source"] == "layered" and fused.provenance["prior"]["source"] == "near2far"
    _ok(
        "plan", "--costmap", chain.dir / "fused.npz", "--start", "2,6", "--goal", "10,6", "--unknown", "optimistic",
        "--time-limit", "0.5", "--out", chain.dir / "plan",
    )  # fmt: skip


#: (id, arguments with {placeholders}, pattern of the one ERROR line)
BAD = [
    ("train-data-is-a-grid", "near2far train --data {elevation} --out {w}/m.pt", r"not a near-to-far samples file"),
    ("train-folder-without-samples", "near2far train --data {empty} --out {w}/m.pt", r"samples\.npz.*does not exist"),
    (
        "predict-with-a-stability-checkpoint",
        "near2far predict --model {estimator} --elevation {elevation} --out {w}/p",
        r"no 'stability_nav\.near2far\.checkpoint' format tag",
    ),
    (
        "predict-elevation-is-a-costmap",
        "near2far predict --model {model} --elevation {labels} --out {w}/p",
        r"not a grid file",
    ),
    (
        "costmap-near2far-without-elevation",
        "costmap build --near2far {model} --out {w}/c.npz",
        r"--near2far and --elevation go together",
    ),
    (
        "costmap-elevation-without-the-layer",
        "costmap build --near2far {model} --elevation {no_elevation} --out {w}/c.npz",
        r"no 'elevation' layer",
    ),
    (
        "costmap-path-labels-folder-without-costmap",
        "costmap build --near2far {model} --elevation {elevation} --path-labels {empty} --out {w}/c.npz",
        r"without costmap\.npz",
    ),
    (
        "costmap-path-labels-of-other-speeds",
        "costmap build --near2far {model} --elevation {elevation} --path-labels {other_speeds} --out {w}/c.npz",
        r"levels \[0\.8\] m/s that the prior",
    ),
    (
        "costmap-two-sources",
        "costmap build --near2far {model} --elevation {elevation} --random-map 1 --out {w}/c.npz",
        r"exactly one of",
    ),
    ("collect-seeds-not-numbers", "near2far collect --map-seeds a,b --out {w}/c", r"comma-separated whole numbers"),
    ("collect-one-rough-class", "near2far collect --rough dirt --out {w}/c", r"--rough 'dirt' must name two"),
    ("collect-terrain-map-is-a-grid", "near2far collect --terrain-map {elevation} --out {w}/c", r"not a terrain map"),
    ("collect-duration-zero", "near2far collect --duration 0 --out {w}/c", r"--duration = 0"),
    ("collect-speeds-descending", "near2far collect --speeds 1.0,0.5 --out {w}/c", r"ascending"),
]


@pytest.mark.parametrize(("args", "pattern"), [b[1:] for b in BAD], ids=[b[0] for b in BAD])
def test_wrong_input_is_one_error_line_and_nothing_written(chain, tmp_path, capsys, args, pattern):
    from stability_nav.estimator.runtime import default_weights_path

    work = tmp_path / "work"
    work.mkdir()
    names = {
        "w": work,
        "elevation": chain.elevation,
        "labels": chain.col / "path_labels_0.npz",
        "model": chain.model,
        "estimator": default_weights_path(),
        **{k: chain.dir / f"{k}.npz" for k in ("no_elevation", "other_speeds")},
        "empty": chain.dir / "empty",
    }
    rc = main(args.format(**names).split())
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert rc == 2 and len(err) == 1 and err[0].startswith("ERROR: "), err
    assert re.search(pattern, err[0]), err[0]
    assert list(work.iterdir()) == []
    assert sorted(p.name for p in Path(chain.dir / "empty").iterdir()) == []
