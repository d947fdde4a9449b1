"""The near-to-far study's splits, its class-table oracles and its refusal to replace results without --overwrite
(the drives themselves are covered by tests/envs and tests/estimator; the study runs end to end at a tiny size
in a few tens of seconds, too long for here)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tests.support.scripts import load_script


def _study():
    return load_script("experiments/near_to_far/dataset_and_model.py", "near_to_far_study_under_test")


def test_splits_seeds_and_the_unseen_terrain():
    study = _study()
    args = study.parse(["--train-maps", "3", "--test-maps", "2", "--unseen-maps", "1", "--drives", "2"])
    tasks = study.make_tasks(args)
    by = {s: [t for t in tasks if t.split == s] for s in study.SPLITS}
    assert [len(by[s]) for s in study.SPLITS] == [6, 4, 2]
    assert {t.recipe.seed for t in by["train"]} == {0, 1, 2} and {t.recipe.seed for t in by["held-out maps"]} == {
        1000,
        1001,
    }
    assert len({t.drive.seed for t in tasks}) == len(tasks)  # every drive its own seed
    train_classes = {c for t in by["train"] + by["held-out maps"] for c in (*t.recipe.rough, *t.recipe.smooth)}
    assert train_classes == {"pavement", "grass", "dirt", "dirt_rocks"}
    unseen = by["unseen terrain"][0].recipe
    assert Path(unseen.rough[0]).name == "rock.yaml" and "rock" in unseen.build().class_names


def test_oracles_know_the_classes_they_were_given():
    from stability_nav.estimator.near2far.samples import COLUMNS, Near2FarSamples
    from stability_nav.planners.table import provisional_table

    study = _study()
    names = np.array(["dirt_rocks", "grass", "rock"], dtype=object)
    speed = np.array([1.0, 0.75, 1.0])
    table = provisional_table()
    got = study.table_oracle(names, speed)
    assert got[0] == pytest.approx(table.instability[table.classes.index("dirt_rocks"), 3])  # 1.0 m/s column
    assert table.speeds_mps[3] == 1.0 and np.isnan(got[2])  # no row for a terrain the table lacks
    cols = {k: np.zeros(4) for k in COLUMNS}
    cols["speed"], cols["label"] = np.array([0.5, 0.5, 1.5, 0.5]), np.array([0.1, 0.3, 0.4, 0.05])
    train = Near2FarSamples(np.zeros((4, 5, 5), np.float32), cols, 0.1)
    train_names = np.array(["dirt", "dirt", "dirt", "grass"], dtype=object)
    means = study.class_means(train_names, train, names[[0, 1]], train.subset(np.array([0, 3])))
    assert np.isnan(means[0]) and means[1] == pytest.approx(0.05)  # no dirt_rocks in training; grass at 0.5


def test_earlier_results_need_overwrite_before_any_drive(tmp_path, capsys):
    (tmp_path / "results.md").write_text("earlier\n")
    assert _study().main(["--out", str(tmp_path), "--train-maps", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("ERROR: ") and "--overwrite" in err[-1]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results.md"]
    assert (tmp_path / "results.md").read_text() == "earlier\n"


def test_the_committed_page_names_its_world_estimator_and_command_and_is_rebuilt_from_its_json():
    """The page is a function of ``results.json``: rebuilding it gives the committed text, whose first line names
    the world, the labelling estimator (its weights' hash) and the command, and which states the training time."""
    import json

    from stability_nav.estimator.runtime import default_weights_path
    from stability_nav.provenance import default_world_text, file_sha256

    study = _study()
    data = json.loads((study.HERE / "results.json").read_text())
    rows = [{k: float("nan") if v is None else v for k, v in r.items()} for r in data.pop("rows")]  # JSON: NaN as null
    text = study.page(rows, data)
    assert text == (study.HERE / "results.md").read_text()
    first = text.splitlines()[0]
    assert default_world_text() in first and f"`{data['command']}`" in first
    assert data["estimator_sha256"] == file_sha256(default_weights_path()) and data["estimator_sha256"][:12] in first
    assert f"in {data['training']['train_s']:.0f} s" in text
    assert {r["split"] for r in rows} == {*study.SPLITS, *study.TURNING_SPLITS}
