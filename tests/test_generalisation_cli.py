"""The generalisation study's command refuses bad folds and never replaces a results page without --overwrite."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "experiments" / "generalisation" / "run.py"


def _study():
    name = "generalisation_run_under_test"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, SCRIPT)
        sys.modules[name] = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(sys.modules[name])
    return sys.modules[name]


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
