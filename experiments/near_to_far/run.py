"""Near to far, closed loop: the straight line, the near-to-far map, the oracle's class table and the learning loop,
planned with OMPL and driven in MuJoCo on maps never trained on.

Stages (each reuses what ``--work`` holds from the very same inputs, so a rerun only writes the pages):

1. **training drives** (``stability_nav.app.near2far.collect_drive``): ``--train-maps`` generated maps (seeds 0 ..
   N-1, the class mixes of ``CLASS_MIXES`` cycled by seed), ``--drives`` drives each with the range sensor through
   seeded waypoints at 0.5 / 1.0 / 1.5 m/s, every window labelled by the stability estimator (``--estimator``) and
   paired with the elevation sensed ahead of it;
2. **the near-to-far model** trained on those pairs (``fit_near2far``), and the **oracle's table**: the mean
   label per (true class, speed level) of the same pairs (``planners.table.table_from_labels``: the estimator
   and speed levels of the model, whatever the shipped table was measured with), or a table file (``--table``);
3. **the arms**, on ``--maps`` maps of seeds ``--first-map-seed`` .. (never a training seed; class mixes cycled),
   each planned with BIT* (``planners.plan``) and driven with the pure-pursuit tracker
   (``planners.closed_loop.drive_plan``, label camera on, ArUco board behind the goal):

   * ``straight``: the straight start-goal line at 1.5 m/s. It is also the robot's **initial look**: the range
     sensor scans during this first traverse, its path is labelled;
   * ``near_to_far``: the model's prediction over the elevation sensed on that look
     (``app.near2far.learned_costmap``); unsensed cells take the training pairs' mean label per speed level (a
     constant layer under the prediction, ``--unknown prior``) or the planner's ``--unknown`` policy;
   * ``oracle``: ``StabilityCostmap.from_terrain_map`` with the oracle's table (the true class of every cell);
   * ``loop``: ``--traverses`` K traverses. The first plans on the ``near_to_far`` map (it is that drive);
     after each, the drive's scans, pairs and path labels join what the map has given (``MapKnowledge``), the
     model is fine-tuned on all of the map's pairs and/or their straight path labels are layered over its
     prediction (``--update``), and the next traverse plans on that.

Per arm and traverse: time to goal, success, the estimator's predicted instability over the drive's windows, the
steering-compensated camera C3 (``--c3``) over the windows that saw the board, mean |LTR| and the SSM's 5th
percentile (``DriveResult.summary``).

    MUJOCO_GL=egl python experiments/near_to_far/run.py --jobs 2     # slow: the full size
    MUJOCO_GL=egl python experiments/near_to_far/run.py --train-maps 2 --drives 1 --duration 30 --size 12 \\
        --epochs 5 --maps 1 --traverses 2 --out /tmp/n2f_loop --work /tmp/n2f_loop_work   # tiny

Writes ``results.md``, ``results.json`` and ``closed_loop.png`` into ``--out`` (default: ``closed_loop/`` beside
this file); earlier ones are replaced only with ``--overwrite`` (checked before any drive).
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import math
import os
import platform
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stability_nav.app.near2far import CLASS_MIXES, MapKnowledge, MapRecipe, learned_costmap
from stability_nav.envs.range_sensor import RangeSensorConfig
from stability_nav.envs.sensed_drive import SensedDriveConfig
from stability_nav.errors import ConfigError, CostmapError, StabilityNavError
from stability_nav.estimator.near2far.evaluate import level_means, true_class_names
from stability_nav.estimator.near2far.samples import Near2FarSamples, PairConfig
from stability_nav.estimator.near2far.train import Near2FarConfig
from stability_nav.io.jsonio import to_jsonable
from stability_nav.io.outputs import staged_output
from stability_nav.limits import check_range, check_seed, check_setting
from stability_nav.parallel import run_tasks
from stability_nav.planners.costmap import check_unknown_policy
from stability_nav.provenance import (
    default_world_text,
    file_sha256,
    pin_warning,
    read_record,
    record_path,
    software_versions,
    write_record,
)

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]

#: The arms every run has (the keys of ``results.json``).
ARMS: tuple[str, ...] = ("straight", "near_to_far", "oracle", "loop")
#: With ``--unknown prior`` also ``prior_only``: the plan on the prior layer alone, no model (every cell the same, so
#: the straight line at the fastest speed level whose prior stays under the threshold): what the prior gives without
#: the near-to-far prediction.
PRIOR_ONLY = "prior_only"
#: Every arm a run can have, in the order of the page.
ALL_ARMS: tuple[str, ...] = (ARMS[0], PRIOR_ONLY, *ARMS[1:])
#: Speeds (m/s) of the straight-line front beside the straight arm's 1.5 m/s (a record's ``front``): the planning
#: analogue of the RL experiment's constant-speed front. An arm that lowers the measured C3 only by driving slower
#: lies on it; a cost map that knows where the ground is rough lies below it at its own time to goal.
FRONT_SPEEDS_MPS: tuple[float, ...] = (1.25, 1.0, 0.75)

#: Per-map results of each arm: results.json key -> DriveResult.summary() key.
METRICS: dict[str, str] = {
    "time_to_goal_s": "time_to_goal_s",
    "success_rate": "reached",
    "predicted_instability": "predicted_mean",
    "measured_c3": "c3_mean",
    "mean_abs_ltr": "ltr_abs_mean",
    "ssm_p5_m": "ssm_p5_m",
}

SPEEDS_MPS = (0.5, 1.0, 1.5)
UPDATES = ("both", "finetune", "layer", "none")
RESULT_FILES = ("results.md", "results.json", "closed_loop.png")


# --------------------------------------------------------------------------------------------------------
# Settings and tasks
# --------------------------------------------------------------------------------------------------------


#: ``--unknown prior``: unsensed ground takes the training pairs' mean label per speed level (a layer under the
#: near-to-far prediction) instead of a planner policy.
PRIOR = "prior"


@dataclass(frozen=True)
class LoopSettings:
    """Everything that decides a map's drives besides the map, the model and the table (all in its cache key)."""

    threshold: float = 0.1
    weight: float = 1.0
    unknown: str | float = PRIOR
    budget_s: float = 2.0
    extra_time_s: float = 30.0
    ompl_seed: int = 1
    drive_seed: int = 0
    traverses: int = 5
    update: str = "both"
    finetune_epochs: int = 10
    finetune_lr: float = 1e-3
    replay: int = 512
    camera: bool = True
    c3: str = "compensated"

    def planner_config(self):
        from stability_nav.planners.plan import PlannerConfig

        return PlannerConfig(
            planner="bitstar",
            time_limit_s=self.budget_s,
            extra_time_s=self.extra_time_s,
            weight=self.weight,
            # under the prior layer no cell stays unknown: the policy only guards the map's edge
            unknown="untraversable" if self.unknown == PRIOR else self.unknown,
        )

    def fine_tune(self) -> Near2FarConfig | None:
        if self.update not in ("both", "finetune"):
            return None
        return Near2FarConfig(epochs=self.finetune_epochs, lr=self.finetune_lr, seed=self.drive_seed, num_threads=1)

    @property
    def layer(self) -> bool:
        return self.update in ("both", "layer")


@dataclass(frozen=True)
class TrainTask:
    """One training drive (picklable for the worker pool)."""

    recipe: MapRecipe
    drive: SensedDriveConfig
    pair: PairConfig
    estimator: str
    key: dict
    path: Path

    def __str__(self) -> str:
        return f"training map {self.recipe.seed} drive {self.drive.seed}"


@dataclass(frozen=True)
class MapTask:
    """All arms on one unseen map (picklable for the worker pool)."""

    recipe: MapRecipe
    settings: LoopSettings
    model: Path
    replay: Path
    table: dict
    estimator: str
    key: dict
    path: Path
    prior: tuple[float, ...] | None = None

    def __str__(self) -> str:
        return f"map {self.recipe.seed}"


def map_recipe(seed: int, index: int, size_m: float) -> MapRecipe:
    """The ``index``-th map of a split: its seed, the class mix ``index`` cycles to, the side."""
    rough, smooth = CLASS_MIXES[index % len(CLASS_MIXES)]
    return MapRecipe(seed, size_m, 0.1, rough, smooth)


def record_key(key: dict) -> dict:
    """``key`` as a record's JSON reads back (tuples as lists, NaN as null), so a record compares equal to it."""
    return json.loads(json.dumps(to_jsonable(key, nan="null")))


def estimator_digest(estimator: str) -> str:
    """SHA-256 of the stability estimator's weights (``"default"``: the shipped file)."""
    from stability_nav.estimator.runtime import default_weights_path

    return file_sha256(default_weights_path() if estimator == "default" else estimator)


def train_tasks(args, work: Path, est_digest: str) -> list[TrainTask]:
    """Every training drive, cached in ``work/train``."""
    pair, tasks = PairConfig(), []
    for s in range(args.train_maps):
        recipe = map_recipe(s, s, args.size)
        for j in range(args.drives):
            cfg = SensedDriveConfig(duration_s=args.duration, seed=1000 * s + j, speeds_mps=SPEEDS_MPS)
            key = {
                "recipe": dataclasses.asdict(recipe),
                "drive": dataclasses.asdict(cfg),
                "pair": dataclasses.asdict(pair),
                "estimator_sha256": est_digest,
                "software": software_versions(),
            }
            path = work / "train" / f"map{s}_drive{j}.npz"
            tasks.append(TrainTask(recipe, cfg, pair, args.estimator, record_key(key), path))
    return tasks


def map_tasks(args, work: Path, settings: LoopSettings, model: Path, replay: Path, table, est_digest: str, prior=None):
    """One task per unseen map, cached in ``work/maps``; ``prior``: the unknown ground's instability per speed
    level (``--unknown prior``), or None."""
    tasks = []
    for i in range(args.maps):
        recipe = map_recipe(args.first_map_seed + i, i, args.size)
        key = {
            "recipe": dataclasses.asdict(recipe),
            "settings": dataclasses.asdict(settings),
            "pair": dataclasses.asdict(PairConfig()),
            "sensor": dataclasses.asdict(RangeSensorConfig()),
            "model_sha256": file_sha256(model),
            "replay": json.loads(record_path(replay).read_text())["key"],
            "table": table.to_dict(),
            "estimator_sha256": est_digest,
            "software": software_versions(),
        }
        if prior is not None:
            key["prior"] = list(prior)
        path = work / "maps" / f"map{recipe.seed}.npz"
        tasks.append(
            MapTask(recipe, settings, model, replay, table.to_dict(), args.estimator, record_key(key), path, prior)
        )
    return tasks


# --------------------------------------------------------------------------------------------------------
# Training drives, the model, the oracle's table
# --------------------------------------------------------------------------------------------------------


def cached(task, field: str) -> dict | None:
    """``field`` of the task's record (marked ``reused``) while its result exists under the same key, else None."""
    rec = read_record(record_path(task.path), task.key, [task.path])
    return None if rec is None else rec[field] | {"reused": True}


def run_uncached(fn, tasks: list, field: str, **kw) -> list[dict]:
    """``fn(task)`` of every task (``parallel.run_tasks``, errors stop the run), the cached ones read here."""
    out = [cached(t, field) for t in tasks]
    todo = [i for i, v in enumerate(out) if v is None]
    for i, r in zip(todo, run_tasks(fn, [tasks[i] for i in todo], catch=(), **kw), strict=True):
        out[i] = r.value
    return out


def train_drive(task: TrainTask) -> dict:
    """One training drive's pairs (reused from ``task.path`` when its record's key matches)."""
    from stability_nav.app.near2far import collect_drive
    from stability_nav.estimator.path_labels.table import DriveLabeller

    if (rec := cached(task, "summary")) is not None:
        return rec
    samples, drive = collect_drive(task.recipe.build(), task.drive, DriveLabeller(task.estimator), task.pair)
    task.path.parent.mkdir(parents=True, exist_ok=True)
    samples.save(task.path)
    summary = {**drive.summary(), "pairs": len(samples)}
    write_record(record_path(task.path), task.key, summary=summary)
    return summary


def training_pairs(tasks: list[TrainTask], jobs: int) -> tuple[Near2FarSamples, list[dict]]:
    """Every training drive's pairs in one set, and the drives' summaries."""
    from stability_nav.estimator.near2far.samples import concat_samples

    summaries = run_uncached(train_drive, tasks, "summary", jobs=jobs, desc="training drives", unit="drive")
    parts = []
    for t in tasks:
        s = Near2FarSamples.load(t.path)
        s.meta["speed_levels_mps"] = list(SPEEDS_MPS)
        parts.append(s)
    return concat_samples(parts), summaries


def base_model(samples: Near2FarSamples, tasks: list[TrainTask], args, work: Path) -> Path:
    """The near-to-far model trained on every training pair (reused when the pairs and the recipe are the same)."""
    from stability_nav.estimator.near2far.model import save_near2far
    from stability_nav.estimator.near2far.train import fit_near2far

    path = work / "near2far.pt"
    cfg = Near2FarConfig(epochs=args.epochs, seed=args.seed)
    key = record_key(
        {
            "pairs_sha256": [file_sha256(t.path) for t in tasks],
            "config": dataclasses.asdict(cfg),
            "software": software_versions(),
        }
    )
    if read_record(record_path(path), key, [path]) is None:
        model = fit_near2far(samples, cfg)
        model.training_data["map_seeds"] = sorted({t.recipe.seed for t in tasks})
        save_near2far(path, model)
        write_record(record_path(path), key, train_s=model.training["train_s"], samples=len(samples))
    return path


def replay_pairs(samples: Near2FarSamples, tasks: list[TrainTask], n: int, seed: int, work: Path) -> Path:
    """A seeded subset of ``n`` training pairs the loop's fine-tuning replays beside a map's own (kept in ``work``)."""
    path = work / "replay.npz"
    key = {"pairs_sha256": [file_sha256(t.path) for t in tasks], "n": n, "seed": seed}
    if read_record(record_path(path), key, [path]) is None:
        rng = np.random.default_rng(np.random.SeedSequence([seed, 0x4E]))
        keep = np.sort(rng.choice(len(samples), size=min(n, len(samples)), replace=False))
        samples.subset(keep).save(path)
        write_record(record_path(path), key, pairs=len(keep))
    return path


def class_names(samples: Near2FarSamples, tasks: list[TrainTask]) -> np.ndarray:
    """(N,) true terrain class under each training pair (for the oracle's table only; no model input holds it)."""
    return true_class_names(samples, lambda i: tasks[i].recipe.build())


def oracle_table(args, samples: Near2FarSamples, tasks: list[TrainTask]):
    """The oracle's class table: ``--table``'s file, else the training pairs' mean label per class and level."""
    from stability_nav.planners.table import InstabilityTable, table_from_labels

    if args.table is not None:
        return InstabilityTable.load(args.table)
    names = class_names(samples, tasks)
    try:
        return table_from_labels(
            names,
            samples.speed,
            samples.label,
            SPEEDS_MPS,
            source="near-to-far training pairs",
            estimator=args.estimator,
        )
    except CostmapError as err:
        raise CostmapError(
            f"The oracle's table from the training pairs: {err} Drive longer (--duration) or on more maps "
            "(--train-maps), or give a table file (--table planners/tables/provisional.json)."
        ) from err


# --------------------------------------------------------------------------------------------------------
# One map: the arms
# --------------------------------------------------------------------------------------------------------


def run_map(task: MapTask) -> dict:
    """Every arm on one map (reused from ``task.path`` when its record's key matches); the map's record."""
    if (rec := cached(task, "result")) is not None:
        return rec
    t0 = time.perf_counter()
    result, arrays = drive_map(task)
    result["wall_s"] = time.perf_counter() - t0
    task.path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(task.path, **arrays)
    write_record(record_path(task.path), task.key, result=to_jsonable(result, nan="null"))
    return to_jsonable(result, nan="null")


@dataclass
class _Map:
    """The moving parts of one map's drives."""

    tmap: object
    settings: LoopSettings
    drive: object  # drive_plan with this map's world, seed, camera and labeller bound
    pair: PairConfig
    prior: tuple[float, ...] | None = None  # the unknown ground's instability per speed level, or None


def drive_map(task: MapTask) -> tuple[dict, dict]:
    """The straight look, the oracle and the loop on one map: ``(record, arrays for the figure)``."""
    from stability_nav.estimator.near2far.model import load_near2far
    from stability_nav.planners.closed_loop import straight_plan

    s = task.settings
    seed_ompl(s.ompl_seed)
    m, oracle_cm = map_context(task)
    tmap = m.tmap
    known = MapKnowledge()
    straight = straight_plan(oracle_cm, tmap.start, tmap.goal, config=s.planner_config())
    look = _drive(m, straight, known)
    oracle = _drive(m, plan_or_fail(oracle_cm, m), None)
    replay = Near2FarSamples.load(task.replay) if s.replay else None
    traverses, costmaps = loop(load_near2far(task.model), replay, known, m)
    record = {
        "seed": tmap.seed,
        "classes": list(tmap.class_names),
        "start": list(tmap.start),
        "goal": list(tmap.goal),
        "arms": {"straight": look, "near_to_far": traverses[0], "oracle": oracle, "loop": traverses[-1]},
        "traverses": traverses,
    }
    record.update(extra_drives(record, m, oracle_cm))
    arrays = {
        "classes": tmap.classes,
        "colours": tmap.colours(),
        "near_to_far": costmaps[0].instability[-1],
        "loop_last": costmaps[-1].instability[-1],
        "extent_m": np.asarray(tmap.extent_m),
    }
    return record, arrays


@functools.cache
def seed_ompl(seed: int) -> None:
    """Seed OMPL's process-wide generator once per process (OMPL refuses a new seed once it has drawn)."""
    from ompl import util as ou

    ou.RNG.setSeed(seed)


def loop(model, replay, known: MapKnowledge, m: _Map) -> tuple[list[dict], list]:
    """K traverses: plan on what the map has given so far, drive with the range sensor, take the drive in."""
    s = m.settings
    traverses, costmaps = [], []
    for k in range(s.traverses):
        first = k == 0  # the near-to-far arm: the model as trained, over the look's elevation
        cm, _ = learned_costmap(
            model,
            known,
            fine_tune=None if first else s.fine_tune(),
            replay=replay,
            layer=s.layer and not first,
            pair_cfg=m.pair,
            prior=m.prior,
        )
        rec = _drive(m, plan_or_fail(cm, m), known)
        rec.update(
            traverse=k + 1,
            known_share=cm.provenance["known_share"],
            fine_tuned_on=cm.provenance["fine_tuned_on"],
        )
        traverses.append(rec)
        costmaps.append(cm)
    return traverses, costmaps


def prior_only_speed(prior, threshold: float) -> float:
    """The fastest speed level (m/s) of :data:`SPEEDS_MPS` whose prior instability stays under ``threshold`` (the
    planner's velocity limit on a map of the prior alone); the slowest level if none does."""
    ok = [v for v, r in zip(SPEEDS_MPS, prior, strict=True) if r <= threshold]
    return max(ok) if ok else min(SPEEDS_MPS)


def prior_only_plan(like, m: _Map):
    """The plan of the prior layer alone: every cell holds the prior, so the least-cost path is the straight line,
    driven at :func:`prior_only_speed` (:func:`~stability_nav.planners.closed_loop.straight_plan` on the constant
    map, which BIT* would only approximate)."""
    from stability_nav.app.near2far import constant_costmap
    from stability_nav.planners.closed_loop import straight_plan
    from stability_nav.planners.costmap import StabilityCostmap

    # the prior has one value per speed level of the model, which the oracle's table need not share
    levels = np.asarray(SPEEDS_MPS, np.float64)
    grid = np.zeros((len(levels), *like.instability.shape[1:]), np.float32)
    cm = constant_costmap(StabilityCostmap(levels, grid, like.resolution_m, like.origin_m, like.frame_id), m.prior)
    v = prior_only_speed(m.prior, m.settings.threshold)
    return straight_plan(cm, m.tmap.start, m.tmap.goal, speed_mps=v, config=m.settings.planner_config())


def front_key(speed_mps: float) -> str:
    """A front drive's key in a record's ``front``: the speed in m/s (``"1.25"``)."""
    return f"{speed_mps:g}"


def missing_drives(rec: dict, prior) -> bool:
    """Whether a map record lacks the :data:`PRIOR_ONLY` arm (with a prior) or a drive of the front."""
    front = rec.get("front", {})
    return (prior is not None and PRIOR_ONLY not in rec["arms"]) or any(
        front_key(v) not in front for v in FRONT_SPEEDS_MPS
    )


def extra_drives(rec: dict, m: _Map, like) -> dict:
    """The drives ``rec`` lacks: ``{"arms": arms with PRIOR_ONLY, "front": {speed: drive}}`` (``like``: a cost
    map of the map's grid and speed levels, which the straight plans read their predicted cost from)."""
    from stability_nav.planners.closed_loop import straight_plan

    arms, front = dict(rec["arms"]), dict(rec.get("front", {}))
    if m.prior is not None and PRIOR_ONLY not in arms:
        arms[PRIOR_ONLY] = to_jsonable(_drive(m, prior_only_plan(like, m), None), nan="null")
    cfg = m.settings.planner_config()
    for v in FRONT_SPEEDS_MPS:
        if front_key(v) not in front:
            plan_v = straight_plan(like, m.tmap.start, m.tmap.goal, speed_mps=v, config=cfg)
            front[front_key(v)] = to_jsonable(_drive(m, plan_v, None), nan="null")
    return {"arms": arms, "front": front}


def map_context(task: MapTask) -> tuple[_Map, object]:
    """The map of ``task`` realised for its drives (camera and labeller bound) and its oracle cost map."""
    from stability_nav.estimator.path_labels.table import DriveLabeller
    from stability_nav.planners.closed_loop import drive_plan, realise_for_drive
    from stability_nav.planners.costmap import StabilityCostmap
    from stability_nav.planners.table import InstabilityTable

    s = task.settings
    tmap = task.recipe.build()
    world = realise_for_drive(tmap, camera=s.camera)
    labeller = DriveLabeller(task.estimator, camera=s.camera, c3=s.c3)
    bound = functools.partial(drive_plan, tmap, seed=s.drive_seed, camera=s.camera, label_fn=labeller, world=world)
    oracle_cm = StabilityCostmap.from_terrain_map(tmap, InstabilityTable.from_dict(task.table))
    return _Map(tmap, s, bound, PairConfig(), task.prior), oracle_cm


def add_drives(task: MapTask) -> dict:
    """The drives a map's record was made without (:func:`extra_drives`); the record, rewritten with them."""
    rec = dict(cached(task, "result"))
    rec.pop("reused", None)
    m, like = map_context(task)
    t0 = time.perf_counter()
    rec.update(extra_drives(rec, m, like))
    rec["wall_s"] = rec.get("wall_s", 0.0) + time.perf_counter() - t0
    write_record(record_path(task.path), task.key, result=rec)
    return rec


def arms_of(records: list[dict]) -> tuple[str, ...]:
    """The arms every record has, in :data:`ALL_ARMS` order."""
    return tuple(a for a in ALL_ARMS if all(a in r["arms"] for r in records))


def plan_or_fail(costmap, m: _Map):
    """BIT* on the cost map; a refused request (e.g. the start on an untraversable cell) as an unsolved plan."""
    from stability_nav.errors import PlanningError
    from stability_nav.planners.plan import PlanResult, plan

    try:
        return plan(costmap, m.tmap.start, m.tmap.goal, m.settings.threshold, m.settings.planner_config())
    except PlanningError as err:
        return PlanResult(solved=False, planner="bitstar", status=f"refused: {err}")


def _drive(m: _Map, planned, known: MapKnowledge | None) -> dict:
    """Drive a plan (with the range sensor when ``known`` takes the drive in); the drive's record."""
    if not planned.solved:
        return drive_record(planned, None)
    d = m.drive(planned, sensor=RangeSensorConfig() if known is not None else None)
    if known is not None:
        known.add(
            d.hits, d.elevation, d.labels, m.pair, drive_meta={"map_seed": m.tmap.seed, "planner": planned.planner}
        )
    return drive_record(planned, d)


def drive_record(planned, drive) -> dict:
    """A drive as JSON: its plan, the six measures, its summary and its track (10 Hz); an unsolved plan fails."""
    plan_rec = {
        "planner": planned.planner,
        "status": planned.status,
        "solved": planned.solved,
        "time_s": planned.time_s if planned.solved else None,
        "length_m": planned.length_m,
        "waypoints": np.round(planned.waypoints, 3).tolist(),
    }
    if drive is None:
        return {"plan": plan_rec, "metrics": {k: (0.0 if k == "success_rate" else None) for k in METRICS}}
    s = drive.summary()
    metrics = {k: float(s[v]) for k, v in METRICS.items()}
    return {
        "plan": plan_rec,
        "metrics": to_jsonable(metrics, nan="null"),
        "summary": to_jsonable(s, nan="null"),
        "track": {k: np.round(drive.samples[k], 3).tolist() for k in ("x", "y", "speed")},
        "wall_s": drive.wall_s,
    }


# --------------------------------------------------------------------------------------------------------
# Results
# --------------------------------------------------------------------------------------------------------


def arm_results(records: list[dict], traverses: int) -> dict:
    """``{arm: {metric: per-map list}}``; the loop (its last traverse) also has ``per_traverse``."""
    out = {arm: {k: [rec["arms"][arm]["metrics"][k] for rec in records] for k in METRICS} for arm in arms_of(records)}
    out["loop"]["per_traverse"] = {
        k: [[rec["traverses"][t]["metrics"][k] for rec in records] for t in range(traverses)] for k in METRICS
    }
    return out


def front_results(records: list[dict]) -> dict | None:
    """The straight-line front: ``{speed m/s: {metric: per-map list}}``, the straight arm at 1.5 m/s and the
    drives of :data:`FRONT_SPEEDS_MPS`; None unless every record has them all."""
    if not all(all(front_key(v) in r.get("front", {}) for v in FRONT_SPEEDS_MPS) for r in records):
        return None
    out = {"1.5": {k: [r["arms"]["straight"]["metrics"][k] for r in records] for k in METRICS}}
    for v in FRONT_SPEEDS_MPS:
        out[front_key(v)] = {k: [r["front"][front_key(v)]["metrics"][k] for r in records] for k in METRICS}
    return out


def below_front(results: dict, front: dict) -> dict:
    """Each arm's mean measured C3 against the straight-line front (means over maps) at its own mean time to goal:
    ``(front C3 - arm C3) / front C3`` (:meth:`~stability_nav.rl.front.SpeedFront.below`; NaN slower than the
    front's slowest point)."""
    from stability_nav.rl.front import speed_front

    sf = speed_front(
        [mean(v["time_to_goal_s"]) for v in front.values()], [mean(v["measured_c3"]) for v in front.values()]
    )
    out = {}
    for arm in (a for a in ALL_ARMS if a in results and a != "straight"):
        t, c3 = mean(results[arm]["time_to_goal_s"]), mean(results[arm]["measured_c3"])
        out[arm] = {"front_c3": float(sf.at(t)), "below": float(sf.below(t, c3))}
    return out


def mean(values) -> float:
    """Mean of the finite values (NaN with none)."""
    v = np.asarray([x for x in values if x is not None], np.float64)
    v = v[np.isfinite(v)]
    return float(v.mean()) if v.size else float("nan")


def goals(results: dict) -> dict:
    """The two goals on means over maps: the share of the oracle's reduction of measured C3 over the straight line
    that an arm reaches, and its time to goal against the oracle's (see the page)."""
    arms = [a for a in ALL_ARMS if a in results]
    c3 = {a: mean(results[a]["measured_c3"]) for a in arms}
    t = {a: mean(results[a]["time_to_goal_s"]) for a in arms}
    oracle_cut = c3["straight"] - c3["oracle"]

    def share(value: float) -> float:
        return (c3["straight"] - value) / oracle_cut if oracle_cut > 0 else float("nan")

    per = results["loop"]["per_traverse"]
    loop_c3 = [mean(v) for v in per["measured_c3"]]
    loop_t = [mean(v) for v in per["time_to_goal_s"]]
    loop_share = [share(v) for v in loop_c3]
    loop_time = [v / t["oracle"] for v in loop_t]
    within = [bool(a >= 0.9 and b <= 1.1) for a, b in zip(loop_share, loop_time, strict=True)]
    extra = {}
    if PRIOR_ONLY in c3:
        extra["prior_only_share_of_oracle_reduction"] = share(c3[PRIOR_ONLY])
    if "straight_front" in results:
        extra["below_straight_front"] = below_front(results, results["straight_front"])
    return {
        **extra,
        "measured_c3_mean": c3,
        "time_to_goal_mean_s": t,
        "oracle_reduction": oracle_cut,
        "near_to_far_share_of_oracle_reduction": share(c3["near_to_far"]),
        "near_to_far_goal_met": bool(share(c3["near_to_far"]) >= 0.8 and t["near_to_far"] <= t["oracle"]),
        "loop_share_of_oracle_reduction": loop_share,
        "loop_time_over_oracle": loop_time,
        "loop_c3_over_oracle": [v / c3["oracle"] if c3["oracle"] > 0 else float("nan") for v in loop_c3],
        "loop_within_10pct": within,
        "loop_goal_met": bool(any(within[:3])),
    }


def full_size_estimate(args, drives: list[dict], records: list[dict], train_s: float) -> dict:
    """The default study's wall time on one job, at this run's rates (drive time scales with the map side)."""
    full = parse([])
    rate = sum(d["drive_s"] for d in drives) / max(sum(d["wall_s"] + d["label_s"] for d in drives), 1e-9)
    train_drive_s = full.train_maps * full.drives * full.duration / rate
    per_map = mean([r["wall_s"] for r in records])
    scale = (2 + full.traverses) / (2 + args.traverses) * full.size / args.size
    pairs_scale = full.train_maps * full.drives * full.duration / (args.train_maps * args.drives * args.duration)
    fit_s = train_s * pairs_scale * full.epochs / args.epochs
    maps_s = full.maps * per_map * scale
    return {
        "training_drives_s": train_drive_s,
        "training_fit_s": fit_s,
        "maps_s": maps_s,
        "total_s": train_drive_s + fit_s + maps_s,
        "rule": "training drives at this run's real-time factor; fit time by pairs and epochs; each map's wall "
        "time by its drives (2 + K) and the map side",
    }


# --------------------------------------------------------------------------------------------------------
# Figure and page
# --------------------------------------------------------------------------------------------------------

ARM_STYLE = {
    "straight": ("0.3", "--"),
    PRIOR_ONLY: ("tab:purple", ":"),
    "near_to_far": ("tab:orange", "-"),
    "oracle": ("tab:blue", "-"),
    "loop": ("tab:green", "-"),
}


def figure(records: list[dict], arrays: list[dict], path: Path) -> None:
    """Per map: classes and the four arms' tracks; the near-to-far cost at 1.5 m/s from the look with its track;
    the loop's last cost map at 1.5 m/s with every traverse's track."""
    from matplotlib import colormaps
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    n = len(records)
    fig = Figure(figsize=(13.0, 4.2 * n), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(n, 3, squeeze=False)
    cmap = colormaps["magma"].with_extremes(bad="0.8")
    im = None
    for row, rec, arr in zip(axes, records, arrays, strict=True):
        extent = tuple(arr["extent_m"])
        row[0].imshow(arr["colours"][arr["classes"]], origin="lower", extent=extent, alpha=0.6)
        for arm in arms_of([rec]):
            _track(row[0], rec["arms"][arm], *ARM_STYLE[arm], label=arm)
        row[0].legend(loc="lower left", fontsize=7)
        row[0].set_title(f"map {rec['seed']}: {', '.join(rec['classes'])}", fontsize=9)
        for ax, key, title in ((row[1], "near_to_far", "near-to-far map from the look"), (row[2], "loop_last", "")):
            im = ax.imshow(np.ma.masked_invalid(arr[key]), origin="lower", extent=extent, cmap=cmap, vmin=0, vmax=0.5)
            ax.set_title(title or f"loop: cost map of traverse {len(rec['traverses'])}", fontsize=9)
        _track(row[1], rec["arms"]["near_to_far"], "tab:cyan", "-")
        for k, tr in enumerate(rec["traverses"]):
            _track(row[2], tr, "tab:green", "-", alpha=0.35 + 0.65 * (k + 1) / len(rec["traverses"]))
        for ax in row:
            (sx, sy, _), (gx, gy, _) = rec["start"], rec["goal"]
            ax.plot([sx], [sy], "o", color="k", ms=4)
            ax.plot([gx], [gy], "*", color="k", ms=9)
            ax.set_aspect("equal")
    fig.colorbar(im, ax=axes[:, 1:].ravel().tolist(), label="instability at 1.5 m/s (grey: unknown)", shrink=0.8)
    fig.savefig(path, format="png", dpi=100)


def _track(ax, rec: dict, colour, style, label=None, alpha=1.0) -> None:
    if "track" in rec:
        ax.plot(rec["track"]["x"], rec["track"]["y"], color=colour, ls=style, lw=1.6, label=label, alpha=alpha)


def _f(v, fmt="{:.3f}") -> str:
    return "–" if v is None or (isinstance(v, float) and not math.isfinite(v)) else fmt.format(v)


HEADERS = ("time to goal s", "success", "predicted", "measured C3", "mean abs LTR", "SSM p5 m")
FORMATS = ("{:.1f}", "{:.0%}", "{:.3f}", "{:.2f}", "{:.3f}", "{:.3f}")


def _row(name: str, values: dict) -> str:
    cells = [_f(mean(values[k]), f) for k, f in zip(METRICS, FORMATS, strict=True)]
    return f"| {name} | " + " | ".join(cells) + " |"


def tables(results: dict, records: list[dict]) -> list[str]:
    """Means over maps per arm, the loop by traverse, and every map's drives."""
    head = "| {} | " + " | ".join(HEADERS) + " |"
    rule = "|---|" + "---:|" * len(HEADERS)
    lines = ["## Mean over maps", "", head.format("arm"), rule]
    lines += [_row(arm, results[arm]) for arm in ALL_ARMS if arm in results]
    per = results["loop"]["per_traverse"]
    lines += ["", "## The loop, traverse by traverse", "", head.format("traverse"), rule]
    lines += [_row(str(k + 1), {m: per[m][k] for m in METRICS}) for k in range(len(per["time_to_goal_s"]))]
    lines += [
        "",
        "## Every map",
        "",
        "| map | arm | " + " | ".join(HEADERS) + " | plan |",
        "|---|---|" + "---:|" * 6 + "---|",
    ]
    for rec in records:
        for arm in arms_of(records):
            a = rec["arms"][arm]
            cells = [_f(a["metrics"][k], f) for k, f in zip(METRICS, FORMATS, strict=True)]
            lines.append(f"| {rec['seed']} | {arm} | " + " | ".join(cells) + f" | {a['plan']['status'][:60]} |")
    return lines


def front_lines(front: dict | None, below: dict | None) -> list[str]:
    """The straight-line front's table and each arm against it."""
    if front is None:
        return []
    lines = [
        "## Against the straight-line front",
        "",
        "The straight start-goal line driven at constant speeds (1.5 m/s is the `straight` arm): what driving slower "
        "alone gives. An arm lies below the front when it has less measured C3 than the front at the arm's own time "
        "to goal (linear between the front's points; means over maps).",
        "",
        "| straight line at | " + " | ".join(HEADERS) + " |",
        "|---|" + "---:|" * len(HEADERS),
    ]
    lines += [_row(f"{k} m/s", v) for k, v in sorted(front.items(), key=lambda kv: -float(kv[0]))]
    lines += ["", "| arm | front's C3 at the arm's time | below the front |", "|---|---:|---:|"]
    lines += [f"| {a} | {_f(b['front_c3'], '{:.2f}')} | {_f(b['below'], '{:.0%}')} |" for a, b in below.items()]
    return lines


def goal_lines(g: dict) -> list[str]:
    t, c3 = g["time_to_goal_mean_s"], g["measured_c3_mean"]
    per = ", ".join(
        f"{k + 1}: {_f(a, '{:.0%}')} at {_f(b, '{:.2f}')}x"
        for k, (a, b) in enumerate(zip(g["loop_share_of_oracle_reduction"], g["loop_time_over_oracle"], strict=True))
    )
    prior_only = []
    if "prior_only_share_of_oracle_reduction" in g:
        prior_only = [
            f"- prior_only (no model, the straight line at the prior's speed): "
            f"{_f(g['prior_only_share_of_oracle_reduction'], '{:.0%}')} of the oracle's reduction at "
            f"{_f(t[PRIOR_ONLY], '{:.1f}')} s. The share of the reduction alone does not tell a cost map that knows "
            "where "
            "the rough ground is from one that only drives slower: the straight-line front below compares them at "
            "the same time to goal."
        ]
    return [
        "## Goals",
        "",
        "Reduction = the straight line's mean measured C3 minus the arm's; the oracle's is "
        f"{_f(g['oracle_reduction'], '{:.2f}')} ({_f(c3['straight'], '{:.2f}')} to {_f(c3['oracle'], '{:.2f}')}).",
        "",
        f"- **near_to_far: at least 80 % of the oracle's reduction at no more than its time to goal**: "
        f"{'met' if g['near_to_far_goal_met'] else 'not met'}; "
        f"{_f(g['near_to_far_share_of_oracle_reduction'], '{:.0%}')} of the reduction, "
        f"{_f(t['near_to_far'], '{:.1f}')} s against the oracle's {_f(t['oracle'], '{:.1f}')} s.",
        "- **loop: within 10 % of the oracle by its third traverse** (read as: at least 90 % of the oracle's reduction "
        f"at no more than 1.1 x its time to goal): {'met' if g['loop_goal_met'] else 'not met'}; share of the "
        f"reduction and time over the oracle's by traverse: {per}. Its measured C3 over the oracle's, by traverse: "
        f"{', '.join(_f(v, '{:.2f}') for v in g['loop_c3_over_oracle'])} (a near-zero oracle C3 makes this ratio "
        "large for small differences).",
        *prior_only,
    ]


def unknown_text(policy, prior=None) -> str:
    """What the planner does with a cell nothing was sensed on, under ``policy`` (``prior``: the prior layer's
    values per speed level, with ``--unknown prior``)."""
    if policy == PRIOR:
        values = " / ".join(f"{v:.3f}" for v in prior)
        levels = " / ".join(f"{v:g}" for v in SPEEDS_MPS)
        return (
            f"the training pairs' mean label at each speed level, {values} at {levels} m/s, laid under the "
            "prediction: unsensed ground is planned as ground of unknown kind, at the speed levels whose value stays "
            "under the threshold"
        )
    texts = {
        "optimistic": "the planner's policy: planned as free ground, r = 0, so a plan may cross ground never sensed",
        "pessimistic": "the planner's policy: r = 1, so never entered below a threshold of 1",
        "untraversable": "the planner's policy: never entered",
    }
    return texts.get(policy, f"the planner's policy: r = {policy} at every speed level")


def page(results: dict, records: list[dict], info: dict) -> str:
    """The results page; its first line names the world, the estimator and the command."""
    a, s = info["args"], info["settings"]
    est = info["estimator"]
    lines = [
        "# Near to far, closed loop: straight line, near-to-far map, oracle and the learning loop — world: "
        f"{default_world_text()}; estimator: `{est['name']}` (sha256 {est['sha256'][:12]}); command: "
        f"`{info['command']}`",
        "",
        f"{info['machine']}: {info['wall_s'] / 60:.1f} min this run ({info['reused']}); the drives, the fitting and "
        f"the maps took {info['compute_s'] / 60:.1f} min when they were computed (summed over jobs).",
        "",
        f"Near-to-far model: {info['model']['samples']} pairs from {a['train_maps']} x {a['drives']} drives of "
        f"{a['duration']:g} s on {a['size']:g} m training maps (seeds 0..{a['train_maps'] - 1}), {a['epochs']} "
        f"epochs. Unseen maps: seeds {info['map_seeds']} ({a['size']:g} m, class mixes cycled). Oracle table: "
        f"{info['table']} (levels {info['table_values']['speeds_mps']} m/s; the near-to-far maps have "
        f"{list(SPEEDS_MPS)}). Plans: BIT*, R^2, {s['budget_s']:g} s (+ up to {s['extra_time_s']:g} s until solved), "
        f"weight {s['weight']:g}, threshold {s['threshold']:g}, unknown cells **{s['unknown']}** "
        f"({unknown_text(s['unknown'], info.get('prior'))}), OMPL seed {s['ompl_seed']}. Drives: pure pursuit, "
        "sensor-noise "
        f"seed {s['drive_seed']}, camera {'on' if s['camera'] else 'off'}. Loop: {s['traverses']} traverses, "
        f"update `{s['update']}` (fine-tune "
        f"{s['finetune_epochs']} epochs at lr {s['finetune_lr']:g} from the trained weights on all of the map's "
        f"pairs and {s['replay']} of the training pairs, and/or the straight windows' path labels layered over the "
        "prediction).",
        "",
        "Initial look: the `straight` drive itself (the robot's first traverse) with the range sensor on; "
        "`near_to_far` plans on the model's prediction over what it sensed, and is the loop's first traverse. "
        + (
            f"`{PRIOR_ONLY}` plans on the prior layer alone (no model): every cell alike, so the straight line at the "
            "fastest speed level whose prior stays under the threshold. "
            if info.get("prior") is not None
            else ""
        )
        + "Measures: *time to goal* (reached within 0.5 m; failures left out of the mean), *success*, *predicted* = "
        "the estimator's mean over the drive's windows, *measured C3* = mean raw window C3 "
        f"({s['c3']}, 424 x 240 label camera, 2 m ArUco board 3 m behind the goal) over the windows that saw the "
        "board at least 80 % of the time (a detour that turns the camera away leaves its windows out), *mean abs LTR* "
        "and *SSM p5* (5th percentile of the static stability margin) from the contact forces at 10 Hz.",
        "",
        *tables(results, records),
        "",
        *goal_lines(info["goals"]),
        "",
        *front_lines(results.get("straight_front"), info["goals"].get("below_straight_front")),
        "",
        f"Full size (the defaults, one job) at this run's rates: about {info['full_size']['total_s'] / 3600:.1f} h "
        f"({info['full_size']['training_drives_s'] / 60:.0f} min training drives, "
        f"{info['full_size']['training_fit_s'] / 60:.0f} min fitting, {info['full_size']['maps_s'] / 60:.0f} min "
        "on the maps); `--jobs` divides the drives.",
        "",
        "![maps, paths and learned cost](closed_loop.png)",
        "",
    ]
    return "\n".join(lines)


# --------------------------------------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------------------------------------


def parse(argv=None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--train-maps", type=int, default=12, help="training map seeds 0..N-1")
    ap.add_argument("--drives", type=int, default=2, help="training drives per map")
    ap.add_argument("--duration", type=float, default=120.0, help="training drive duration (s)")
    ap.add_argument("--epochs", type=int, default=60, help="near-to-far training epochs")
    ap.add_argument("--seed", type=int, default=0, help="near-to-far training seed")
    ap.add_argument("--maps", type=int, default=8, help="unseen maps")
    ap.add_argument("--first-map-seed", type=int, default=5000, help="seed of the first unseen map")
    ap.add_argument("--size", type=float, default=30.0, help="map side (m), training and unseen maps")
    ap.add_argument("--traverses", type=int, default=5, help="loop traverses K")
    ap.add_argument("--update", default="both", help=f"loop update: {', '.join(UPDATES)}")
    ap.add_argument("--finetune-epochs", type=int, default=10)
    ap.add_argument("--finetune-lr", type=float, default=1e-3)
    ap.add_argument("--replay", type=int, default=512, help="training pairs replayed beside a map's (0: none)")
    ap.add_argument("--threshold", type=float, default=0.1, help="instability threshold of the velocity limit")
    ap.add_argument("--weight", type=float, default=1.0, help="weight of the instability integral")
    ap.add_argument(
        "--unknown",
        default=PRIOR,
        help="unknown cells: prior (the training pairs' mean label per speed level) or the planner's policy: "
        "untraversable, optimistic, pessimistic, 0..1",
    )
    ap.add_argument("--budget", type=float, default=2.0, help="BIT* time budget (s)")
    ap.add_argument("--ompl-seed", type=int, default=1)
    ap.add_argument("--drive-seed", type=int, default=0, help="sensor-noise seed of the drives")
    ap.add_argument("--no-camera", dest="camera", action="store_false", help="no camera: no measured C3 (fast)")
    ap.add_argument("--c3", default="compensated", help="measured C3: compensated or paper")
    ap.add_argument("--table", type=Path, default=None, help="oracle table file (default: the training pairs')")
    ap.add_argument("--estimator", default="default", help="'default' or a stability checkpoint (.pt)")
    ap.add_argument("--jobs", type=int, default=1, help="drives in parallel (worker processes)")
    ap.add_argument("--work", type=Path, default=REPO / "runs" / "near_to_far_loop", help="cache folder")
    ap.add_argument("--out", type=Path, default=HERE / "closed_loop")
    ap.add_argument("--overwrite", action="store_true", help="replace the results in --out")
    return ap.parse_args(argv)


def check_args(args) -> LoopSettings:
    """The settings of the arms, every value checked before any work."""
    from stability_nav.estimator.labels.compensation import check_c3_method

    for name in ("train_maps", "drives", "maps", "traverses", "finetune_epochs", "epochs"):
        check_range(f"--{name.replace('_', '-')}", getattr(args, name), 1, 100_000, integer=True)
    check_setting("--jobs", args.jobs, "jobs")
    check_setting("--duration", args.duration, "drive_s")
    check_range("--size", args.size, 10.0, 1000.0, "m")
    seeds = range(args.first_map_seed, args.first_map_seed + args.maps)
    for s in (seeds[0], seeds[-1], args.seed, args.ompl_seed, args.drive_seed):
        check_seed("a seed", s)
    if seeds[0] < args.train_maps:
        raise ConfigError(
            f"--first-map-seed {args.first_map_seed} makes unseen maps of training seeds (0..{args.train_maps - 1}); "
            f"pick --first-map-seed {args.train_maps} or more."
        )
    if args.update not in UPDATES:
        raise ConfigError(f"--update {args.update!r} is not known; use one of {', '.join(UPDATES)}.")
    if args.table is not None and not args.table.is_file():
        raise ConfigError(f"--table {str(args.table)!r} does not exist; give an instability table JSON.")
    if args.estimator != "default" and not Path(args.estimator).is_file():
        raise ConfigError(f"--estimator {args.estimator!r} is neither 'default' nor a checkpoint file.")
    check_range("--threshold", args.threshold, 1e-6, 1.0)
    return LoopSettings(
        threshold=args.threshold,
        weight=check_range("--weight", args.weight, 0.0, 1e6),
        unknown=PRIOR if args.unknown == PRIOR else check_unknown_policy(args.unknown),
        budget_s=check_setting("--budget", args.budget, "plan_time_s"),
        ompl_seed=args.ompl_seed,
        drive_seed=args.drive_seed,
        traverses=args.traverses,
        update=args.update,
        finetune_epochs=args.finetune_epochs,
        finetune_lr=check_setting("--finetune-lr", args.finetune_lr, "lr"),
        replay=check_range("--replay", args.replay, 0, 10**7, integer=True),
        camera=args.camera,
        c3=check_c3_method(args.c3),
    )


def main(argv=None) -> int:
    args = parse(argv)
    if warning := pin_warning(REPO / "constraints.txt"):
        print(warning, file=sys.stderr)
    os.environ.setdefault("MUJOCO_GL", "egl")
    results = [args.out / n for n in RESULT_FILES]
    try:
        settings = check_args(args)
        with staged_output(args.out, kind="dir", overwrite=args.overwrite, results=results) as out:
            text = run(args, settings, out, argv)
    except StabilityNavError as err:
        print(f"ERROR: {err}", file=sys.stderr)
        return 2
    print(text)
    return 0


def run(args, settings: LoopSettings, out: Path, argv) -> str:
    """The study; writes the page, the JSON and the figure into ``out`` and returns the page."""
    t0 = time.perf_counter()
    work = args.work
    est_digest = estimator_digest(args.estimator)
    tasks = train_tasks(args, work, est_digest)
    samples, drives = training_pairs(tasks, args.jobs)
    model = base_model(samples, tasks, args, work)
    table = oracle_table(args, samples, tasks)
    replay = replay_pairs(samples, tasks, settings.replay, args.seed, work)
    prior = tuple(level_means(samples, SPEEDS_MPS).tolist()) if settings.unknown == PRIOR else None
    mtasks = map_tasks(args, work, settings, model, replay, table, est_digest, prior)
    # a fresh process per map: OMPL's generator takes its seed once per process, so a map's plans then draw the
    # same whatever maps ran before it and whatever --jobs
    records = run_uncached(run_map, mtasks, "result", jobs=args.jobs, desc="maps", unit="map", fresh_process=True)
    if missing := [i for i, r in enumerate(records) if missing_drives(r, prior)]:
        # maps recorded before the prior-only arm or the front existed: drive those alone, keep the rest
        added = run_tasks(
            add_drives,
            [mtasks[i] for i in missing],
            jobs=args.jobs,
            catch=(),
            desc="added drives",
            unit="map",
            fresh_process=True,
        )
        for i, rec in zip(missing, added, strict=True):
            records[i] = rec.value | {"reused": True}
    results = arm_results(records, settings.traverses)
    if (front := front_results(records)) is not None:
        results["straight_front"] = front
    train_rec = json.loads(record_path(model).read_text())
    info = {
        "command": " ".join(["python", "experiments/near_to_far/run.py", *(sys.argv[1:] if argv is None else argv)]),
        "args": {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()},
        "settings": dataclasses.asdict(settings),
        "estimator": {"name": args.estimator, "sha256": est_digest},
        "model": {"samples": len(samples), "train_s": train_rec["train_s"], "path": str(model)},
        "table": str(args.table) if args.table else "mean training label per (class, speed level)",
        "table_values": table.to_dict(),
        "map_seeds": [t.recipe.seed for t in mtasks],
        "prior": prior,
        "training_drives": drives,
        "goals": goals(results),
        "full_size": full_size_estimate(args, drives, records, train_rec["train_s"]),
        "machine": f"{platform.node()} ({platform.machine()}, {os.cpu_count()} cores), {args.jobs} job(s)",
        "software": software_versions(),
        "reused": f"{sum(bool(d.get('reused')) for d in drives)} training drives and "
        f"{sum(bool(r.get('reused')) for r in records)} maps reused from {work}",
    }
    info["wall_s"] = time.perf_counter() - t0
    info["compute_s"] = (
        sum(d["wall_s"] + d["label_s"] for d in drives) + train_rec["train_s"] + sum(r["wall_s"] for r in records)
    )
    arrays = []
    for t in mtasks:
        with np.load(t.path) as z:
            arrays.append(dict(z))
    figure(records, arrays, out / "closed_loop.png")
    payload = {
        **results,
        "maps": records,
        "meta": {k: v for k, v in info.items() if k != "goals"},
        "goals": info["goals"],
    }
    (out / "results.json").write_text(json.dumps(to_jsonable(payload, nan="null"), indent=1) + "\n")
    text = page(results, records, info)
    (out / "results.md").write_text(text)
    return text


if __name__ == "__main__":
    raise SystemExit(main())
