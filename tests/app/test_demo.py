"""The end-to-end demo: its output folder is refused or replaced whole, and ``--quick`` writes the full report."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from stability_nav.app import demo
from stability_nav.app.cli import main
from stability_nav.errors import ConfigError, OutputExistsError

#: Sections of report.md, in order.
REPORT_SECTIONS = (
    "# stability-nav demo",
    "## Ground truth: Table I",
    "## Estimator on unseen grass",
    "## Terrain map",
    "## Cost map and plan",
    "## Closed loop: planned path against the straight line",
    "## Near to far: the learned cost map against the oracle's",
    "## Labelled drive",
    "## RL policy on the same map",
)

#: Figures the report links (relative to report.md).
FIGURES = (
    "ground_truth.png",
    "evaluation/predictions.png",
    "map/terrain_map.png",
    "plan/plan.png",
    "near2far/costmaps.png",
    "drive/labels/path.png",
)

#: Files of the near-to-far stage (relative to the demo folder).
NEAR2FAR_FILES = (
    "near2far/collect/samples.npz",
    "near2far/model.pt",
    "near2far/model.md",
    "near2far/elevation.npz",
    "near2far/costmap.npz",
    "near2far/plan/plan.json",
    "near2far/closed_loop.json",
)


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _earlier_demo(tmp_path: Path) -> Path:
    out = tmp_path / "demo"
    (out / "plan").mkdir(parents=True)
    (out / "report.md").write_text("# an earlier demo\n")
    (out / "plan" / "plan.json").write_text("{}\n")
    return out


def test_cli_refuses_earlier_results_without_overwrite(tmp_path, capsys):
    out = _earlier_demo(tmp_path)
    before = _snapshot(out)
    assert main(["demo", "--quick", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("ERROR:")
    assert "already holds demo results" in err[0] and "--overwrite" in err[0]
    assert _snapshot(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["demo"]  # no staging folder beside it


def test_foreign_folder_is_refused_even_with_overwrite(tmp_path, capsys):
    (tmp_path / "notes.txt").write_text("mine\n")
    assert main(["demo", "--out", str(tmp_path), "--overwrite"]) == 2
    assert "did not write (notes.txt)" in capsys.readouterr().err
    assert (tmp_path / "notes.txt").read_text() == "mine\n"


def test_out_that_is_a_file_is_refused(tmp_path):
    (tmp_path / "f").write_text("x")
    with pytest.raises(ConfigError, match="is a file"):
        demo.check_demo_out(tmp_path / "f", overwrite=True)


def test_check_demo_out_accepts_new_empty_and_overwrite(tmp_path):
    assert demo.check_demo_out(tmp_path / "new", overwrite=False) == tmp_path / "new"
    (tmp_path / "empty").mkdir()
    demo.check_demo_out(tmp_path / "empty", overwrite=False)
    demo.check_demo_out(_earlier_demo(tmp_path), overwrite=True)
    with pytest.raises(OutputExistsError, match="--overwrite"):
        demo.check_demo_out(tmp_path / "demo", overwrite=False)


def test_failed_stage_leaves_nothing_and_keeps_earlier_results(tmp_path, monkeypatch):
    def fail(*args, **kwargs):
        raise ConfigError("simulated failure")

    monkeypatch.setattr(demo, "simulate_stage", fail)
    with pytest.raises(ConfigError, match="simulated failure"):
        demo.run_demo(tmp_path / "new", log=lambda s: None)
    assert list(tmp_path.iterdir()) == []  # neither the folder nor a staging folder remains

    out = _earlier_demo(tmp_path)
    before = _snapshot(out)
    with pytest.raises(ConfigError, match="simulated failure"):
        demo.run_demo(out, overwrite=True, log=lambda s: None)
    assert _snapshot(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["demo"]


def test_staged_demo_folder_replaces_contents_on_success(tmp_path):
    from stability_nav.io.outputs import staged_output

    out = _earlier_demo(tmp_path)
    with staged_output(out, kind="dir", overwrite=True, check=demo.check_demo_out, replace_all=True) as stage:
        assert stage.parent.parent == tmp_path and stage.parent.name.startswith(".demo.")
        (stage / "report.md").write_text("# new\n")
    assert _snapshot(out) == {"report.md": b"# new\n"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["demo"]


@pytest.mark.slow
def test_quick_demo_writes_the_report(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--quick", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert re.search(r"\[9/9\] report done in [\d.]+ s", printed)
    assert f"everything is in {str(out)!r}" in printed
    report = (out / "report.md").read_text()
    positions = [report.find(s) for s in REPORT_SECTIONS]
    assert -1 not in positions and positions == sorted(positions), positions
    assert "| pavement_1.0 |" in report and "| grass_1.0 |" in report  # Table I rows
    assert re.search(r"\| model \| \d+ \|", report)  # the metrics table
    assert "| solved | yes |" in report
    for fig in FIGURES:
        assert f"]({fig})" in report and (out / fig).stat().st_size > 0, fig
    _check_near2far(out, report)
    if demo.shipped_policy() is not None:
        assert "](rl/rollout.png)" in report and (out / "rl" / "rollout.png").is_file()
    assert not [p for p in tmp_path.iterdir() if p.name != "demo"]  # staging folder renamed away
    assert main(["demo", "--quick", "--out", str(out)]) == 2  # a second run is refused without --overwrite


def _check_near2far(out: Path, report: str) -> None:
    """The near-to-far stage of a quick demo: its files, the learned cost map, the plan, the report and demo.json."""
    import json

    import numpy as np

    from stability_nav.planners.costmap import StabilityCostmap

    for name in NEAR2FAR_FILES:
        assert (out / name).stat().st_size > 0, name
    n = json.loads((out / "demo.json").read_text())["near2far"]
    assert n["model"]["samples"] > 10 and n["model"]["drives"] == 2
    assert 0 not in n["model"]["map_seeds"]  # the demo map (seed 0) is never trained on
    assert n["model"]["final_mse"] < n["model"]["label_variance"]  # a real model: better than the mean label
    learned = StabilityCostmap.load(out / "near2far" / "costmap.npz")
    oracle = StabilityCostmap.load(out / "map" / "costmap.npz")
    assert learned.instability.shape[1:] == oracle.instability.shape[1:]
    # the prediction where the look sensed the ground, the training pairs' mean label per level elsewhere
    assert np.isfinite(learned.instability).all() and learned.provenance["prior"]["source"] == "constant"
    assert len(n["prior"]) == len(learned.speeds_mps) and 0.0 < n["known_share"] < 1.0
    at_prior = learned.instability == np.asarray(n["prior"], np.float32)[:, None, None]
    assert at_prior.all(axis=0).mean() == pytest.approx(1.0 - n["known_share"], abs=0.01)
    assert n["plan"]["solved"] and n["drive"]["reached"]
    plan = json.loads((out / "near2far" / "plan" / "plan.json").read_text())
    oracle_plan = json.loads((out / "plan" / "plan.json").read_text())
    xy = np.asarray([w[:2] for w in plan["waypoints"]])
    assert len(xy) >= 2 and np.hypot(*np.diff(xy, axis=0).T).sum() == pytest.approx(n["plan"]["length_m"], rel=0.05)
    assert plan["waypoints"] != oracle_plan["waypoints"]
    drive = json.loads((out / "near2far" / "closed_loop.json").read_text())["near_to_far"]
    assert drive["time_to_goal_s"] == pytest.approx(n["drive"]["time_to_goal_s"])
    row = re.search(r"\| time to goal \(s\) \| ([\d.]+) \| ([\d.]+) \| ([\d.]+) \|", report)
    assert row and float(row[3]) == pytest.approx(drive["time_to_goal_s"], abs=0.06)
    assert f"on {n['known_share']:.0%} of the cells, is the learned cost map" in report


def test_near2far_map_seeds_never_the_demo_map():
    from stability_nav.limits import SEED_MAX

    assert demo.DemoConfig(seed=5).near2far_map_seeds() == (6, 7, 8)
    assert demo.DemoConfig.quick_config(seed=5).near2far_map_seeds() == (6, 7)
    top = demo.DemoConfig(seed=SEED_MAX).near2far_map_seeds()
    assert top == (0, 1, 2) and SEED_MAX not in top


def _costmaps():
    import numpy as np

    from stability_nav.planners.costmap import StabilityCostmap

    rng = np.random.default_rng(0)
    oracle = StabilityCostmap.from_array(rng.uniform(0, 0.3, (2, 40, 40)), [1.0, 1.5], 0.25)
    learned = rng.uniform(0, 0.3, (3, 40, 40))
    learned[:, 20:] = np.nan  # the half the look never sensed
    return oracle, StabilityCostmap.from_array(learned, [0.5, 1.0, 1.5], 0.25)


def _plan(xy):
    import numpy as np

    from stability_nav.planners.plan import PlanResult

    wp = np.column_stack([np.asarray(xy, float), np.zeros(len(xy)), np.ones(len(xy))])
    return PlanResult(solved=True, planner="bitstar", status="Exact solution", waypoints=wp, time_s=9.0)


def test_near2far_figure_shows_both_maps_and_unknown_grey(tmp_path):
    import numpy as np
    from matplotlib.image import imread

    from stability_nav.maps import generate_terrain_map
    from stability_nav.planners.plan import PlanResult

    oracle, learned = _costmaps()
    tmap = generate_terrain_map(0, size_m=10.0)
    plans = {"oracle": _plan([[1, 5], [5, 8], [9, 5]]), "near_to_far": PlanResult(solved=False, planner="x", status="")}
    path = demo.near2far_figure(oracle, learned, plans, tmap, 1.5, 0.3, tmp_path / "f.png")
    img = imread(path)[..., :3]
    grey = np.all(np.abs(img - 0.7) < 0.01, axis=-1)  # the unknown cells' colour
    left, right = grey[:, : img.shape[1] // 2], grey[:, img.shape[1] // 2 :]
    assert right.sum() > 10 * max(left.sum(), 1)  # only the learned map (right) has unknown cells


def test_near2far_report_table_has_the_three_drives():
    cfg = demo.DemoConfig.quick_config()
    keys = {"time_to_goal_s": 0.0, "predicted_mean": 0.0, "reached": True}
    drives = {"straight": {**keys, "time_to_goal_s": 8.04}, "planned": {**keys, "time_to_goal_s": 11.5}}
    n = {
        "model": {
            "samples": 321,
            "drives": 2,
            "map_seeds": [1, 2],
            "epochs": 10,
            "final_mse": 0.002,
            "label_variance": 0.004,
        },
        "prior": [0.012, 0.058, 0.112],
        "known_share": 0.31,
        "plan": {"solved": True, "time_s": 10.0, "length_m": 8.5, "status": "Exact solution"},
        "drive": {**keys, "time_to_goal_s": 10.26, "predicted_mean": 0.0421},
    }
    text = "\n".join(demo._report_near2far(n, drives, cfg))
    assert "|  | straight line | oracle-planned | near-to-far-planned |" in text
    assert "| time to goal (s) | 8.0 | 11.5 | 10.3 |" in text
    assert "| predicted instability, mean | 0.000 | 0.000 | 0.042 |" in text
    assert "321 labelled cells" in text and "seeds 1, 2" in text and "on 31% of the cells, is the learned" in text
    assert "unsensed cells at the training pairs' mean label per speed level, 0.012 / 0.058 / 0.112" in text
    assert "](near2far/costmaps.png)" in text
    unsolved = {**n, "plan": {**n["plan"], "solved": False, "status": "refused: start blocked"}, "drive": {}}
    text = "\n".join(demo._report_near2far(unsolved, drives, cfg))
    assert "no near-to-far drive" in text and "| time to goal (s) | 8.0 | 11.5 | – |" in text
