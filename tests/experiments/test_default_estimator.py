"""The default-estimator experiment's leave-one-terrain-out section: the study it is compared with and the table."""

from __future__ import annotations

import argparse

import pytest

from tests.support.scripts import load_script


def _study():
    return load_script("experiments/default_estimator/run.py", "default_estimator_run_under_test")


def test_reference_is_the_generalisation_study_on_the_raw_c3_scale():
    study = _study()
    ref = study.loto_reference("grass")
    assert ref is not None and ref["seeds"] == 3
    assert ref["mse_raw_c3"] == pytest.approx(ref["mse"] * study.LOTO_REFERENCE_C3_MAX**2)
    assert study.loto_reference("no_such_class") is None


def test_loto_table_says_met_or_missed_and_names_the_folds_left():
    study = _study()
    ref = study.loto_reference("grass")
    row = {
        "held_out": "grass",
        "seconds": 1800.0,
        "n_train": 4677,
        "straight": {"n": 2042, "spearman": 0.8, "r2": 0.9, "mse": 2e-4, "mse_raw_c3": 1.2 * ref["mse_raw_c3"]},
        "curved": {"n": 500, "spearman": 0.85, "r2": 0.8, "mse": 3e-4, "mse_raw_c3": 4.0},
        "reference": ref,
        "meets_goal": False,
    }
    text = "\n".join(study._loto_lines([row], 117.9))
    assert "## Leave one terrain out" in text
    assert "| grass | 2042 | 0.8000 | 0.9000 |" in text and "| 1.20 | missed |" in text
    assert "Folds not trained yet: pavement, dirt, dirt_rocks" in text


def test_loto_folds_are_checked():
    study = _study()
    assert study._loto_folds("grass,dirt") == ["grass", "dirt"]
    with pytest.raises(argparse.ArgumentTypeError, match="unknown class"):
        study._loto_folds("grass,sand")
