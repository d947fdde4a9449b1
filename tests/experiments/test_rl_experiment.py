"""experiments/rl/run.py: runs made with another shipped estimator or observation are stale, never silently reused."""

from __future__ import annotations

import importlib.util
import json
import math
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[2] / "experiments" / "rl" / "run.py"


def _load(name: str, monkeypatch):
    """The script as module ``name`` (registered while the test runs: its dataclasses look their module up)."""
    spec = importlib.util.spec_from_file_location(name, SCRIPT)
    module = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, name, module)
    spec.loader.exec_module(module)
    return module


@pytest.fixture
def rl(tmp_path, monkeypatch):
    module = _load("rl_experiment", monkeypatch)
    monkeypatch.setattr(module, "HERE", tmp_path)
    monkeypatch.setattr(module, "estimator_sha256", lambda: "new")
    return module


def _episodes(maps) -> dict:
    return {"episodes": [{"map_seed": m} for m in maps], "summary": {}}


#: The experiment's held-out maps, every one of them a camera map too.
HELD_OUT = tuple(range(1000, 1006))


def _result(path: Path, sha: str | None, terrain_obs: str | None = "sensed", maps=(HELD_OUT, HELD_OUT)) -> None:
    """A result file of the estimator ``sha`` and ``terrain_obs`` (None: not recorded), evaluated on ``maps``
    (held-out maps, camera maps)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    made = {"eval": _episodes(maps[0]), "camera_eval": _episodes(maps[1])}
    made.update({} if sha is None else {"estimator_sha256": sha})
    path.write_text(json.dumps(made if terrain_obs is None else {**made, "terrain_obs": terrain_obs}))


def test_estimator_sha256_is_the_shipped_weights(monkeypatch):
    module = _load("rl_experiment_real", monkeypatch)
    sha = module.estimator_sha256()
    assert len(sha) == 64 and sha == module.estimator_sha256()


def test_current_results_are_kept_missing_ones_made(rl, tmp_path):
    _result(rl.run_dir("0.0", 0) / "eval.json", "new")
    for name in rl.REFERENCES:
        _result(tmp_path / "references" / f"{name}.json", "new")
    jobs, refs, sha = rl.pending(["0.0"], overwrite=False)
    assert sha == "new" and refs == []
    assert jobs == [("0.0", s) for s in rl.SEEDS if s != 0]


def test_seeds_choose_the_runs_made_aggregated_and_named_in_the_command(rl, tmp_path):
    _result(rl.run_dir("0.0", 0) / "eval.json", "new")
    jobs, _, _ = rl.pending(["0.0"], overwrite=False, references=False, seeds=(0, 5))
    assert jobs == [("0.0", 5)]
    args = rl.parse_args(["--seeds", "0,5"])
    assert args.seeds == (0, 5) and rl.command_line(args).endswith(" --seeds 0,5")
    assert "--seeds" not in rl.command_line(rl.parse_args([]))
    assert not rl.has_results(rl.Setup(root=tmp_path, seeds=(7,), terrain_obs="sensed"))
    assert rl.has_results(rl.Setup(root=tmp_path, seeds=(0,), terrain_obs="sensed"))


@pytest.mark.parametrize("old", ["old", None])
def test_stale_results_stop_the_command_and_overwrite_remakes_them(rl, tmp_path, capsys, old):
    run = rl.run_dir("3.0", 1)
    _result(run / "eval.json", old)  # None: an eval.json from before the field existed
    (run / "policy.zip").write_bytes(b"trained with the old estimator")
    ref = tmp_path / "references" / f"{next(iter(rl.REFERENCES))}.json"
    _result(ref, old)
    with pytest.raises(SystemExit) as err:
        rl.pending(["3.0"], overwrite=False)
    msg = str(err.value)
    assert "runs/w3.0_s1" in msg and ref.name in msg and "--overwrite" in msg and "\n" not in msg
    assert (run / "policy.zip").is_file() and ref.is_file()  # nothing touched without --overwrite
    jobs, refs, _ = rl.pending(["3.0"], overwrite=True)
    assert ("3.0", 1) in jobs and ref.stem in refs
    assert not run.exists() and not ref.exists()  # the old policy is not reused for the new estimator


def test_every_held_out_map_is_a_camera_map(rl):
    assert rl.EVAL_MAPS == rl.CAMERA_MAPS == HELD_OUT
    assert rl.Setup().camera_maps == HELD_OUT and "--camera-maps" not in rl.command_line(rl.parse_args([]))


def test_results_on_other_maps_are_evaluated_again_keeping_their_policies(rl, tmp_path):
    """A run evaluated on three camera maps is named by one line; --overwrite evaluates it again, never retrains."""
    run = rl.run_dir("res0.0", 0)
    _result(run / "eval.json", "new", maps=(HELD_OUT, HELD_OUT[:3]))
    (run / "policy.zip").write_bytes(b"policy")
    (run / "estimator.sha256").write_text("new\n")
    (run / "config.json").write_text(json.dumps({"env_kwargs": {"terrain_obs": "sensed"}}))
    ref = tmp_path / "references" / "terrain_aware.json"
    _result(ref, "new", maps=(HELD_OUT, HELD_OUT[:3]))
    for name in rl.REFERENCES:
        if name != "terrain_aware":
            _result(tmp_path / "references" / f"{name}.json", "new")
    with pytest.raises(SystemExit) as err:
        rl.pending(["res0.0"], overwrite=False, seeds=(0,))
    msg = str(err.value)
    assert "runs/res_w0.0_s0" in msg and "terrain_aware.json" in msg and "evaluated on other maps" in msg
    assert "--camera-maps 1000,1001,1002,1003,1004,1005" in msg and "policies are kept" in msg and "\n" not in msg
    assert "another estimator" not in msg and (run / "eval.json").is_file()  # nothing touched without --overwrite
    # on the maps it was made with, it is current
    assert rl.pending(["res0.0"], False, seeds=(0,), references=False, maps=(HELD_OUT, HELD_OUT[:3]))[0] == []
    jobs, refs, _ = rl.pending(["res0.0"], overwrite=True, seeds=(0,))
    assert jobs == [("res0.0", 0)] and refs == ["terrain_aware"]
    assert not (run / "eval.json").exists() and not ref.exists()
    assert rl.reusable_policy(run, "new", "sensed")  # so it is evaluated again, not retrained


def test_a_policy_evaluated_again_keeps_the_figures_of_its_training(rl):
    kept = rl.training_record({"train_wall_s": 512.3, "peak_rss_mb": 801.0}, measured_s=0.2)
    assert kept == {"train_wall_s": 512.3, "peak_rss_mb": 801.0}  # not the 0.2 s of finding the policy
    older = rl.training_record({"train_wall_s": 512.3}, measured_s=0.2)
    assert older["train_wall_s"] == 512.3 and older["peak_rss_mb"] > 0  # no record: this process's peak
    assert rl.training_record({}, measured_s=7.04)["train_wall_s"] == 7.0


def test_a_page_never_mixes_maps(rl, tmp_path):
    _result(rl.run_dir("0.0", 0) / "eval.json", "new")
    _result(rl.run_dir("0.0", 1) / "eval.json", "new", maps=(HELD_OUT, HELD_OUT[:3]))
    three = rl.Setup(root=tmp_path, camera_maps=HELD_OUT[:3])
    assert rl._result_with(rl.run_dir("0.0", 0) / "eval.json", rl.Setup(root=tmp_path)) is not None
    assert rl._result_with(rl.run_dir("0.0", 1) / "eval.json", rl.Setup(root=tmp_path)) is None
    assert rl._result_with(rl.run_dir("0.0", 1) / "eval.json", three) is not None
    assert rl.has_results(three) and rl.has_results(rl.Setup(root=tmp_path))
    assert not rl.has_results(rl.Setup(root=tmp_path, camera_maps=(1000,)))


def test_results_of_another_observation_are_stale(rl, tmp_path, capsys):
    """Results without a recorded observation were made with the map's truth (oracle): stale for the sensed one."""
    run = rl.run_dir("0.0", 0)
    _result(run / "eval.json", "new", terrain_obs=None)
    for name in rl.REFERENCES:
        _result(tmp_path / "references" / f"{name}.json", "new", terrain_obs="oracle")
    jobs, refs, _ = rl.pending(["0.0"], overwrite=False, terrain_obs="oracle")
    assert ("0.0", 0) not in jobs and refs == []  # current for --terrain-obs oracle
    with pytest.raises(SystemExit) as err:
        rl.pending(["0.0"], overwrite=False, terrain_obs="sensed")
    assert "runs/w0.0_s0" in str(err.value) and "--terrain-obs sensed" in str(err.value)
    assert rl.made_with(run / "eval.json", "new", "oracle") and not rl.made_with(run / "eval.json", "new", "sensed")


def test_each_observation_has_its_results_folder_and_its_env(rl, tmp_path):
    assert rl.TERRAIN_OBS_DEFAULT == "sensed" and rl.Setup().terrain_obs == "sensed"
    assert rl.Setup().folder == tmp_path / "sensed" and rl.Setup(terrain_obs="oracle").folder == tmp_path
    assert rl.Setup(root=tmp_path / "x").folder == tmp_path / "x"
    for obs in ("sensed", "oracle"):
        cfg = rl.train_config("4.2", 0, rl.Setup(terrain_obs=obs))
        assert cfg.env_kwargs == {**rl.ENV_KWARGS, "terrain_obs": obs}
        assert rl.reference_controller("terrain_aware", obs).terrain_obs == obs
    args = rl.parse_args([])
    assert args.terrain_obs == "sensed" and "--terrain-obs" not in rl.command_line(args)
    assert rl.command_line(rl.parse_args(["--terrain-obs", "oracle"])).endswith(" --terrain-obs oracle")
    with pytest.raises(SystemExit) as err:  # nothing made with the sensed observation yet
        rl.main(["--report-only"])
    assert "holds no results made with --terrain-obs sensed" in str(err.value)


def test_an_unevaluated_policy_is_reused_only_with_its_estimator_and_observation(rl):
    run = rl.run_dir("3.0", 2)
    run.mkdir(parents=True)
    (run / "policy.zip").write_bytes(b"policy")
    (run / "config.json").write_text(json.dumps({"env_kwargs": {"terrain_obs": "sensed"}}))
    assert not rl.reusable_policy(run, "new")  # no record of the estimator it was trained with
    (run / "estimator.sha256").write_text("old\n")
    assert not rl.reusable_policy(run, "new")
    (run / "estimator.sha256").write_text("new\n")
    assert rl.reusable_policy(run, "new") and rl.reusable_policy(run, "new", "sensed")
    assert not rl.reusable_policy(run, "new", "oracle")


def test_the_page_names_world_estimator_command_and_keeps_its_reading(rl, tmp_path):
    """A rebuilt page keeps the committed first line's form and the hand-written reading section."""
    import argparse
    import shutil

    here = SCRIPT.parent
    for name in ("reference.json", "results.md"):
        shutil.copy(here / name, tmp_path / name)
    shutil.copytree(here / "references", tmp_path / "references")
    shutil.copytree(here / "runs", tmp_path / "runs", ignore=shutil.ignore_patterns("*.zip", "logs"))
    sha = (here / "runs" / "w0.0_s0" / "estimator.sha256").read_text().strip()
    rl.estimator_sha256 = lambda: sha  # the estimator the committed runs were made with
    results = json.loads((here / "results.json").read_text())
    timesteps = json.loads((here / "runs" / "w0.0_s0" / "config.json").read_text())["timesteps"]
    arms = ",".join(results)  # the committed page's arms
    args = argparse.Namespace(timesteps=timesteps, arms=arms, workers=2, terrain_obs="oracle")
    rl.report(results, timesteps, rl.command_line(args), rl.Setup(timesteps=timesteps, terrain_obs="oracle"))
    page, committed = (tmp_path / "results.md").read_text(), (here / "results.md").read_text()
    assert page.splitlines()[0] == committed.splitlines()[0]
    assert page.count(rl.READING_HEADING) == 1 and rl.kept_reading(tmp_path / "results.md") == rl.kept_reading(
        here / "results.md"
    )


def _eval(summary: dict, camera: dict, **extra) -> dict:
    held_out, cam = _episodes(HELD_OUT), _episodes(HELD_OUT)
    return {
        "estimator_sha256": "new",
        "eval": {**held_out, "summary": summary},
        "camera_eval": {**cam, "summary": camera},
        **extra,
    }


def test_cost_limit_arms_and_references_aggregate_with_their_keys_and_the_front(rl, tmp_path):
    for seed, (t, c3) in enumerate([(9.0, 0.10), (12.0, 0.02)]):
        run = rl.run_dir("limit10.0", seed)
        run.mkdir(parents=True)
        summary = {"success_rate": 1.0, "episode_cost": 4.0 + seed}
        extra = {"seed": seed, "train_wall_s": 1.0, "peak_rss_mb": 1.0, "lagrangian_multiplier": 0.5 + seed}
        (run / "eval.json").write_text(json.dumps(_eval(summary, {"time_to_goal_s": t, "measured_c3": c3}, **extra)))
    refs = {"goal_seeker_full_speed": (8.0, 0.20), "goal_seeker_half_speed": (14.0, 0.05), "terrain_aware": (10.0, 0.2)}
    for name, (t, c3) in refs.items():
        path = rl.reference_path(name)
        path.parent.mkdir(parents=True, exist_ok=True)
        spec = {"name": name, **rl.REFERENCES[name]}
        path.write_text(json.dumps(_eval({}, {"time_to_goal_s": t, "measured_c3": c3}, **spec)))
    assert rl.aggregate(rl.TIMESTEPS, rl.Setup(root=tmp_path, terrain_obs="sensed")) == {}  # not the sensed one's
    results = rl.aggregate(rl.TIMESTEPS, rl.Setup(terrain_obs="oracle"))  # none recorded: made with the truth
    arm = json.loads((tmp_path / "results.json").read_text())["limit10.0"]
    assert arm == results["limit10.0"] and arm["cost_limit"] == 10.0 and arm["cost_weight"] == 0.0
    assert arm["timesteps"] == rl.TIMESTEPS and arm["seeds"] == [0, 1] and arm["episode_cost"] == [4.0, 5.0]
    assert arm["lagrangian_multiplier"] == [0.5, 1.5]
    # front (8 s, 0.20) -> (14 s, 0.05): at 9 s 0.175, so 0.10 lies 3/7 below; 12 s: 0.10, so 0.02 lies 0.8 below
    assert arm["below_front"] == pytest.approx([3 / 7, 0.8], abs=1e-4)
    ref = json.loads((tmp_path / "reference.json").read_text())
    half = ref["goal_seeker_half_speed"]
    assert half["speed_fraction"] == 0.5 and half["below_front"] == [0.0]
    aware = ref["terrain_aware"]
    assert aware["controller"] == "terrain_aware" and "speed_fraction" not in aware
    assert aware["time_to_goal_s"] == [None] and aware["camera_time_to_goal_s"] == [10.0]
    assert aware["below_front"] == pytest.approx([-1 / 3], abs=1e-4)  # front at 10 s: 0.15, and 0.2 lies above it
    cfg = rl.train_config("limit10.0", 1, rl.Setup())
    assert cfg.lagrangian.cost_limit == 10.0 and cfg.lagrangian.lambda_lr == rl.LAMBDA_LR and cfg.cost_weight == 0.0
    assert rl.train_config("3.0", 1, rl.Setup()).lagrangian is None


def test_the_front_figure_draws_arms_with_seed_bars_and_the_references(rl, tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    results = {"3.0": {"camera_time_to_goal_s": [9.0, 10.0, None], "measured_c3": [0.10, 0.06, 0.2]}}
    refs = {
        "goal_seeker_full_speed": {"speed_fraction": 1.0, "camera_time_to_goal_s": [8.0], "measured_c3": [0.20]},
        "goal_seeker_half_speed": {"speed_fraction": 0.5, "camera_time_to_goal_s": [14.0], "measured_c3": [0.05]},
        "terrain_aware": {"controller": "terrain_aware", "camera_time_to_goal_s": [10.0], "measured_c3": [0.2]},
    }
    saved = []
    real = plt.Figure.savefig
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(plt.Figure, "savefig", lambda fig, path, **kw: (saved.append(fig), real(fig, path, **kw))[1])
        rl.front_figure(tmp_path / "front.png", results, refs)
    assert (tmp_path / "front.png").stat().st_size > 0
    ax = saved[0].axes[0]
    bar = ax.containers[0]  # the arm's mean over its two seeds with both times, sd bars on both axes
    assert bar.lines[0].get_xdata()[0] == pytest.approx(9.5) and bar.lines[0].get_ydata()[0] == pytest.approx(0.08)
    labels = [t.get_text() for t in ax.texts]
    assert len(labels) == 3 and any("terrain-aware" in t for t in labels)
    front = ax.lines[0]
    assert front.get_xdata()[0] == 8.0 and front.get_xdata()[-1] == 14.0
    rl.front_figure(tmp_path / "none.png", {}, {})
    assert not (tmp_path / "none.png").exists()


def test_the_references_are_five_constant_speeds_the_terrain_aware_controller_and_the_sensed_planner(rl):
    from stability_nav.rl.controllers import GoalSeeker, TerrainAwareSeeker

    speeds = sorted(s["speed_fraction"] for s in rl.REFERENCES.values() if "speed_fraction" in s)
    assert len(speeds) >= 5 and speeds[-1] == 1.0 and speeds[0] == pytest.approx(1 / 3)
    for name, spec in rl.REFERENCES.items():
        ctrl = rl.reference_controller(name)
        if "speed_fraction" in spec:
            assert type(ctrl) is GoalSeeker and ctrl.speed == spec["speed_fraction"]
        elif spec["controller"] == "sensed_planner":  # built on each map's env: the residual arms' base
            assert ctrl.func.__name__ == "SensedPlanController" and ctrl.keywords["switch_margin"] == 0.05
        else:
            assert isinstance(ctrl, TerrainAwareSeeker) and spec["controller"] == "terrain_aware"
    assert "sensed_planner" in rl.references_for("sensed") and "sensed_planner" not in rl.references_for("oracle")
    assert set(rl.references_for("oracle")) == set(rl.REFERENCES) - {"sensed_planner"}


def test_a_small_reference_run_goes_through_the_task_runner_to_the_page(rl, tmp_path):
    """One reference on one map with 2 s episodes (camera C3 included), through run_tasks, then the page."""
    setup = rl.Setup(root=tmp_path / "small", eval_maps=(1000,), camera_maps=(1000,), episode_s=2.0)
    task = rl.Task("reference", "terrain_aware", None, "new", setup)
    rl.run_all([task], workers=1, cluster=None, command="python experiments/rl/run.py --references-only")
    res = json.loads(rl.reference_path("terrain_aware", setup.folder).read_text())
    assert res["controller"] == "terrain_aware" and res["controller_params"]["smooth_m"] == 0.05
    assert res["terrain_obs"] == "sensed" == res["controller_params"]["terrain_obs"]  # the default observation
    assert [e["map_seed"] for e in res["camera_eval"]["episodes"]] == [1000]
    assert math.isfinite(res["camera_eval"]["summary"]["measured_c3"])
    assert res["eval"]["episodes"][0]["end"] == "time_limit" and res["eval"]["summary"]["episode_s"] == 2.0
    page = (setup.folder / "results.md").read_text()
    assert page.startswith("# Scripted references") and "terrain-aware scripted controller" in page


def test_the_sac_arm_is_opt_in_and_aggregates_with_its_algo(rl, tmp_path):
    assert "sac3.0" in rl.ARMS and "sac3.0" not in rl.DEFAULT_ARMS
    assert rl.parse_args(["--arms", "sac3.0"]).arm_list == ["sac3.0"]
    cfg = rl.train_config("sac3.0", 2, rl.Setup())
    assert cfg.algo == "sac" and cfg.cost_weight == 3.0 and cfg.warm_start and cfg.lagrangian is None
    assert cfg.sac_ent_coef == rl.SAC["sac_ent_coef"] and cfg.gamma == rl.GAMMA and cfg.seed == 2
    assert rl.train_config("3.0", 2, rl.Setup()).algo == "ppo"
    assert rl.run_dir("sac3.0", 0).name == "sac_w3.0_s0"
    for arm, algo in (("sac3.0", {"algo": "sac"}), ("3.0", {})):
        run = rl.run_dir(arm, 0)
        run.mkdir(parents=True)
        extra = {"seed": 0, "train_wall_s": 1.0, "peak_rss_mb": 1.0, **algo}
        made = _eval({"success_rate": 0.5}, {"measured_c3": 0.1}, **extra)
        (run / "eval.json").write_text(json.dumps(made))
    setup = rl.Setup(terrain_obs="oracle")
    results = rl.aggregate(rl.TIMESTEPS, setup)
    entry = results["sac3.0"]
    assert entry["algo"] == "sac" and entry["cost_weight"] == 3.0 and entry["success_rate"] == [0.5]
    assert set(entry) == set(results["3.0"]) | {"algo"}  # the keys of a PPO arm, and the learner
    results = {"sac3.0": entry}
    rl.report(results, rl.TIMESTEPS, "python experiments/rl/run.py --arms sac3.0", setup)
    page = (tmp_path / "results.md").read_text()
    assert page.startswith("# PPO and SAC on RoughTerrainNav-v0: SAC, cost_weight 3")
    assert "SAC arms: SB3 SAC (MlpPolicy 256x256" in page and f"{rl.TIMESTEPS} SAC env steps per run" in page
    assert "SAC arms" not in rl._setup_text(setup, ("3.0",))


def test_the_planner_taught_arms_clone_the_planner_and_see_a_wide_patch(rl):
    assert {"plan0.0", "planlimit10.0"} <= set(rl.ARMS) and not {"plan0.0", "planlimit10.0"} & set(rl.DEFAULT_ARMS)
    cfg = rl.train_config("planlimit10.0", 1, rl.Setup())
    assert cfg.teacher == "planner" and cfg.lagrangian.cost_limit == 10.0 and cfg.warm_start
    assert (cfg.env_kwargs["patch_cells"], cfg.env_kwargs["patch_cell_m"]) == rl.WIDE_PATCH
    factory = rl.teacher_factory(rl.ARMS["planlimit10.0"])
    assert factory.keywords == rl.PLANNER_TEACHER and factory.func.__name__ == "PlannedPathController"
    assert rl.teacher_factory(rl.ARMS["limit10.0"]) is None  # GoalSeeker, built by the training code
    assert "patch_cells" not in rl.train_config("limit10.0", 1, rl.Setup()).env_kwargs
    assert rl.ARMS["planlimit10.0"].label == "cost_limit 10 (PPO-Lagrangian, planner's clone)"
    assert rl.ARMS["plan0.0"].label == "cost_weight 0 (planner's clone)"
    assert rl.run_dir("planlimit10.0", 0).name == "plan_limit10.0_s0"
    assert set(rl.ARMS) <= set(rl.COLOURS)  # every arm has its colour in the figures


def test_the_sensed_planner_taught_arms_clone_it_on_the_sensed_observation(rl):
    arms = {"splan0.0", "splanlimit10.0"}
    assert arms <= set(rl.ARMS) and not arms & set(rl.DEFAULT_ARMS)
    cfg = rl.train_config("splanlimit10.0", 1, rl.Setup())
    assert cfg.teacher == "sensed_planner" and cfg.lagrangian.cost_limit == 10.0 and cfg.warm_start
    assert cfg.env_kwargs["terrain_obs"] == "sensed" and "patch_cells" not in cfg.env_kwargs
    factory = rl.teacher_factory(rl.ARMS["splanlimit10.0"])
    assert factory.func.__name__ == "SensedPlanController"
    assert factory.keywords["threshold"] == rl.SENSED_PLANNER_TEACHER["threshold"]
    assert factory.keywords["model"].training_data["label_level_means"]  # the tracked model, its prior recorded
    assert rl.ARMS["splanlimit10.0"].label == "cost_limit 10 (PPO-Lagrangian, sensed planner's clone)"
    assert rl.ARMS["splan0.0"].label == "cost_weight 0 (sensed planner's clone)"
    assert rl.run_dir("splan0.0", 2).name == "splan_w0.0_s2"
    assert "Sensed-planner-taught arms" in rl._setup_text(rl.Setup(), ("splan0.0",))
    assert "Sensed-planner-taught arms" not in rl._setup_text(rl.Setup(), ("plan0.0",))


def test_the_sensed_planner_arms_are_refused_on_the_oracle_observation(rl, capsys):
    with pytest.raises(SystemExit):
        rl.parse_args(["--arms", "splan0.0,0.0", "--terrain-obs", "oracle"])
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "splan0.0" in err and "--terrain-obs sensed" in err and "0.0," not in err


def test_the_residual_arms_set_the_speed_over_the_sensed_planner(rl):
    arms = {"res0.0", "reslimit5.0"}
    assert arms <= set(rl.ARMS) and not arms & set(rl.DEFAULT_ARMS)
    cfg = rl.train_config("reslimit5.0", 2, rl.Setup())
    assert cfg.base == "sensed_planner" and cfg.teacher == "base" and cfg.lagrangian.cost_limit == 5.0
    assert cfg.env_kwargs["terrain_obs"] == "sensed" and cfg.warm_start
    assert rl.teacher_factory(rl.ARMS["reslimit5.0"]) is None  # the training code clones the base at fraction 1
    base = rl.base_factory(rl.ARMS["reslimit5.0"])
    assert base.func.__name__ == "SensedPlanController"
    assert base.keywords["threshold"] == rl.SENSED_PLANNER_TEACHER["threshold"]
    assert base.keywords["switch_margin"] == rl.RESIDUAL_BASE["switch_margin"] > 0  # the teacher's is 0
    assert "switch_margin" not in rl.teacher_factory(rl.ARMS["splan0.0"]).keywords
    assert rl.base_factory(rl.ARMS["splan0.0"]) is None
    assert rl.ARMS["reslimit5.0"].label == "cost_limit 5 (PPO-Lagrangian, speed over the sensed planner)"
    assert rl.ARMS["res0.0"].label == "cost_weight 0 (speed over the sensed planner)"
    assert rl.run_dir("res0.0", 1).name == "res_w0.0_s1"
    assert "Residual arms" in rl._setup_text(rl.Setup(), ("res0.0",))
    seen = rl.train_config("resn2flimit5.0", 0, rl.Setup())
    assert seen.base == "sensed_planner" and seen.env_kwargs["near2far"] == "experiments/rl/near2far/near2far.pt"
    assert "near2far" not in cfg.env_kwargs
    assert rl.ARMS["resn2flimit5.0"].label.endswith("speed over the sensed planner, near-to-far prediction observed)")
    assert "near-to-far prediction observed" in rl._setup_text(rl.Setup(), ("resn2flimit5.0",))
    assert "Residual arms" not in rl._setup_text(rl.Setup(), ("splan0.0",))


def test_the_per_step_limit_arm_bounds_the_mean_cost_per_step(rl, tmp_path):
    cfg = rl.train_config("resstep0.08", 0, rl.Setup())
    assert cfg.lagrangian.constraint == "step_mean" and cfg.lagrangian.cost_limit == 0.08 and cfg.base
    assert rl.train_config("reslimit5.0", 0, rl.Setup()).lagrangian.constraint == "episode_sum"
    assert rl.ARMS["resstep0.08"].label == "cost_limit 0.08 per step (PPO-Lagrangian, speed over the sensed planner)"
    assert 'a limit "per step" bounds' in rl._setup_text(rl.Setup(), ("resstep0.08",))
    sde = rl.train_config("ressdestep0.08", 0, rl.Setup())
    assert sde.sde_sample_freq == rl.SDE_SAMPLE_FREQ == 10 and sde.lagrangian == cfg.lagrangian
    assert cfg.sde_sample_freq is None and rl.ARMS["ressdestep0.08"].label.endswith("state-dependent exploration)")
    assert "gSDE" in rl._setup_text(rl.Setup(), ("ressdestep0.08",)) and "gSDE" not in rl._setup_text(rl.Setup())
    fast = rl.train_config("resstep0.08lr1", 0, rl.Setup()).lagrangian
    assert fast.lambda_lr == rl.LAMBDA_LR_FAST == 10 * rl.LAMBDA_LR == 10 * cfg.lagrangian.lambda_lr
    assert fast.constraint == "step_mean" and "lambda step 1," in rl.ARMS["resstep0.08lr1"].label
    run = rl.run_dir("resstep0.08", 0)
    run.mkdir(parents=True)
    extra = {"seed": 0, "train_wall_s": 1.0, "peak_rss_mb": 1.0, "terrain_obs": "sensed"}
    (run / "eval.json").write_text(json.dumps(_eval({"success_rate": 1.0}, {"measured_c3": 0.1}, **extra)))
    entry = rl.aggregate(rl.TIMESTEPS, rl.Setup(root=tmp_path))["resstep0.08"]
    assert entry["cost_limit"] == 0.08 and entry["constraint"] == "step_mean"


def test_the_residual_arms_are_refused_on_the_oracle_observation(rl, capsys):
    with pytest.raises(SystemExit):
        rl.parse_args(["--arms", "reslimit5.0", "--terrain-obs", "oracle"])
    assert "reslimit5.0" in capsys.readouterr().err.strip().splitlines()[-1]
