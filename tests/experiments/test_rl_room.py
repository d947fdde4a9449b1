"""experiments/rl/room.py: the per-class power laws, the best speed schedule, the page, and the planned-path
reference on a small map (the full study drives every held-out map with the camera and runs by hand)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tests.support.scripts import load_script


def _room():
    return load_script("experiments/rl/room.py", "rl_room_under_test")


def _response(exponents: dict[str, float], steps_full: dict[str, int]) -> dict:
    """GoalSeeker's per-class means at the front's speeds from exact power laws ``0.2 v^p``."""
    room = _room()
    return {
        f"{v:.4f}": {c: {"steps": int(round(steps_full[c] / v)), "mean_cost": 0.2 * v**p} for c, p in exponents.items()}
        for v in room.FRONT_SPEEDS
    }


def test_the_power_laws_are_recovered_and_equal_exponents_leave_no_room():
    room = _room()
    model = room.fit(_response({"grass": 3.0, "dirt_rocks": 3.0}, {"grass": 200, "dirt_rocks": 100}))
    # the speeds are keyed to 4 digits, hence the tolerance
    assert model["grass"]["p"] == pytest.approx(3.0, rel=1e-3) and model["grass"]["a"] == pytest.approx(0.2, rel=1e-3)
    assert model["dirt_rocks"]["distance_steps"] == pytest.approx(100, rel=0.02)
    best = room.best_schedule(model, 0.5)
    # the same law on every class: the constant speed is already the best schedule
    assert best["modelled_gain"] == pytest.approx(0.0, abs=1e-3)
    assert all(v == pytest.approx(0.5, abs=1e-3) for v in best["speeds"].values())


def test_the_class_whose_cost_grows_faster_with_speed_is_driven_slower_and_the_schedule_gains():
    room = _room()
    model = room.fit(_response({"grass": 3.5, "dirt_rocks": 1.5}, {"grass": 200, "dirt_rocks": 100}))
    best = room.best_schedule(model, 0.5)
    assert best["modelled_gain"] > 1e-3
    # equal costs at full speed: the marginal cost a (p - 1) v^p is the higher on grass, so grass is driven slower
    assert best["speeds"]["grass"] < 0.5 < best["speeds"]["dirt_rocks"]
    d = {c: model[c]["distance_steps"] for c in model}
    planned_time = sum(d[c] / v for c, v in best["speeds"].items())
    assert planned_time == pytest.approx(sum(d.values()) / 0.5, rel=1e-4)  # at the constant speed's time


def test_the_page_names_the_world_the_estimator_and_the_command(tmp_path):
    room = _room()
    model = room.fit(_response({"grass": 3.0, "dirt_rocks": 2.0}, {"grass": 200, "dirt_rocks": 100}))
    point = {
        "speeds": {"grass": 1.0, "dirt_rocks": 0.5},
        "success_rate": 1.0,
        "time_to_goal_s": 10.0,
        "predicted_instability": 0.05,
        "camera_time_to_goal_s": 10.0,
        "measured_c3": 0.06,
        "front_c3": 0.05,
        "below_front": -0.2,
    }
    res = {
        "estimator_sha256": "ab" * 32,
        "eval_maps": (1000,),
        "camera_maps": (1000,),
        "front": [{"speed_fraction": 1.0, "camera_time_to_goal_s": 7.6, "measured_c3": 0.17}],
        "front_matches_reference": True,
        "response": _response({"grass": 3.0, "dirt_rocks": 2.0}, {"grass": 200, "dirt_rocks": 100}),
        "model": model,
        "best": [room.best_schedule(model, 0.5)],
        "driven": [{"name": "selective", **point}],
        "planned": [{"threshold": 0.1, "mean_abs_yaw_rate_radps": 0.1, **point, "below_front": 0.35}],
        "sensed_planned": [{"threshold": 0.2, "mean_abs_yaw_rate_radps": 0.05, **point, "below_front": 0.12}],
        "near2far": {
            "path": "experiments/rl/near2far/near2far.pt",
            "sha256": "cd" * 32,
            "samples": 10,
            "drives": 2,
            "map_seeds": [0, 1],
            "levels": [0.5, 1.0, 1.5],
            "prior": "0.010 / 0.050 / 0.100",
            "replan_period_s": 1.0,
        },
        "wall_s": 1.0,
    }
    room.report(res, tmp_path, "python experiments/rl/room.py")
    text = (tmp_path / "room.md").read_text()
    first = text.splitlines()[0]
    assert "world: default" in first and "sha256 abababababab" in first and "`python experiments/rl/room.py`" in first
    assert "| selective: grass 1.00, dirt_rocks 0.50 |" in text and "-20 %" in text and "35 %" in text
    assert "(the points of `reference.json`)" in text
    sensed = text.split("## 5. ")[1]
    assert "sha256 cdcdcdcdcdcd" in sensed and "0.010 / 0.050 / 0.100" in sensed and "| 0.2 | 1.00 |" in sensed
    assert "12 %" in sensed


def test_the_planned_path_reference_reaches_the_goal_of_a_small_map():
    room = _room()
    env = room.RoughTerrainNavEnv(
        map_seed=1000, **{**room.env_kwargs(), "map_size_m": 10.0, "max_episode_seconds": 20.0, "estimator": None}
    )
    from stability_nav.rl.evaluation import run_episode

    ctrl = room.PlannedPathController(env, 0.3)
    ep = run_episode(env, ctrl, seed=0)
    env.close()
    assert ctrl.plan.solved and ep["end"] == "goal"
    # the env ends within 1 m of the goal, the plan's time runs to rest on it
    assert (
        math.isfinite(ep["time_to_goal_s"]) and 0.5 * ctrl.plan.time_s <= ep["time_to_goal_s"] <= ctrl.plan.time_s + 3
    )
    assert np.isfinite(ctrl.plan.length_m)


def test_each_camera_episode_is_held_against_its_own_maps_front():
    room = _room()
    points = [
        {"speed_fraction": 1.0, "per_map": {"1000": (8.0, 0.2), "1001": (8.0, 0.1)}},
        {"speed_fraction": 0.5, "per_map": {"1000": (16.0, 0.04), "1001": (16.0, 0.02)}},
    ]
    eps = [
        {"map_seed": 1000, "time_to_goal_s": 12.0, "measured_c3": 0.06, "mean_abs_yaw_rate_radps": 0.1},
        {"map_seed": 1001, "time_to_goal_s": 8.0, "measured_c3": 0.12, "mean_abs_yaw_rate_radps": 0.0},
    ]
    out = room.per_map_below(points, eps)
    assert out[0]["front_c3"] == pytest.approx(0.12) and out[0]["below_front"] == pytest.approx(0.5)
    assert out[1]["front_c3"] == pytest.approx(0.1) and out[1]["below_front"] == pytest.approx(-0.2)


def test_earlier_results_and_bad_seeds_are_one_error_line_before_any_work(tmp_path, capsys):
    room = _room()
    (tmp_path / "room.md").write_text("earlier\n")
    assert room.main(["--out", str(tmp_path), "--eval-maps", "1000", "--camera-maps", "1000"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("ERROR: ") and "--overwrite" in err[-1]
    assert (
        sorted(p.name for p in tmp_path.iterdir()) == ["room.md"] and (tmp_path / "room.md").read_text() == "earlier\n"
    )
    assert room.main(["--out", str(tmp_path / "new"), "--eval-maps", "-1", "--overwrite"]) == 2
    assert "seed" in capsys.readouterr().err and not (tmp_path / "new").exists()
    with pytest.raises(SystemExit):
        room.main(["--eval-maps", "a,b"])  # argparse's own usage line


def test_a_near_to_far_checkpoint_without_its_prior_is_refused_before_any_work(tmp_path, capsys):
    import dataclasses

    from stability_nav.estimator.near2far.model import load_near2far, save_near2far

    room = _room()
    model = load_near2far(room.HERE / "near2far" / "near2far.pt")
    older = dataclasses.replace(
        model, training_data={k: v for k, v in model.training_data.items() if k != "label_level_means"}
    )
    path = save_near2far(tmp_path / "older.pt", older)
    out = tmp_path / "out"
    assert room.main(["--out", str(out), "--eval-maps", "1000", "--near2far", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("ERROR: ") and "label_level_means" in err[-1] and "--no-sensed" in err[-1]
    assert room.main(["--out", str(out), "--eval-maps", "1000", "--near2far", str(tmp_path / "none.pt")]) == 2
    assert capsys.readouterr().err.strip().splitlines()[-1].startswith("ERROR: ")
    assert not out.exists()
