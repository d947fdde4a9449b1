"""The turning study's page: first line names world, estimator and command; its three tables."""

from __future__ import annotations

import numpy as np

from tests.support.scripts import load_script


def _study():
    return load_script("experiments/turning/run.py", "turning_run_under_test")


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


def test_wheel_dips_find_the_pit_a_wheel_crosses_and_only_that_window():
    from stability_nav.envs.heightfield import Heightfield
    from stability_nav.robot import RobotParams

    study, robot = _study(), RobotParams()
    x = np.arange(0.0, 10.0, 0.05)
    heights = np.zeros((len(x), len(x)), np.float32)
    pit = (np.abs(x[None, :] - 5.0) < 0.2) & (np.abs(x[:, None] - (5.0 + robot.track_m / 2)) < 0.2)
    heights[pit] = -0.04  # a 4 cm pit under the left wheels' track at x = 5 m
    hf = Heightfield(heights_m=heights, x0_m=0.0, y0_m=0.0, cell_m=0.05)
    t = np.arange(0, 8_000_000_000, 20_000_000, dtype=np.int64)  # 8 s at 50 Hz, 1 m/s along y = 5 m
    pos = np.stack([1.0 + t / 1e9, np.full(len(t), 5.0), np.zeros(len(t))], axis=1)
    quat = np.tile([0.0, 0.0, 0.0, 1.0], (len(t), 1))  # facing +x
    starts = np.array([0, 3_500_000_000, 6_000_000_000])  # windows of 1 s: before, over and past the pit
    dips = study.wheel_dips(hf, robot, t, pos, quat, starts, starts + 1_000_000_000)
    assert dips[1] < -study.POTHOLE_DEPTH_M and dips[1] > -0.05
    assert dips[0] == 0.0 and dips[2] == 0.0


def test_page_shows_the_pothole_split_and_the_label_table():
    study = _study()
    res = _synthetic()
    for r in res["turning"]:
        r.update({"pothole_windows": 2, "mean_prediction_clear": 0.01, "mean_prediction_pothole": 0.05})
    res["potholes"] = [
        {"dataset": "test_curved", "paths": "curved", "speed_mps": 1.5, "windows": 44, "clear_windows": 41,
         "clear_label": 0.002, "clear_prediction": 0.003, "pothole_windows": 3, "pothole_label": 0.078,
         "pothole_prediction": 0.113}
    ]
    page = study.write_page(res)
    assert "| pavement | 1.5 | 2 / 22 | 0.010 | 0.050 |" in page
    assert "## 4. Potholes and the label" in page
    assert "| test_curved | curved | 1.5 | 44 | 41 | 0.002 | 0.003 | 3 | 0.078 | 0.113 |" in page
