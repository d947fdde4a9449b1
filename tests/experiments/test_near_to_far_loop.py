"""The closed near-to-far loop experiment: its refusals before any work, its unseen maps, and the layout of its
results, goals, page and figure from synthetic map records (the drives themselves are covered by tests/planners,
tests/app and tests/estimator; the tiny end-to-end run takes over a minute and is marked slow)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from tests.support.scripts import load_script

REPO = Path(__file__).resolve().parents[2]
TINY = ["--train-maps", "2", "--drives", "1", "--duration", "30", "--size", "12", "--epochs", "5", "--maps", "1"]


def _study():
    return load_script("experiments/near_to_far/run.py", "near_to_far_loop_under_test")


def _refused(tmp_path, capsys, *args: str) -> str:
    out, work = tmp_path / "out", tmp_path / "work"
    assert _study().main(["--out", str(out), "--work", str(work), *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("ERROR: ") and "Traceback" not in "\n".join(err)
    assert not work.exists()  # refused before any drive
    return err[-1]


def test_earlier_results_need_overwrite_before_any_drive(tmp_path, capsys):
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "results.md").write_text("earlier\n")
    assert "--overwrite" in _refused(tmp_path, capsys, *TINY)
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["results.md"]
    assert (tmp_path / "out" / "results.md").read_text() == "earlier\n"


@pytest.mark.parametrize(
    ("args", "pattern"),
    [
        (["--traverses", "0"], "--traverses"),
        (["--first-map-seed", "1"], "training seeds"),
        (["--unknown", "hopeful"], "Unknown-cell policy"),
        (["--update", "sometimes"], "--update"),
        (["--table", "no_such_table.json"], "--table"),
        (["--c3", "median"], "median"),
        (["--estimator", "no_such.pt"], "--estimator"),
        (["--jobs", "0"], "--jobs"),
    ],
)
def test_bad_settings_are_one_error_line_and_nothing_is_done(tmp_path, capsys, args, pattern):
    line = _refused(tmp_path, capsys, *TINY, *args)
    assert pattern in line
    assert not (tmp_path / "out").exists()


def test_unseen_maps_never_use_a_training_seed_and_cycle_the_class_mixes(tmp_path):
    study = _study()
    args = study.parse(["--train-maps", "3", "--drives", "2", "--maps", "4", "--first-map-seed", "7"])
    settings = study.check_args(args)
    train = study.train_tasks(args, tmp_path, "digest")
    assert [t.recipe.seed for t in train] == [0, 0, 1, 1, 2, 2] and len({t.drive.seed for t in train}) == 6
    unseen = [study.map_recipe(args.first_map_seed + i, i, args.size) for i in range(args.maps)]
    assert {r.seed for r in unseen} == {7, 8, 9, 10} and not {r.seed for r in unseen} & {t.recipe.seed for t in train}
    assert len({(r.rough, r.smooth) for r in unseen}) == 4  # every class mix once
    assert settings.unknown == "prior" and settings.planner_config().unknown == "untraversable"
    assert settings.layer and settings.fine_tune().epochs == 10
    from stability_nav.provenance import read_record, record_path, write_record

    train[0].path.parent.mkdir(parents=True)
    train[0].path.write_bytes(b"pairs")
    write_record(record_path(train[0].path), train[0].key)
    assert read_record(record_path(train[0].path), train[0].key, [train[0].path]) is not None  # reused next time
    assert study.LoopSettings(update="layer").fine_tune() is None and not study.LoopSettings(update="finetune").layer


def _drive(time_s, c3, reached=True) -> dict:
    metrics = {
        "time_to_goal_s": time_s if reached else None,
        "success_rate": 1.0 if reached else 0.0,
        "predicted_instability": c3 / 40,
        "measured_c3": c3,
        "mean_abs_ltr": 0.1,
        "ssm_p5_m": 0.01,
    }
    track = {"x": [2.0, 6.0, 10.0], "y": [5.0, 5.5, 5.0], "speed": [0.0, 1.0, 0.0]}
    return {"plan": {"status": "Exact solution"}, "metrics": metrics, "track": track}


def _records() -> list[dict]:
    """Two maps, K = 3: straight C3 4, oracle 2 at 10 / 12 s, near_to_far 2.5, the loop 2.5 -> 2.1 -> 2.0."""
    out = []
    for seed, dt in ((5000, 0.0), (5001, 2.0)):
        tr = [_drive(9.0 + dt, 2.5), _drive(12.5 + dt, 2.1), _drive(12.5 + dt, 2.0)]
        arms = {
            "straight": _drive(6.0 + dt, 4.0),
            "near_to_far": tr[0],
            "oracle": _drive(10.0 + dt, 2.0),
            "loop": tr[-1],
        }
        out.append(
            {
                "seed": seed,
                "classes": ["grass", "dirt"],
                "start": [2, 5, 0],
                "goal": [10, 5, 0],
                "arms": arms,
                "traverses": tr,
            }
        )
    return out


def test_results_are_keyed_by_arm_with_per_map_lists_and_the_loop_by_traverse():
    study = _study()
    res = study.arm_results(_records(), 3)
    assert set(res) == set(study.ARMS)
    for arm in study.ARMS:
        assert set(res[arm]) - {"per_traverse"} == set(study.METRICS) and all(
            len(v) == 2 for k, v in res[arm].items() if k != "per_traverse"
        )
    per = res["loop"]["per_traverse"]
    assert set(per) == set(study.METRICS) and per["measured_c3"] == [[2.5, 2.5], [2.1, 2.1], [2.0, 2.0]]
    assert res["straight"]["time_to_goal_s"] == [6.0, 8.0] and res["loop"]["measured_c3"] == [2.0, 2.0]
    g = study.goals(res)
    assert g["oracle_reduction"] == pytest.approx(2.0) and g["near_to_far_share_of_oracle_reduction"] == pytest.approx(
        0.75
    )
    assert not g["near_to_far_goal_met"]  # 75 % < 80 %, though faster than the oracle
    assert g["loop_share_of_oracle_reduction"] == pytest.approx([0.75, 0.95, 1.0])
    assert g["loop_time_over_oracle"] == pytest.approx([10 / 11, 13.5 / 11, 13.5 / 11])
    assert g["loop_within_10pct"] == [False, False, False] and not g["loop_goal_met"]  # 1.23 x the oracle's time
    faster = _records()
    for rec in faster:
        for t in rec["traverses"][1:]:
            t["metrics"]["time_to_goal_s"] -= 1.5  # 1.09 x
    g = study.goals(study.arm_results(faster, 3))
    assert g["loop_within_10pct"] == [False, True, True] and g["loop_goal_met"]


def test_the_prior_only_arm_drives_the_straight_line_at_the_fastest_level_under_the_threshold():
    study = _study()
    assert study.prior_only_speed((0.012, 0.058, 0.112), 0.1) == 1.0
    assert study.prior_only_speed((0.012, 0.058, 0.112), 0.2) == 1.5
    assert study.prior_only_speed((0.2, 0.3, 0.4), 0.1) == 0.5  # none under it: the slowest level
    records = _records()
    assert study.arms_of(records) == ("straight", "near_to_far", "oracle", "loop")  # made without it
    for rec, dt in zip(records, (0.0, 2.0), strict=True):
        rec["arms"]["prior_only"] = _drive(11.0 + dt, 3.0)
    res = study.arm_results(records, 3)
    assert list(res) == ["straight", "prior_only", "near_to_far", "oracle", "loop"]
    g = study.goals(res)
    assert g["prior_only_share_of_oracle_reduction"] == pytest.approx(0.5)  # C3 4 -> 3 of the oracle's 4 -> 2
    assert g["near_to_far_share_of_oracle_reduction"] == pytest.approx(0.75)
    assert "prior_only (no model" in "\n".join(study.goal_lines(g))


def test_the_page_and_the_figure_are_made_from_the_records(tmp_path):
    study = _study()
    records = _records()
    res = study.arm_results(records, 3)
    arrays = []
    for _ in records:
        classes = np.zeros((100, 120), np.int16)
        classes[:, 50:70] = 1
        cost = np.full((100, 120), np.nan, np.float32)
        cost[40:60] = 0.2
        arrays.append(
            {
                "classes": classes,
                "colours": np.array([[0.2, 0.7, 0.2], [0.6, 0.4, 0.2]]),
                "near_to_far": cost,
                "loop_last": cost,
                "extent_m": np.array([0.0, 12.0, 0.0, 10.0]),
            }
        )
    study.figure(records, arrays, tmp_path / "f.png")
    assert (tmp_path / "f.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    args = study.parse(["--maps", "2", "--traverses", "3"])
    info = {
        "command": "python experiments/near_to_far/run.py --maps 2 --traverses 3",
        "args": {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()},
        "settings": study.dataclasses.asdict(study.check_args(args)),
        "estimator": {"name": "default", "sha256": "ab" * 32},
        "model": {"samples": 100},
        "table": "mean training label per (class, speed level)",
        "table_values": {"speeds_mps": [0.5, 1.0, 1.5]},
        "map_seeds": [5000, 5001],
        "prior": [0.01, 0.06, 0.11],
        "goals": study.goals(res),
        "full_size": {"total_s": 3600.0, "training_drives_s": 600.0, "training_fit_s": 600.0, "maps_s": 2400.0},
        "machine": "test",
        "reused": "nothing reused",
        "wall_s": 60.0,
        "compute_s": 600.0,
    }
    text = study.page(res, records, info)
    first = text.splitlines()[0]
    assert "world: default" in first and "estimator: `default`" in first and "command: `python experiments" in first
    assert "| loop | 13.5 | 100% |" in text and "| 3 | 13.5 | 100% | 0.050 | 2.00 |" in text
    assert (
        "not met" in text
        and "75%" in text
        and "0.010 / 0.060 / 0.110 at 0.5 / 1 / 1.5 m/s" in text
        and math.isfinite(info["goals"]["oracle_reduction"])
    )
    info["settings"]["unknown"] = "optimistic"
    assert "planned as free ground" in study.page(res, records, info)


@pytest.mark.slow
def test_a_tiny_run_end_to_end(tmp_path):
    """The script as a user runs it (each map in a worker process of its own, which imports the script)."""
    import subprocess
    import sys

    out, work = tmp_path / "out", tmp_path / "work"
    args = [*TINY, "--traverses", "2", "--table", str(REPO / "planners" / "tables" / "provisional.json")]
    cmd = [sys.executable, str(REPO / "experiments" / "near_to_far" / "run.py"), *args, "--out", str(out)]
    assert subprocess.run([*cmd, "--work", str(work)], capture_output=True).returncode == 0
    res = json.loads((out / "results.json").read_text())
    assert len(res["loop"]["per_traverse"]["measured_c3"]) == 2 and len(res["oracle"]["ssm_p5_m"]) == 1
    # the prior-only arm and the straight-line front, on a table whose speed levels are not the model's
    assert len(res["prior_only"]["measured_c3"]) == 1 and set(res["straight_front"]) == {"1.5", "1.25", "1", "0.75"}
    assert sorted(p.name for p in out.iterdir()) == ["closed_loop.png", "results.json", "results.md"]
    again = subprocess.run([*cmd, "--work", str(work), "--overwrite"], capture_output=True)  # from the caches
    assert again.returncode == 0 and "1 maps reused" in (out / "results.md").read_text()
