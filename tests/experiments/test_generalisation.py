"""The generalisation study's command refuses bad folds and never replaces a results page without --overwrite; its
seed ensembles (``run.py ensemble``)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from tests.support.scripts import load_script


def _study():
    return load_script("experiments/generalisation/run.py", "generalisation_run_under_test")


def test_unknown_fold_is_one_line_error(tmp_path, capsys):
    assert _study().main(["--folds", "grass,mud", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("ERROR: unknown fold 'mud'; use pavement, grass") and "\n" not in err


def test_existing_results_need_overwrite_before_any_work(tmp_path, capsys):
    (tmp_path / "results.json").write_text("{}")
    missing = tmp_path / "no_dataset.npz"
    args = ["--out", str(tmp_path), "--dataset", str(missing), "--work", str(tmp_path / "work")]
    assert _study().main(args) == 2
    assert "pass --overwrite" in capsys.readouterr().err
    assert (tmp_path / "results.json").read_text() == "{}" and not (tmp_path / "work").exists()
    assert _study().main([*args, "--overwrite"]) == 2  # gets on to the next check: the dataset
    assert "does not exist" in capsys.readouterr().err
    assert (tmp_path / "results.json").read_text() == "{}"


def test_results_page_names_non_default_options(tmp_path):
    import argparse

    study = _study()
    args = argparse.Namespace(
        folds="grass,all", dataset=tmp_path / "d.npz", work=study.REPO / "runs" / "generalisation", out=study.HERE
    )
    assert study._extra_options(args) == f" --folds grass,all --dataset {tmp_path / 'd.npz'}"


def _synthetic(**kw):
    from tests.estimator.test_protocol_cli import synthetic_dataset

    return synthetic_dataset(**kw)


def _task(study, tmp_path, **kw):
    from stability_nav.estimator.labels.dataset import save_dataset

    if not (tmp_path / "d.npz").exists():
        save_dataset(_synthetic(), tmp_path / "d.npz")
        save_dataset(_synthetic(n_per_cell=4, seed=1), tmp_path / "u.npz")
        (tmp_path / "p.pt").write_bytes(b"not a checkpoint")  # training would fail at once: proves none ran
    out = tmp_path / "grass_s0"
    out.mkdir(exist_ok=True)
    args = dict(held_out="grass", seed=0, dataset=tmp_path / "d.npz", unseen=tmp_path / "u.npz")
    args |= dict(pretrained=tmp_path / "p.pt", epochs=20, lr=3e-4, mirror=True, time_shift=True, out=out)
    return study.FoldTask(**(args | kw))


def test_fold_result_is_reused_only_for_the_same_inputs_and_options(tmp_path):
    import dataclasses
    import json

    import pytest

    from stability_nav.errors import StabilityNavError
    from stability_nav.estimator.labels.dataset import load_dataset, save_dataset

    study = _study()
    task = _task(study, tmp_path)
    (task.out / "imunet.pt").write_bytes(b"weights")
    row = {"held_out": "grass", "seed": 0, "test": {}}
    (task.out / "row.json").write_text(json.dumps({"key": study.fold_key(task), "row": row}))
    assert study.fit_fold(task) == row | {"reused": True}  # same key: nothing trained
    assert study.fold_key(_task(study, tmp_path, lr=1e-4)) != study.fold_key(task)
    assert study.fold_key(_task(study, tmp_path, seed=1)) != study.fold_key(task)
    data = load_dataset(tmp_path / "d.npz")
    save_dataset(dataclasses.replace(data, metadata={"moved": True}), tmp_path / "d.npz")
    assert study.fit_fold(task)["reused"]  # rebuilt elsewhere, same windows and labels: still reused
    (tmp_path / "p.pt").write_bytes(b"other pretraining")
    with pytest.raises(StabilityNavError):  # other pretraining: stale cache, so it trains (and fails on p.pt)
        study.fit_fold(task)
    (tmp_path / "p.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(StabilityNavError):  # --retrain ignores a valid cache
        study.fit_fold(_task(study, tmp_path, reuse=False))
    assert study.fit_fold(task)["reused"]


def test_ensemble_refuses_to_replace_its_page_and_needs_two_seeds(tmp_path, capsys):
    import json

    ens = _study()
    (tmp_path / "ensemble.json").write_text("{}")
    assert ens.ensemble_main(["--out", str(tmp_path)]) == 2
    assert "pass --overwrite" in capsys.readouterr().err
    results, work = tmp_path / "results.json", tmp_path / "work"
    work.mkdir()
    for name in ("d.npz", "work/unseen.npz"):
        (tmp_path / name).write_bytes(b"x")
    results.write_text(json.dumps({"config": {"seeds": "0"}, "summary": {}}))
    args = ["--out", str(tmp_path), "--overwrite", "--results", str(results), "--work", str(work)]
    assert ens.ensemble_main([*args, "--dataset", str(tmp_path / "d.npz")]) == 2
    err = capsys.readouterr().err.strip()
    assert "has one seed (0); an ensemble needs run.py --seeds with 2 or more" in err and "\n" not in err
    assert (tmp_path / "ensemble.json").read_text() == "{}"
    results.write_text(json.dumps({"config": {"seeds": "0,1"}, "summary": {}}))
    assert ens.ensemble_main([*args, "--dataset", str(tmp_path / "d.npz"), "--bootstrap", "-5"]) == 2
    assert "--bootstrap -5 must lie in 0..100000" in capsys.readouterr().err
    assert (tmp_path / "ensemble.json").read_text() == "{}"


def test_ratio_interval_resamples_whole_recordings():
    """The ratio's interval: a point where every recording has the same ratio, wide where one recording holds
    all of the model's error; feature seeds are averaged."""
    import numpy as np

    ens = _study()
    rng = np.random.default_rng(1)
    run_id = np.repeat([f"r{i}" for i in range(10)], 20)
    y = rng.uniform(0, 0.2, run_id.size)
    feature_err = rng.normal(0, 0.01, run_id.size)
    features = np.stack([y + feature_err, y - feature_err])  # two seeds, the same squared errors
    lo, hi = ens.ratio_interval(y, y + np.sqrt(2.0) * feature_err, features, run_id, 500)
    assert np.isclose(lo, 2.0) and np.isclose(hi, 2.0)
    one_bad = y + np.where(run_id == "r3", 0.05, 0.0)
    lo, hi = ens.ratio_interval(y, one_bad, features, run_id, 500)
    point = np.mean((one_bad - y) ** 2) / np.mean(feature_err**2)
    assert lo == 0.0 and hi > 1.5 * point  # resamples without r3 have no error; those with it twice or more
    assert ens.ratio_interval(y, one_bad, features, run_id, 500) == [lo, hi]  # seeded


def test_a_grown_test_set_is_scored_with_the_saved_network_not_a_retrained_one(tmp_path):
    import dataclasses

    from stability_nav.estimator.labels.dataset import save_dataset

    synthetic_dataset = _synthetic
    study = _study()
    save_dataset(synthetic_dataset(), tmp_path / "d.npz")
    unseen = synthetic_dataset(n_per_cell=6, seed=1)
    save_dataset(unseen.subset(unseen.terrain == "dirt"), tmp_path / "u.npz")  # stands in for a terrain file
    (tmp_path / "all_s0").mkdir()
    task = study.FoldTask(
        study.ALL, 0, tmp_path / "d.npz", tmp_path / "u.npz", None, 1, 3e-4, True, True, tmp_path / "all_s0"
    )
    first = study.fit_fold(task)
    assert set(first["test"]) == {"dirt"} and not first.get("reused") and not first.get("reused_network")
    weights = (task.out / "imunet.pt").read_bytes()
    assert study.fit_fold(task)["reused"]
    grown = synthetic_dataset(n_per_cell=9, seed=2)
    save_dataset(grown.subset(grown.terrain == "dirt"), tmp_path / "u.npz")
    again = study.fit_fold(task)
    assert again["reused_network"] and again["test"]["dirt"]["n"] == 27 and first["test"]["dirt"]["n"] == 18
    assert again["seconds"] == first["seconds"] and (task.out / "imunet.pt").read_bytes() == weights
    retrained = study.fit_fold(dataclasses.replace(task, lr=1e-3))  # another recipe: trains again
    assert not retrained.get("reused_network") and (task.out / "imunet.pt").read_bytes() != weights


def test_input_clip_option_and_the_clamp_of_a_reused_network(tmp_path, capsys):
    """``--input-clip`` is checked before any work; a network trained before the clamp existed gets it from its
    own training split (its weights do not depend on it), and the clamp is part of the result's key only."""
    import numpy as np
    import pytest

    from stability_nav.estimator import protocol
    from stability_nav.estimator.checkpoint import checkpoint_from_model, load_checkpoint, save_checkpoint
    from stability_nav.estimator.models import build_model

    study = _study()
    with pytest.raises(SystemExit):
        study.main(["--input-clip", "20", "--out", str(tmp_path)])
    assert "20 is outside [50, 100]" in capsys.readouterr().err
    assert study._clip_arg("none") is None and study._clip_arg("99.9") == 99.9
    task = _task(study, tmp_path, input_clip=99.9)
    key = study.fold_key(task)
    assert key["input_clip"] == 99.9 and key != study.fold_key(_task(study, tmp_path, input_clip=None))
    data = _synthetic()
    parts = protocol.split(data, protocol.ProtocolConfig(test_terrain="grass"))
    path = save_checkpoint(
        tmp_path / "net.pt", checkpoint_from_model(build_model("imunet2022"), np.zeros(8), np.ones(8))
    )
    study._set_clamp(path, parts, 100.0)
    low, high = load_checkpoint(path).input_transform.clip_bounds()
    np.testing.assert_allclose(low, parts.train.X.min(axis=(0, 2)), rtol=1e-6)
    np.testing.assert_allclose(high, parts.train.X.max(axis=(0, 2)), rtol=1e-6)
    study._set_clamp(path, parts, None)
    assert not load_checkpoint(path).input_transform.clips


def _trial_dir(root: Path, name: str, terrain, exposure_s: float) -> str:
    import json

    d = root / name
    d.mkdir()
    camera = {"width": 640, "height": 480, "K": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "rate_hz": 60.0}
    (d / "trial.json").write_text(
        json.dumps({"terrain": terrain.to_dict(), "camera": {**camera, "exposure_s": exposure_s}})
    )
    return str(d)


def test_the_study_records_in_the_world_its_dataset_was_recorded_in(tmp_path):
    """Unseen trials take the dataset's camera exposure and pretraining drives its class terrains (a pavement with
    potholes here); a dataset without bags gives the package's defaults; two exposures in one dataset are refused."""
    from types import SimpleNamespace

    import pytest

    from stability_nav.errors import ConfigError
    from stability_nav.robot import LABEL_CAMERA_EXPOSURE_S
    from stability_nav.terrain import TERRAIN_CLASSES, PotholeSpec

    study = _study()
    potholed = replace(TERRAIN_CLASSES["pavement"], potholes=PotholeSpec(0.03, (0.025, 0.05), (0.2, 0.75)))
    build = [
        {"terrain": "pavement", "source": _trial_dir(tmp_path, "pavement_1.0_r000", potholed, 0.0167)},
        {"terrain": "dirt", "source": _trial_dir(tmp_path, "dirt_1.0_r000", TERRAIN_CLASSES["dirt"], 0.0167)},
        {"terrain": "grass", "source": str(tmp_path / "gone")},
    ]
    world = study.dataset_world(SimpleNamespace(metadata={"build": build}))
    assert world.exposure_s == 0.0167 and world.terrains["pavement"] == potholed
    assert world.terrains["grass"] == TERRAIN_CLASSES["grass"] and world.terrains["dirt"] == TERRAIN_CLASSES["dirt"]
    no_bags = study.dataset_world(SimpleNamespace(metadata={}))  # a real robot's dataset, or its bags are gone
    assert no_bags.exposure_s == LABEL_CAMERA_EXPOSURE_S and not no_bags.read and world.read
    build.append({"terrain": "dirt", "source": _trial_dir(tmp_path, "dirt_1.0_r001", TERRAIN_CLASSES["dirt"], 0.0)})
    with pytest.raises(ConfigError, match="exposures"):
        study.dataset_world(SimpleNamespace(metadata={"build": build}))


def test_the_bootstraps_refitted_feature_baseline_is_the_studys_own(tmp_path):
    """run.py ensemble --bootstrap refits the feature baseline on the split that run.py scored (same fold, same seed):
    the same MSE as the study's row (another seed's balancing gives another)."""
    import argparse

    import numpy as np

    from stability_nav.estimator.labels.dataset import load_dataset, save_dataset

    study = ens = _study()
    save_dataset(_synthetic(), tmp_path / "d.npz")
    save_dataset(_synthetic(n_per_cell=6, seed=1), tmp_path / "unseen.npz")
    args = argparse.Namespace(dataset=tmp_path / "d.npz", work=tmp_path, epochs=1, lr=3e-4, no_mirror=False)
    args = argparse.Namespace(**vars(args), no_time_shift=False, average_from_epoch=0, input_clip=None)
    task = study.fold_task(args, "grass", 0, tmp_path / "unseen.npz", None)
    task.out.mkdir()
    mse = study.fit_fold(task)["test"]["grass"]["metrics"]["features"]["mse"]
    config = {"seeds": "0", "epochs": "1", "lr": "0.0003", "drives": "3", "drive_s": "60.0", "dataset": "d.npz"}
    config |= {"pretrain_epochs": "15", "average_from_epoch": "0", "input_clip": "None", "no_mirror": "False"}
    data, unseen = load_dataset(tmp_path / "d.npz"), load_dataset(tmp_path / "unseen.npz")
    refit = ens._feature_predictions({"config": config}, args, "grass", [0, 1], data, unseen)
    y = data.y[data.terrain == "grass"]
    assert np.isclose(np.mean((refit[0]["grass"] - y) ** 2), mse)
    assert not np.isclose(np.mean((refit[1]["grass"] - y) ** 2), mse)


def test_results_page_first_line_names_the_world_the_estimator_and_the_command():
    """The committed page's first line is the one the study writes from its results.json."""
    import json

    study = _study()
    results = json.loads((study.HERE / "results.json").read_text())
    args = study.config_from_results(results)
    args.folds, args.jobs = results["config"]["folds"], int(results["config"]["jobs"])
    args.work, args.out = study.REPO / results["config"]["work"], study.HERE
    args.dataset = study.REPO / args.dataset
    table = results["summary"]
    page = study.markdown(table, args, 0.0, results["rows"], "default (16.7 ms exposure, potholed pavement)")
    committed = (study.HERE / "results.md").read_text()
    assert page.splitlines()[0] == committed.splitlines()[0]
    assert committed.startswith(page.split("\n\n", 1)[0] + "\n\nLeave-one-terrain-out")
    assert study.ENSEMBLE_HEADING in committed and study.ENSEMBLE_HEADING not in page


def test_the_ensemble_section_replaces_the_old_one_at_the_end_of_the_page(tmp_path):
    study = _study()
    page = tmp_path / "results.md"
    study.write_ensemble_section(page, [study.ENSEMBLE_HEADING, "", "first rows"])
    assert page.read_text() == f"{study.ENSEMBLE_HEADING}\n\nfirst rows\n"
    page.write_text(f"# page\n\ntext\n\n{study.ENSEMBLE_HEADING}\n\nold rows\n")
    study.write_ensemble_section(page, [study.ENSEMBLE_HEADING, "", "new rows"])
    assert page.read_text() == f"# page\n\ntext\n\n{study.ENSEMBLE_HEADING}\n\nnew rows\n"
