"""The turning study's page: first line names world, estimator and command; its three tables."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np

SCRIPT = Path(__file__).resolve().parents[2] / "experiments" / "turning" / "run.py"


def _study():
    name = "turning_run_under_test"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, SCRIPT)
        sys.modules[name] = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(sys.modules[name])
    return sys.modules[name]


def _synthetic() -> dict:
    study = _study()
    rng = np.random.default_rng(0)
    turning = [
        {"terrain": t, "speed_mps": v, "yaw_rate_radps": w, "windows": 22, "measured_yaw_rate_radps": 0.8 * w,
         "mean_prediction": 0.8 * w, "mean_prediction_yaw_removed": 0.01}
        for t, v in study.DRIVE_CELLS
        for w in study.YAW_RATES
    ]
    trials = []
    for terrain in study.TERRAINS:
        for path in study.PATHS:
            n = 6
            trials.append(
                {"terrain": terrain, "speed_mps": 1.0, "path": path, "run": 0,
                 "yaw_rate_abs": rng.uniform(0, 0.5, n).tolist(), "c3_paper": rng.uniform(0, 20, n).tolist(),
                 "c3_compensated": [float("nan"), *rng.uniform(0, 10, n - 1)],
                 **{k: rng.normal(size=n).tolist() for k in study.PHYSICS}}
            )
    trials.append({"terrain": "dirt", "speed_mps": 1.0, "path": "arc0.50", "run": 1, "error": "no marker"})
    res = {"command": "MUJOCO_GL=egl python experiments/turning/run.py --runs 1", "estimator": "the shipped default",
           "c3_max": 100.0, "runs": 1, "turning": turning, "trials": trials}
    res["bands"] = study.band_table(trials, 100.0)
    res["physics"] = study.physics_table(trials)
    return res


def test_page_names_world_estimator_and_command_and_has_the_tables():
    page = _study().write_page(_synthetic())
    first = page.splitlines()[0]
    assert first.startswith("# Turning and the stability label — world: default")
    assert "estimator: the shipped default" in first and "command: `MUJOCO_GL=egl python" in first
    for heading in ("## 1. Predicted", "## 2. Ground truth", "## 3. Compensated C3"):
        assert heading in page
    assert "| pavement | 1.5 | 0.000 | 0.200 | 0.400 | 0.010 |" in page
    assert "| dirt_rocks | 1 | >= 0.3 |" in page
    assert "Failed trials: dirt arc0.50 r1: no marker" in page


def test_bands_count_each_labelled_window_once():
    res = _synthetic()
    labelled = sum(sum(np.isfinite(t["c3_compensated"])) for t in res["trials"] if "error" not in t)
    assert sum(r["windows"] for r in res["bands"]) == labelled
    assert all(r["windows"] == 20 for r in res["physics"])
