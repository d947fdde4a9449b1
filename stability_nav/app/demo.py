"""The end-to-end demo: every capability once, on embedded simulated defaults, into one folder with a report.

Stages (each a small function; :func:`run_demo` composes them):

====  ==========  ========================================================================================
 #    stage       what it does (library call)
====  ==========  ========================================================================================
 1    simulate    a grid of field trials, 4 terrains x the demo's speeds (ROS 2 bags;
                  :func:`~stability_nav.envs.trial_bags.simulate_grid`)
 2    dataset     C3 labels, the balanced 8 x 200 window dataset, Table I and the ground-truth figure
                  (:func:`~stability_nav.estimator.labels.build.build_dataset`, :mod:`~.estimator.labels.stats`)
 3    estimator   fine-tune the shipped estimator on pavement, dirt and dirt_rocks; evaluate it on the unseen
                  grass beside the baselines (:mod:`stability_nav.estimator.protocol`)
 4    plan        a demo :class:`~stability_nav.maps.TerrainMap`, its stability cost map from the shipped
                  instability table, a velocity-limited BIT* plan and its Nav2 exports
                  (:func:`~stability_nav.planners.run.plan_to_folder`)
 5    drive       the plan and the straight full-speed line driven in MuJoCo on that map
                  (:func:`~stability_nav.planners.closed_loop.drive_plan`); the straight drive scans the ground
                  with the range sensor: the robot's initial look at the map
 6    near2far    sensed drives on training maps of other seeds, labelled and paired
                  (:func:`~stability_nav.app.near2far.collect_to_folder`), a near-to-far model trained on them
                  (:func:`~stability_nav.app.near2far.train_to_file`), its cost map over the initial look's
                  elevation (:func:`~stability_nav.app.near2far.learned_costmap`), unsensed cells at the
                  training pairs' mean label per speed level (:func:`~stability_nav.app.near2far.under_prior`),
                  BIT* on it and that plan driven as in stage 5; the learned cost map beside the oracle's (the
                  stage 4 map, from every cell's true class)
 7    labels      the driven path labelled by the path labeller (per-window table, grid, Nav2 costmap,
                  figure; :func:`~stability_nav.estimator.path_labels.table.label_drive`)
 8    rl          the shipped PPO policy rolled out on the same map in ``RoughTerrainNav-v0``
====  ==========  ========================================================================================

Stages 4-8 use the shipped estimator (what the instability table and the RL cost were measured with), so the
cost map, the drives, the near-to-far labels, the path labels and the policy's cost share one scale. ``quick``
runs fewer trials (one speed), one epoch, a smaller map, a shorter planning budget and a smaller near-to-far
model (:meth:`DemoConfig.quick_config`). Every random draw comes from ``DemoConfig.seed`` (the near-to-far
training maps take the seeds after the demo map's, :meth:`DemoConfig.near2far_map_seeds`); OMPL's own generator
is left unseeded, and BIT* stops on a wall-clock budget.

Output folder (``out``): the output policy of :func:`~stability_nav.io.outputs.staged_output` (checked before
any work, locked while the demo runs, written into a hidden staging folder beside it and swapped in only when
every stage succeeded, so a failed or interrupted demo leaves ``out`` as it was), with the demo's own rule on
top (:func:`check_demo_out`: a folder holding anything but an earlier demo's results is refused).

Layout of ``out``:

=========================  ===================================================================================
entry                      content
=========================  ===================================================================================
``report.md``              Table I, the metrics table, the plan, the closed-loop comparison, the near-to-far
                           comparison, the RL rollout and the figures, with the time of every stage
``demo.json``              settings, per-stage wall times and the scalar results
``bags/``                  the simulated trials (one folder each: bag + ``trial.json``)
``dataset.npz``            the labelled window dataset; ``ground_truth.png`` (per terrain)
``model.pt``               the fine-tuned checkpoint; ``evaluation/`` its metrics and prediction figures
``map/``                   ``terrain_map.npz`` / ``.png`` (the demo map) and ``costmap.npz``
``plan/``                  ``plan.json``, Nav2 costmap and speed mask (PGM + YAML), ``plan.png``
``drive/``                 ``closed_loop.json`` (planned vs straight) and ``labels/`` (the path-label folder:
                           ``labels.parquet`` / ``.csv``, ``grid.npz``, Nav2 costmap, ``path.png``, ``meta.json``)
``near2far/``              ``collect/`` (the training drives: ``samples.npz``, ``elevation_<i>.npz``,
                           ``path_labels_<i>.npz``, ``meta.json``), ``model.pt`` and its card ``model.md``,
                           ``elevation.npz`` (the initial look), ``costmap.npz`` (the learned cost map),
                           ``plan/`` (as ``plan/`` above), ``closed_loop.json`` (the near-to-far plan driven) and
                           ``costmaps.png`` (the oracle's and the learned cost map at 1.5 m/s, both plans)
``rl/``                    ``rollout.json`` and ``rollout.png`` (the policy's path over the map)
=========================  ===================================================================================

Run it with ``stability-nav demo`` (which first prepares OpenGL for the simulated camera).
"""

from __future__ import annotations

import contextlib
import importlib.resources
import json
import math
import os
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path

from stability_nav.errors import ConfigError
from stability_nav.planners import DEFAULT_THRESHOLD

#: Top-level entries the demo writes into its folder (anything else there is not the demo's).
DEMO_ENTRIES: tuple[str, ...] = (
    "report.md",
    "demo.json",
    "bags",
    "dataset.npz",
    "ground_truth.png",
    "model.pt",
    "evaluation",
    "map",
    "plan",
    "drive",
    "near2far",
    "rl",
)

#: The shipped PPO policy (package data of ``stability_nav.envs``) and its training settings.
SHIPPED_POLICY = "policies/ppo_rough_terrain_nav.zip"
SHIPPED_POLICY_CONFIG = "policies/ppo_rough_terrain_nav.json"
#: Further planning time (s) if BIT*'s budget ends without an exact path (a loaded machine); it stops at the first.
PLAN_EXTRA_TIME_S = 30.0

Log = Callable[[str], None]


@dataclass(frozen=True)
class DemoConfig:
    """What the demo runs.

    Attributes:
        seed: Seed of the trial grid, the dataset balancing, training, the map, the drives and the rollout.
        jobs: Worker processes for the trials and the labelling.
        epochs: Fine-tuning epochs.
        speeds_mps: Commanded speeds of the trial grid (m/s); every terrain at every speed, one run each.
        camera_px: Camera image size of the trials (px); 640 x 480 (the default camera) or 424 x 240.
        marker_distance_m: Distance of the marker board from the trial start (m); trials stop 2.5 m before it.
        test_terrain: The terrain held out of training and evaluated on.
        map_size_m: Side of the demo terrain map (m).
        map_resolution_m: Class cell size of the map (m).
        threshold: Instability threshold of the plan (cells above it at a speed are not driven at that speed).
        plan_time_s: BIT* planning budget (s).
        rl_seconds: Episode time limit of the RL rollout (s).
        near2far_maps: Training maps of the near-to-far model: generated maps of seeds ``seed + 1`` ..
            ``seed + near2far_maps`` (never the demo map's), class mixes cycled, one sensed drive each (drive seeds
            ``seed`` .. ``seed + near2far_maps - 1``).
        near2far_map_size_m: Side of the training maps (m).
        near2far_drive_s: Recorded time of each training drive (s).
        near2far_epochs: Training epochs of the near-to-far model (seed ``seed``).
        quick: The quick variant (reported).
    """

    seed: int = 0
    jobs: int = 1
    epochs: int = 3
    speeds_mps: tuple[float, ...] = (0.5, 1.0, 1.5)
    camera_px: tuple[int, int] = (640, 480)
    marker_distance_m: float = 12.0
    test_terrain: str = "grass"
    map_size_m: float = 15.0
    map_resolution_m: float = 0.1
    threshold: float = DEFAULT_THRESHOLD
    plan_time_s: float = 2.0
    rl_seconds: float = 30.0
    near2far_maps: int = 3
    near2far_map_size_m: float = 15.0
    near2far_drive_s: float = 60.0
    near2far_epochs: int = 40
    quick: bool = False

    def near2far_map_seeds(self) -> tuple[int, ...]:
        """Seeds of the near-to-far training maps: the ``near2far_maps`` seeds after the demo map's."""
        from stability_nav.limits import SEED_MAX

        return tuple((self.seed + 1 + i) % (SEED_MAX + 1) for i in range(self.near2far_maps))

    @classmethod
    def quick_config(cls, seed: int = 0, jobs: int = 1, epochs: int = 1) -> DemoConfig:
        """The ``--quick`` variant: one speed (1 m/s), 424 x 240 frames, 5.5 m trials (marker 8 m ahead), ``epochs``
        epochs, a 10 m map, 1 s of planning, a 20 s rollout; the near-to-far model from two 45 s drives (on 15 m
        maps), 30 epochs."""
        return cls(
            seed=seed,
            jobs=jobs,
            epochs=epochs,
            speeds_mps=(1.0,),
            camera_px=(424, 240),
            marker_distance_m=8.0,
            map_size_m=10.0,
            plan_time_s=1.0,
            rl_seconds=20.0,
            near2far_maps=2,
            near2far_drive_s=45.0,
            near2far_epochs=30,
            quick=True,
        )


@dataclass
class DemoResult:
    """What a demo run produced: its folder, the report and the scalar results per stage."""

    out: Path
    report: Path
    results: dict = field(default_factory=dict)
    seconds: dict[str, float] = field(default_factory=dict)


# --------------------------------------------------------------------------------------------------------
# Output folder: the demo's own rule on top of the output policy
# --------------------------------------------------------------------------------------------------------


def check_demo_out(out: str | os.PathLike, overwrite: bool) -> Path:
    """Refuse a demo folder before any work.

    Raises:
        ConfigError: ``out`` is a file, or a folder holding entries the demo does not write (it replaces the
            whole folder, so it never takes over a folder of other files, with or without ``overwrite``).
        OutputExistsError: ``out`` holds demo results and ``overwrite`` is False.
    """
    from stability_nav.io.outputs import check_location, check_owned_folder

    out = check_location(out, "dir")
    check_owned_folder(out, DEMO_ENTRIES, "the demo", "demo results", overwrite)
    return out


# --------------------------------------------------------------------------------------------------------
# Progress: one line per stage with its wall time
# --------------------------------------------------------------------------------------------------------


class Stages:
    """Prints ``[k/N] name: what`` when a stage starts and ``[k/N] name done in X s`` when it ends."""

    def __init__(self, total: int, log: Log = print) -> None:
        self.total, self.log, self.k = total, log, 0
        self.seconds: dict[str, float] = {}

    @contextlib.contextmanager
    def stage(self, name: str, what: str) -> Iterator[None]:
        self.k += 1
        tag = f"[{self.k}/{self.total}] {name}"
        self.log(f"\n{tag}: {what}")
        t0 = time.perf_counter()
        yield
        self.seconds[name] = time.perf_counter() - t0
        self.log(f"{tag} done in {self.seconds[name]:.1f} s")


# --------------------------------------------------------------------------------------------------------
# Stages 1-3: trials, dataset, estimator
# --------------------------------------------------------------------------------------------------------


def _shipped_weights() -> str | None:
    from stability_nav.errors import ModelError
    from stability_nav.estimator.runtime import default_weights_path

    try:
        return str(default_weights_path())
    except ModelError:
        return None


def simulate_stage(bags: Path, cfg: DemoConfig, log: Log = print) -> dict:
    """Record the trial grid into ``bags``; returns the number of trials and the recorded drive time (s)."""
    from stability_nav.app.progress import format_summary, run_grid
    from stability_nav.envs.trial import TrialConfig
    from stability_nav.envs.trial_bags import GridSpec, check_rendering
    from stability_nav.envs.world import CameraSpec
    from stability_nav.marker import MarkerSpec
    from stability_nav.terrain import TERRAIN_CLASSES

    check_rendering()
    terrains = list(TERRAIN_CLASSES.values())
    base = TrialConfig(terrain=terrains[0], marker=MarkerSpec(distance_m=cfg.marker_distance_m))
    camera = CameraSpec(width=cfg.camera_px[0], height=cfg.camera_px[1])
    grid = GridSpec(terrains, list(cfg.speeds_mps), runs=1, seed=cfg.seed, camera=camera, base=base)
    results = run_grid(grid, bags, overwrite=True, jobs=cfg.jobs)
    log(format_summary(results))
    drive_s = sum(s.drive_end_s - s.drive_start_s for _, s in results)
    return {"trials": len(results), "drive_s": round(drive_s, 1)}


def dataset_stage(bags: Path, out: Path, cfg: DemoConfig, log: Log = print, shown: Path | None = None):
    """C3-label the bags, build and save the balanced dataset, Table I and the ground-truth figure.

    ``shown`` is the folder the log names as the dataset's (the final ``--out``; default ``out``).

    Returns:
        ``(dataset, table1 rows)``.
    """
    from stability_nav.estimator.labels.build import build_dataset, format_dataset_report
    from stability_nav.estimator.labels.dataset import save_dataset
    from stability_nav.estimator.labels.inputs import expand_inputs
    from stability_nav.estimator.labels.stats import format_table1, plot_ground_truth, table1

    sources = expand_inputs([bags])
    config = {"inputs": [str(s) for s in sources], "balance": True, "seed": cfg.seed}
    data, report = build_dataset(sources, balance=True, seed=cfg.seed, jobs=cfg.jobs, config=config, log=log)
    save_dataset(data, out / "dataset.npz")
    log(format_dataset_report(data, report, (shown or out) / "dataset.npz"))
    rows = table1(data)
    log(format_table1(rows, "text", test_terrains=(cfg.test_terrain,)).rstrip())
    plot_ground_truth(data, out / "ground_truth.png")
    return data, rows


def estimator_stage(data, out: Path, cfg: DemoConfig, log: Log = print):
    """Fine-tune from the shipped weights (or from scratch without them) and evaluate on the held-out terrain.

    Returns:
        ``(evaluation, train result, init)`` with ``init`` ``"shipped weights"`` or ``"scratch"``.
    """
    from stability_nav.estimator import protocol
    from stability_nav.estimator.checkpoint import save_checkpoint
    from stability_nav.estimator.runtime import StabilityEstimator
    from stability_nav.estimator.train import TrainConfig

    init = _shipped_weights()
    pcfg = protocol.ProtocolConfig(
        test_terrain=cfg.test_terrain, seed=cfg.seed, train=TrainConfig(epochs=cfg.epochs, seed=cfg.seed)
    )
    info = {"dataset": "dataset.npz", "init": "default" if init else "none"}
    ckpt, res = protocol.train_checkpoint(data, pcfg, init, training_data=info, log=log)
    save_checkpoint(out / "model.pt", ckpt)
    log(
        f"best validation MSE {res.best_val_loss:.5f} at epoch {res.best_epoch + 1}/{len(res.val_losses)} "
        f"({res.seconds:.0f} s)"
    )
    est = StabilityEstimator.from_checkpoint(out / "model.pt", num_threads=1)
    ev = protocol.evaluate_estimator(est, data, cfg.test_terrain, seed=cfg.seed, log=log)
    log(protocol.write_evaluation(ev, out / "evaluation", "model.pt").rstrip())
    return ev, res, "shipped weights" if init else "scratch"


# --------------------------------------------------------------------------------------------------------
# Stages 4-5: map and plan, closed-loop drives
# --------------------------------------------------------------------------------------------------------


def plan_stage(out: Path, cfg: DemoConfig, log: Log = print):
    """Generate the demo map, build its cost map from the shipped table and plan across it.

    Returns:
        ``(terrain map, cost map, plan result)``.
    """
    from stability_nav.maps import generate_terrain_map
    from stability_nav.planners.costmap import StabilityCostmap
    from stability_nav.planners.plan import PlannerConfig
    from stability_nav.planners.run import plan_to_folder
    from stability_nav.planners.table import provisional_table

    tmap = generate_terrain_map(cfg.seed, size_m=cfg.map_size_m, resolution_m=cfg.map_resolution_m)
    (out / "map").mkdir()
    tmap.save(out / "map" / "terrain_map.npz")
    tmap.save_png(out / "map" / "terrain_map.png")
    fractions = ", ".join(f"{k} {v:.0%}" for k, v in tmap.class_fractions().items())
    log(f"map {cfg.map_size_m:g} m x {cfg.map_size_m:g} m at {cfg.map_resolution_m:g} m, seed {cfg.seed}: {fractions}")
    costmap = StabilityCostmap.from_terrain_map(tmap, provisional_table())
    costmap.save(out / "map" / "costmap.npz")
    pcfg = PlannerConfig(planner="bitstar", time_limit_s=cfg.plan_time_s, extra_time_s=PLAN_EXTRA_TIME_S)
    result = plan_to_folder(out / "map" / "costmap.npz", tmap.start, tmap.goal, cfg.threshold, out / "plan", pcfg)
    log(_plan_line(result))
    return tmap, costmap, result


def _plan_line(r) -> str:
    if not r.solved:
        return f"plan: not solved ({r.status})"
    return (
        f"plan: solved, {r.time_s:.1f} s, {r.length_m:.1f} m, instability integral {r.instability_integral:.3f} s "
        f"(planner {r.planning_time_s:.1f} s)"
    )


def drive_stage(tmap, costmap, planned, out: Path, cfg: DemoConfig, estimator, log: Log = print):
    """Drive the plan and the straight top-speed line in MuJoCo and write ``closed_loop.json``.

    The straight line is driven with the range sensor on: it is also the robot's initial look at the map, the
    elevation the near-to-far stage predicts from (the scans change nothing in the physics).

    Returns:
        ``({"planned": ..., "straight": ...}`` of :meth:`~stability_nav.planners.closed_loop.DriveResult.summary`
        dicts, the :class:`~stability_nav.planners.closed_loop.DriveResult` of each, the realised world they were
        driven in``)``.
    """
    from stability_nav.envs.range_sensor import RangeSensorConfig
    from stability_nav.estimator.path_labels.table import DriveLabeller
    from stability_nav.planners.closed_loop import drive_plan, realise_for_drive, straight_plan

    label_fn = DriveLabeller(estimator)
    (out / "drive").mkdir()
    world = realise_for_drive(tmap)
    plans = {"planned": planned, "straight": straight_plan(costmap, tmap.start, tmap.goal)}
    drives, results = {}, {}
    for name, p in plans.items():
        if not p.solved:
            log(f"{name}: no plan to drive ({p.status})")
            continue
        sensor = RangeSensorConfig() if name == "straight" else None
        d = results[name] = drive_plan(tmap, p, seed=cfg.seed, label_fn=label_fn, world=world, sensor=sensor)
        drives[name] = {**d.summary(), "planned_instability_integral": p.instability_integral}
        log(_drive_line(name, d, p, drives[name]))
    _write_json(out / "drive" / "closed_loop.json", drives)
    return drives, results, world


def _drive_line(name: str, d, p, summary: dict) -> str:
    return (
        f"{name}: {d.status}, {d.time_to_goal_s:.1f} s (planned {p.time_s:.1f} s), predicted instability "
        f"mean {summary['predicted_mean']:.3f}, lifted tyre {summary['lifted_share']:.0%} of the time "
        f"({d.wall_s:.0f} s)"
    )


# --------------------------------------------------------------------------------------------------------
# Stage 6, near to far: a model trained on sensed drives elsewhere, its cost map from the look, planned, driven
# --------------------------------------------------------------------------------------------------------

#: Speed level of the near-to-far figure (m/s): the straight line's, the robot's top speed.
NEAR2FAR_FIGURE_SPEED_MPS = 1.5
#: Paths of the near-to-far figure: (plan key, label, colour).
NEAR2FAR_PLANS: tuple[tuple[str, str, str], ...] = (
    ("oracle", "oracle-planned", "tab:cyan"),
    ("near_to_far", "near-to-far-planned", "tab:green"),
)


def near2far_model(folder: Path, cfg: DemoConfig, log: Log = print):
    """Sensed drives on the training maps, labelled by the shipped estimator (``folder / "collect"``, the
    ``near2far collect`` layout), and the model trained on their pairs (``folder / "model.pt"``, card ``model.md``).

    Returns:
        The trained :class:`~stability_nav.estimator.near2far.model.Near2FarModel`.
    """
    from stability_nav.app.near2far import CLASS_MIXES, MapRecipe, collect_to_folder, train_to_file
    from stability_nav.envs.sensed_drive import SensedDriveConfig
    from stability_nav.estimator.near2far.samples import PairConfig
    from stability_nav.estimator.near2far.train import Near2FarConfig
    from stability_nav.limits import SEED_MAX

    size, res = cfg.near2far_map_size_m, cfg.map_resolution_m
    seeds = cfg.near2far_map_seeds()
    maps = [MapRecipe(s, size, res, *CLASS_MIXES[i % len(CLASS_MIXES)]).build() for i, s in enumerate(seeds)]
    drives = [
        SensedDriveConfig(duration_s=cfg.near2far_drive_s, seed=(cfg.seed + i) % (SEED_MAX + 1))
        for i in range(len(maps))
    ]
    (folder / "collect").mkdir()
    collect_to_folder(folder / "collect", maps, drives, PairConfig(), log=log)
    train = Near2FarConfig(epochs=cfg.near2far_epochs, seed=cfg.seed, num_threads=1)
    model = train_to_file([folder / "collect"], folder / "model.pt", train, log=lambda _: None)
    td = model.training_data
    log(
        f"near-to-far model: {td['samples']} pairs from {td['drives']} drives on map seeds {list(seeds)}, "
        f"{train.epochs} epochs: training MSE {model.training['final_loss']:.5f} (label variance "
        f"{td['label_variance']:.5f}, {model.training['train_s']:.0f} s)"
    )
    return model


def _plan_learned(folder: Path, tmap, cfg: DemoConfig):
    """BIT* on ``folder / "costmap.npz"`` into ``folder / "plan"``; a refused request as an unsolved plan."""
    from stability_nav.errors import PlanningError
    from stability_nav.planners.plan import PlannerConfig, PlanResult
    from stability_nav.planners.run import plan_to_folder

    # the cost map's prior layer leaves no cell unknown: the policy only guards the map's edge
    pcfg = PlannerConfig(
        planner="bitstar", time_limit_s=cfg.plan_time_s, extra_time_s=PLAN_EXTRA_TIME_S, unknown="untraversable"
    )
    try:
        return plan_to_folder(folder / "costmap.npz", tmap.start, tmap.goal, cfg.threshold, folder / "plan", pcfg)
    except PlanningError as err:
        return PlanResult(solved=False, planner="bitstar", status=f"refused: {err}")


def near2far_stage(tmap, oracle, planned, look, world, out: Path, cfg: DemoConfig, estimator, log: Log = print):
    """Train the near-to-far model on other maps, predict the demo map's cost map from the straight drive's look,
    plan on it and drive the plan as the drive stage drives; writes ``out / "near2far"``.

    Args:
        tmap, oracle, planned: The demo map, its cost map from the true classes (the oracle's) and the plan on it.
        look: The straight drive (a :class:`~stability_nav.planners.closed_loop.DriveResult` with the range scans).
        world: The realised map the drive stage drove in.
        estimator: The shipped estimator (labels of the training drives' paths, predictions of the drive).

    Returns:
        The stage's scalar results: ``model``, ``prior`` (the unsensed cells' instability per speed level),
        ``known_share``, ``plan``, ``drive`` (the drive's summary, empty without a plan).
    """
    from stability_nav.app.near2far import MapKnowledge, learned_costmap, load_samples, under_prior
    from stability_nav.estimator.near2far.evaluate import level_means
    from stability_nav.estimator.near2far.samples import PairConfig
    from stability_nav.estimator.path_labels.table import DriveLabeller
    from stability_nav.planners.closed_loop import drive_plan

    folder = out / "near2far"
    folder.mkdir()
    model = near2far_model(folder, cfg, log)
    look.elevation.save(folder / "elevation.npz")
    known = MapKnowledge()
    known.add(look.hits, look.elevation, look.labels, PairConfig())
    # as the closed-loop experiment plans: ground the look never sensed is ground of unknown kind, the training
    # pairs' mean label at each speed level, under the prediction
    prior = level_means(load_samples([folder / "collect"]), model.spec.speed_levels_mps)
    learned, _ = learned_costmap(model, known)
    planning = under_prior(learned, prior)
    planning.save(folder / "costmap.npz")
    known_share = planning.provenance["known_share"]
    result = _plan_learned(folder, tmap, cfg)
    log(f"learned cost map: {known_share:.0%} of the cells sensed on the look; {_plan_line(result)}")
    drive: dict = {}
    if result.solved:
        d = drive_plan(tmap, result, seed=cfg.seed, label_fn=DriveLabeller(estimator), world=world)
        drive = {**d.summary(), "planned_instability_integral": result.instability_integral}
        log(_drive_line("near_to_far", d, result, drive))
    _write_json(folder / "closed_loop.json", {"near_to_far": drive} if drive else {})
    near2far_figure(
        oracle,
        learned,
        {"oracle": planned, "near_to_far": result},
        tmap,
        NEAR2FAR_FIGURE_SPEED_MPS,
        cfg.threshold,
        folder / "costmaps.png",
    )
    tr, td = model.training, model.training_data
    return {
        "model": {
            "samples": td["samples"],
            "drives": td["drives"],
            "map_seeds": list(cfg.near2far_map_seeds()),
            "epochs": tr["epochs"],
            "final_mse": tr["final_loss"],
            "label_variance": td["label_variance"],
            "train_s": round(tr["train_s"], 2),
        },
        "speed_levels_mps": list(learned.speeds_mps),
        "prior": [float(v) for v in prior],
        "known_share": known_share,
        "plan": {k: getattr(result, k) for k in ("solved", "time_s", "length_m", "instability_integral", "status")},
        "drive": drive,
    }


def _level(costmap, speed_mps: float):
    """``(H, W)`` instability of the cost map's level nearest ``speed_mps``, and that level (m/s)."""
    import numpy as np

    k = int(np.argmin(np.abs(costmap.speeds_mps - speed_mps)))
    return costmap.instability[k], float(costmap.speeds_mps[k])


def near2far_figure(oracle, learned, plans: dict, tmap, speed_mps: float, vmax: float, path: Path) -> Path:
    """PNG: the oracle's cost map and the learned one at one speed level side by side, on one colour scale from 0
    to ``vmax`` (unknown grey), with the plans of :data:`NEAR2FAR_PLANS` drawn on both.

    Args:
        oracle, learned: The two :class:`~stability_nav.planners.costmap.StabilityCostmap` (same frame).
        plans: ``{"oracle": PlanResult, "near_to_far": PlanResult}``; an unsolved plan is left out.
        tmap: The map (start and goal).
        speed_mps: The level shown (each map's nearest).
        vmax: Top of the colour scale (e.g. the planner's threshold: brighter cells are not driven at that speed).
    """
    import numpy as np
    from matplotlib import colormaps
    from matplotlib.figure import Figure

    from stability_nav.io.atomic import atomic_path

    fig = Figure(figsize=(11.0, 5.0), layout="constrained")
    axes = fig.subplots(1, 2)
    cmap = colormaps["magma"].with_extremes(bad="0.7")
    im = None
    titles = ("oracle (true classes)", "near to far (initial look)")
    for ax, cm, title in zip(axes, (oracle, learned), titles, strict=True):
        layer, level = _level(cm, speed_mps)
        im = ax.imshow(np.ma.masked_invalid(layer), origin="lower", extent=cm.extent_m, cmap=cmap, vmin=0.0, vmax=vmax)
        for key, label, colour in NEAR2FAR_PLANS:
            p = plans.get(key)
            if p is not None and p.solved:
                ax.plot(p.waypoints[:, 0], p.waypoints[:, 1], "-", color=colour, lw=2, label=label)
        ax.plot(*tmap.start[:2], "o", color="w", ms=7, mec="k", label="start")
        ax.plot(*tmap.goal[:2], "*", color="w", ms=12, mec="k", label="goal")
        ax.set(xlabel="x (m)", ylabel="y (m)", title=f"{title} at {level:g} m/s", aspect="equal")
    axes[0].legend(loc="upper left", fontsize=7, framealpha=0.8)
    fig.colorbar(im, ax=list(axes), label="predicted instability (grey: unknown)", shrink=0.85)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110)
    return path


# --------------------------------------------------------------------------------------------------------
# Stages 7-8: path labels, RL rollout
# --------------------------------------------------------------------------------------------------------


def labels_stage(recording, tmap, out: Path, estimator, log: Log = print) -> dict:
    """Label a simulated drive in memory and write the path-label folder ``out / "drive" / "labels"``."""
    from stability_nav.estimator.path_labels.label_files import write_outputs
    from stability_nav.estimator.path_labels.rasterise import GridConfig, build_grid
    from stability_nav.estimator.path_labels.table import PathLabelConfig, concat_columns, label_drive

    lcfg = PathLabelConfig(velocity_source="odom", pose_source="odom")
    labels = label_drive(recording, estimator, lcfg)
    xmin, xmax, ymin, ymax = tmap.extent_m
    gcfg = GridConfig(resolution_m=0.25, bounds_m=(xmin, ymin, xmax, ymax))
    grid = build_grid([labels], gcfg)
    summary = labels.summary()
    meta = {"model": "default", "config": asdict(lcfg), "grid": asdict(gcfg), "recordings": [summary]}
    write_outputs(out / "drive" / "labels", [labels], concat_columns([labels]), grid, meta)
    log(
        f"{summary['windows']} windows over {summary['duration_s']:.1f} s, predicted instability mean "
        f"{summary['instability_mean']:.3f}, max {summary['instability_max']:.3f}; "
        f"{int((grid.layers['count'] > 0).sum())} grid cells observed"
    )
    return summary


def shipped_policy() -> tuple[Path, dict] | None:
    """The shipped PPO policy and its training settings, or None when the package has none."""
    base = importlib.resources.files("stability_nav.rl")
    zip_ref, cfg_ref = base.joinpath(SHIPPED_POLICY), base.joinpath(SHIPPED_POLICY_CONFIG)
    if not (zip_ref.is_file() and cfg_ref.is_file()):
        return None
    return Path(str(zip_ref)), json.loads(cfg_ref.read_text())


def rl_stage(tmap, planned, out: Path, cfg: DemoConfig, estimator, log: Log = print) -> dict:
    """Roll the shipped policy out (deterministic) on the demo map; writes ``rl/rollout.json`` and the figure."""
    import numpy as np
    from tqdm import tqdm

    from stability_nav.envs.nav_env import RoughTerrainNavEnv
    from stability_nav.rl.evaluation import describe_end, load_run, rollout

    (out / "rl").mkdir()
    found = shipped_policy()
    if found is None:
        note = f"the package ships no policy: stability_nav.rl/{SHIPPED_POLICY} is missing"
        log(f"skipped: {note}")
        _write_json(out / "rl" / "rollout.json", {"skipped": note})
        return {"skipped": note}
    base = Path(str(importlib.resources.files("stability_nav.rl")))  # the folder SHIPPED_POLICY is relative to
    model, pcfg = load_run(base, policy_file=SHIPPED_POLICY, config_file=SHIPPED_POLICY_CONFIG)
    env = RoughTerrainNavEnv(
        terrain_map=tmap,
        cost_weight=float(pcfg["cost_weight"]),
        estimator=estimator,
        max_episode_seconds=cfg.rl_seconds,
        **pcfg.get("env_kwargs", {}),
    )
    xy, ssm = [tmap.start[:2]], []
    try:
        with tqdm(total=int(cfg.rl_seconds * 10), desc="rollout", unit="step") as bar:

            def record(info: dict) -> None:
                xy.append((info["x_position"], info["y_position"]))
                ssm.append(info["ssm_m"])
                bar.update(1)

            ro = rollout(env, model, cfg.seed, on_step=record)
    finally:
        env.close()
    info, costs = ro.info, ro.costs
    success = bool(info["is_success"])
    res = {
        "policy": f"stability_nav.rl/{SHIPPED_POLICY}",
        "policy_cost_weight": float(pcfg["cost_weight"]),
        "policy_timesteps": pcfg.get("timesteps"),
        "success": success,
        "time_s": float(info["time_s"]),
        "end": describe_end(info, ro.terminated),
        "distance_to_goal_m": float(info["distance_to_goal"]),
        "predicted_mean": float(np.mean(costs)) if costs else float("nan"),
        "predicted_max": float(np.max(costs)) if costs else float("nan"),
        "ssm_p5_m": float(np.percentile(ssm, 5)) if ssm else float("nan"),
    }
    _write_json(out / "rl" / "rollout.json", {**res, "path_xy": np.round(np.asarray(xy), 3).tolist()})
    rollout_figure(tmap, np.asarray(xy), planned, out / "rl" / "rollout.png")
    log(
        f"policy (cost weight {res['policy_cost_weight']:g}): {res['end']} after "
        f"{res['time_s']:.1f} s, {res['distance_to_goal_m']:.1f} m from the goal, predicted instability mean "
        f"{res['predicted_mean']:.3f}"
    )
    return res


def rollout_figure(tmap, xy, planned, path: Path) -> Path:
    """PNG of the terrain map with the policy's path and the planned path."""
    from matplotlib.figure import Figure

    from stability_nav.io.atomic import atomic_path

    fig = Figure(figsize=(6.4, 5.6))
    ax = fig.add_subplot()
    ax.imshow(tmap.colours()[tmap.classes], origin="lower", extent=tmap.extent_m, interpolation="nearest")
    if planned is not None and planned.solved:
        ax.plot(planned.waypoints[:, 0], planned.waypoints[:, 1], "w--", lw=1.5, label="planned path")
    ax.plot(xy[:, 0], xy[:, 1], "-", color="tab:purple", lw=2, label="RL policy")
    ax.plot(*tmap.start[:2], "o", color="tab:blue", ms=8, mec="w", label="start")
    ax.plot(*tmap.goal[:2], "*", color="tab:red", ms=12, mec="w", label="goal")
    ax.legend(loc="upper left", fontsize=7, framealpha=0.8)
    ax.set(xlabel="x (m)", ylabel="y (m)", title="Shipped PPO policy on the demo map")
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, bbox_inches="tight")
    return path


def _write_json(path: Path, payload) -> None:
    from stability_nav.io.atomic import atomic_path
    from stability_nav.io.jsonio import json_default

    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(payload, indent=2, default=json_default, allow_nan=True) + "\n")


# --------------------------------------------------------------------------------------------------------
# Report
# --------------------------------------------------------------------------------------------------------


def _num(v, fmt: str = "{:.3f}") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    return fmt.format(v)


def _table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows])


#: Closed-loop rows of the report: (DriveResult.summary key, label, format).
DRIVE_ROWS: tuple[tuple[str, str, str], ...] = (
    ("reached", "reached the goal", ""),
    ("time_to_goal_s", "time to goal (s)", "{:.1f}"),
    ("planned_time_s", "planned time (s)", "{:.1f}"),
    ("path_length_m", "driven length (m)", "{:.1f}"),
    ("planned_instability_integral", "planned instability integral (s)", "{:.3f}"),
    ("predicted_mean", "predicted instability, mean", "{:.3f}"),
    ("predicted_max", "predicted instability, max", "{:.3f}"),
    ("predicted_mean_turning", "predicted instability, mean while turning", "{:.3f}"),
    ("ssm_p5_m", "static stability margin, 5th percentile (m)", "{:.3f}"),
    ("ltr_abs_p95", "load transfer ratio (abs.), 95th percentile", "{:.2f}"),
    ("lifted_share", "share of samples with a lifted tyre", "{:.1%}"),
    ("xte_max_m", "cross-track error, max (m)", "{:.2f}"),
)


def _report_estimator(r: dict) -> list[str]:
    from stability_nav.estimator.regression_metrics import format_markdown

    ev, res = r["evaluation"], r["train"]
    rows = [
        {"model": k, **{m: v[m] for m in ("n", "mse", "mae", "r2", "spearman", "bias")}}
        for k, v in ev.metrics["metrics"].items()
    ]
    return [
        f"Fine-tuned from the {r['init']} for {len(res.val_losses)} epoch(s) on "
        f"{', '.join(sorted(set(ev.parts.train.terrain)))}; best validation MSE {res.best_val_loss:.5f} at epoch "
        f"{res.best_epoch + 1}. Scored on the {len(ev.parts.test)} windows of the unseen {ev.terrain} (`model`) "
        "beside the baselines fitted on the same training terrains:",
        "",
        format_markdown(rows),
        "",
        "![Predictions on the unseen terrain](evaluation/predictions.png)",
        "![Prediction errors](evaluation/prediction_errors.png)",
    ]


def _report_plan(r, cfg: DemoConfig) -> list[str]:
    rows = [
        ["solved", _num(r.solved)],
        ["expected time (s)", _num(r.time_s, "{:.1f}")],
        ["length (m)", _num(r.length_m, "{:.1f}")],
        ["predicted instability integral (s)", _num(r.instability_integral)],
        ["planning time (s)", _num(r.planning_time_s, "{:.2f}")],
    ]
    return [
        f"BIT* over the stability cost map (shipped instability table, threshold {cfg.threshold:g}, "
        f"budget {cfg.plan_time_s:g} s); the path's speed limit per cell follows the cost map.",
        "",
        _table(["plan", ""], rows),
        "",
        "![Cost map with the planned path](plan/plan.png)",
    ]


def _report_drive(drives: dict) -> list[str]:
    if not drives:
        return ["No drive: the plan was not solved."]
    names = list(drives)
    rows = [[label] + [_num(drives[n].get(k), fmt or "{}") for n in names] for k, label, fmt in DRIVE_ROWS]
    return [
        "Both paths driven in MuJoCo on the realised map (pure pursuit, same seed); predictions by the shipped "
        "estimator over the drive's 1 s windows, physics metrics at 10 Hz:",
        "",
        _table([""] + [f"{n} path" for n in names], rows),
    ]


#: Columns of the near-to-far table: (label, where the summary is in the stage results).
NEAR2FAR_COLUMNS: tuple[tuple[str, str], ...] = (
    ("straight line", "straight"),
    ("oracle-planned", "planned"),
    ("near-to-far-planned", "near_to_far"),
)


def _levels(values) -> str:
    """``0.012 / 0.058 / 0.112``: one value per speed level."""
    return " / ".join(f"{v:.3f}" for v in values)


def _report_near2far(n: dict, drives: dict, cfg: DemoConfig) -> list[str]:
    m = n["model"]
    summaries = {**drives, "near_to_far": n["drive"]}
    cols = [(label, summaries.get(key) or {}) for label, key in NEAR2FAR_COLUMNS]
    rows = [[label] + [_num(s.get(k), fmt or "{}") for _, s in cols] for k, label, fmt in DRIVE_ROWS]
    plan = n["plan"]
    planned = (
        f"BIT* on it (threshold {cfg.threshold:g}, budget {cfg.plan_time_s:g} s, unsensed cells at the training "
        f"pairs' mean label per speed level, {_levels(n['prior'])}) found a plan "
        f"of {plan['time_s']:.1f} s over {plan['length_m']:.1f} m, driven in MuJoCo as above"
        if plan["solved"]
        else f"BIT* found no plan on it ({plan['status']}), so there is no near-to-far drive"
    )
    return [
        f"A near-to-far model (elevation patch and speed to instability) trained on {m['samples']} labelled cells "
        f"of {m['drives']} sensed drives of {cfg.near2far_drive_s:g} s on generated training maps (seeds "
        f"{', '.join(str(v) for v in m['map_seeds'])}; never the demo map), {m['epochs']} epochs: training MSE "
        f"{m['final_mse']:.5f} against the label variance {m['label_variance']:.5f} (`near2far/model.pt`, card "
        "`near2far/model.md`, drives in `near2far/collect/`). The straight drive above scanned the demo map with "
        f"the range sensor (the initial look, `near2far/elevation.npz`); the model's prediction over it, on "
        f"{n['known_share']:.0%} of the cells, is the learned cost map (`near2far/costmap.npz`). {planned}. "
        "The oracle's cost map is the plan's above (the shipped table at each cell's true class); planned "
        "integrals are on each plan's own cost map:",
        "",
        _table([""] + [label for label, _ in cols], rows),
        "",
        f"![The oracle's cost map and the learned one at {NEAR2FAR_FIGURE_SPEED_MPS:g} m/s with both plans]"
        "(near2far/costmaps.png)",
    ]


def _report_labels(s: dict) -> list[str]:
    return [
        f"The planned path driven once more and labelled in memory by the path labeller: {s['windows']} windows "
        f"over {s['duration_s']:.1f} s, predicted instability mean {s['instability_mean']:.3f}, max "
        f"{s['instability_max']:.3f} (pose and velocity from the simulated odometry). Folder `drive/labels/`.",
        "",
        "![Labelled drive](drive/labels/path.png)",
    ]


def _report_rl(r: dict) -> list[str]:
    if "skipped" in r:
        return [f"Not run ({r['skipped']})."]
    rows = [
        ["reached the goal", _num(r["success"])],
        ["episode end", r["end"]],
        ["time (s)", _num(r["time_s"], "{:.1f}")],
        ["distance left to the goal (m)", _num(r["distance_to_goal_m"], "{:.1f}")],
        ["predicted instability, mean", _num(r["predicted_mean"])],
        ["predicted instability, max", _num(r["predicted_max"])],
        ["static stability margin, 5th percentile (m)", _num(r["ssm_p5_m"])],
    ]
    return [
        f"The shipped PPO policy (cost weight {r['policy_cost_weight']:g}, {r['policy_timesteps']} training steps) "
        "rolled out deterministically in `RoughTerrainNav-v0` on the demo map:",
        "",
        _table(["rollout", ""], rows),
        "",
        "![RL rollout](rl/rollout.png)",
    ]


def write_report(path: Path, cfg: DemoConfig, r: dict, seconds: dict[str, float]) -> Path:
    """Write ``report.md`` from the stage results ``r``; figures are linked relative to the report."""
    from stability_nav.estimator.labels.stats import format_table1
    from stability_nav.io.atomic import atomic_path

    mode = "quick" if cfg.quick else "full"
    total = sum(seconds.values())
    parts = [
        "# stability-nav demo",
        "",
        f"Mode **{mode}**, seed {cfg.seed}, {cfg.jobs} job(s), {os.cpu_count()} CPU(s); "
        f"{r['simulate']['trials']} trials at {', '.join(f'{v:g}' for v in cfg.speeds_mps)} m/s; "
        f"{total:.0f} s in all.",
        "",
        _table(["stage", "wall time (s)"], [[k, f"{v:.1f}"] for k, v in seconds.items()]),
        "",
        "## Ground truth: Table I",
        "",
        format_table1(r["table1"], "markdown", test_terrains=(cfg.test_terrain,)).rstrip(),
        "",
        "![Ground truth per terrain](ground_truth.png)",
        "",
        f"## Estimator on unseen {cfg.test_terrain}",
        "",
        *_report_estimator(r["estimator"]),
        "",
        "## Terrain map",
        "",
        "![Terrain map](map/terrain_map.png)",
        "",
        "## Cost map and plan",
        "",
        *_report_plan(r["plan"], cfg),
        "",
        "## Closed loop: planned path against the straight line",
        "",
        *_report_drive(r["drive"]),
        "",
        "## Near to far: the learned cost map against the oracle's",
        "",
        *_report_near2far(r["near2far"], r["drive"], cfg),
        "",
        "## Labelled drive",
        "",
        *_report_labels(r["labels"]),
        "",
        "## RL policy on the same map",
        "",
        *_report_rl(r["rl"]),
        "",
    ]
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(parts))
    return path


# --------------------------------------------------------------------------------------------------------
# The demo
# --------------------------------------------------------------------------------------------------------

STAGE_COUNT = 9


def _run_stages(stage: Path, out: Path, cfg: DemoConfig, st: Stages, log: Log) -> dict:
    from stability_nav.estimator.runtime import load_default

    r: dict = {}
    speeds = ", ".join(f"{v:g}" for v in cfg.speeds_mps)
    w, h = cfg.camera_px
    what = f"4 terrains x {speeds} m/s, 1 run each, {w}x{h} camera, marker {cfg.marker_distance_m:g} m ahead"
    with st.stage("simulate", f"{what}, seed {cfg.seed}"):
        r["simulate"] = simulate_stage(stage / "bags", cfg, log)
    with st.stage("dataset", "C3 labels, 8 x 200 windows, speed-balanced; Table I"):
        data, r["table1"] = dataset_stage(stage / "bags", stage, cfg, log, shown=out)
    with st.stage("estimator", f"fine-tune {cfg.epochs} epoch(s), evaluate on unseen {cfg.test_terrain}"):
        ev, res, init = estimator_stage(data, stage, cfg, log)
        r["estimator"] = {"evaluation": ev, "train": res, "init": init}
    shipped = load_default(num_threads=1)
    with st.stage("plan", f"{cfg.map_size_m:g} m terrain map, stability cost map, velocity-limited BIT* plan"):
        tmap, costmap, r["plan"] = plan_stage(stage, cfg, log)
    with st.stage("drive", "planned path and straight line (range sensor on) driven in MuJoCo"):
        r["drive"], drives, world = (
            drive_stage(tmap, costmap, r["plan"], stage, cfg, shipped, log) if r["plan"].solved else ({}, {}, None)
        )
    if "planned" not in drives:
        raise ConfigError("The demo map's plan was not solved, so there is no drive to go on with; rerun with --seed.")
    what = f"{cfg.near2far_maps} sensed training drives, model, learned cost map from the look, plan and drive"
    with st.stage("near2far", what):
        r["near2far"] = near2far_stage(tmap, costmap, r["plan"], drives["straight"], world, stage, cfg, shipped, log)
    with st.stage("labels", "the planned drive labelled in memory (path labels, grid, figure)"):
        r["labels"] = labels_stage(drives["planned"].recording, tmap, stage, shipped, log)
    with st.stage("rl", "shipped PPO policy rolled out on the same map"):
        r["rl"] = rl_stage(tmap, r["plan"], stage, cfg, shipped, log)
    return r


def run_demo(
    out: str | os.PathLike = Path("runs/demo"),
    *,
    seed: int = 0,
    jobs: int = 1,
    epochs: int | None = None,
    quick: bool = False,
    overwrite: bool = False,
    log: Log = print,
) -> DemoResult:
    """Run every demo stage into ``out`` and write ``out/report.md`` (see the module docstring).

    Args:
        out: The demo folder; refused when it holds results and ``overwrite`` is False.
        seed, jobs: Seed of everything; worker processes.
        epochs: Fine-tuning epochs (default 3, or 1 with ``quick``).
        quick: The quick variant (:meth:`DemoConfig.quick_config`).
        overwrite: Replace the results of an earlier demo in ``out``.
        log: Where progress lines go.

    Raises:
        ConfigError: ``out`` is a file, holds files the demo did not write, or cannot be written; ``seed`` /
            ``jobs`` / ``epochs`` out of their documented ranges (:data:`stability_nav.limits.RANGES`).
        OutputExistsError: ``out`` holds demo results and ``overwrite`` is False.
        OutputBusyError: Another run holds ``out``.
    """
    from stability_nav.io.outputs import final_path, staged_output
    from stability_nav.limits import check_setting

    seed, jobs = check_setting("seed", seed, "seed"), check_setting("jobs", jobs, "jobs")
    epochs = check_setting("epochs", epochs if epochs is not None else (1 if quick else 3), "epochs")
    cfg = DemoConfig.quick_config(seed, jobs, epochs) if quick else DemoConfig(seed=seed, jobs=jobs, epochs=epochs)
    t0 = time.perf_counter()
    st = Stages(STAGE_COUNT, log)
    with staged_output(out, kind="dir", overwrite=overwrite, check=check_demo_out, replace_all=True) as stage:
        out = final_path(stage)
        r = _run_stages(stage, out, cfg, st, log)
        with st.stage("report", "report.md"):
            seconds = dict(st.seconds)
            _write_json(stage / "demo.json", _demo_json(cfg, r, seconds))
            write_report(stage / "report.md", cfg, r, seconds)
    log(_closing(out, time.perf_counter() - t0))
    return DemoResult(out=out, report=out / "report.md", results=r, seconds=st.seconds)


def _demo_json(cfg: DemoConfig, r: dict, seconds: dict) -> dict:
    ev = r["estimator"]["evaluation"]
    plan = r["plan"]
    return {
        "config": asdict(cfg),
        "seconds": {k: round(v, 2) for k, v in seconds.items()},
        "simulate": r["simulate"],
        "evaluation": {"terrain": ev.terrain, "metrics": ev.metrics["metrics"]},
        "plan": {k: getattr(plan, k) for k in ("solved", "time_s", "length_m", "instability_integral", "status")},
        "drive": r["drive"],
        "near2far": r["near2far"],
        "labels": r["labels"],
        "rl": r["rl"],
    }


def _closing(out: Path, total_s: float) -> str:
    where = [
        ("report", "report.md"),
        ("trials (ROS 2 bags)", "bags/"),
        ("dataset", "dataset.npz"),
        ("ground truth per terrain", "ground_truth.png"),
        ("fine-tuned model", "model.pt"),
        ("metrics and prediction figures", "evaluation/"),
        ("terrain map, cost map", "map/"),
        ("plan, Nav2 exports, cost map with the path", "plan/"),
        ("closed-loop drives, labelled drive", "drive/"),
        ("near-to-far model, learned cost map, its plan and drive", "near2far/"),
        ("RL rollout", "rl/"),
    ]
    width = max(len(w) for w, _ in where)
    lines = [f"\ndemo finished in {total_s:.0f} s; everything is in {str(out)!r}:"]
    lines += [f"  {w:<{width}}  {out / p}" for w, p in where]
    return "\n".join(lines)


__all__ = [
    "DEMO_ENTRIES",
    "DemoConfig",
    "DemoResult",
    "check_demo_out",
    "run_demo",
]
