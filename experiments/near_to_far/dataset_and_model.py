"""Near to far: drives with the range sensor on training and held-out maps, the model, and its baselines per cell.

Drives (``stability_nav.app.near2far.collect_drive``): MuJoCo drives through seeded waypoints at 0.5 / 1.0 / 1.5
m/s on generated terrain maps (``generate_terrain_map``), the range sensor building the elevation map, every
window labelled by the shipped stability estimator and paired with the elevation sensed ahead of it. Splits:

* ``train``: ``--train-maps`` map seeds (0, 1, ...), the four built-in classes in the class mixes of :data:`MIXES`
  (cycled by seed), ``--drives`` drives each;
* ``held-out maps``: ``--test-maps`` other seeds (1000, 1001, ...), the same classes and mixes;
* ``unseen terrain``: ``--unseen-maps`` seeds (2000, ...) whose rough core is a terrain file never trained on
  (``--unseen-terrain``, default ``experiments/terrains/rock.yaml``).

Turning: the drives are paired without the turning rule, and the study applies it (``--max-yaw-rate``, the
pairing's 0.1 rad/s by default): every predictor is fitted and tested on the pairs that keep to it, and a second
near-to-far model, trained on the training maps' turning pairs too, shows whether the rule can go (both models are
also tested on the held-out turning pairs).

The near-to-far model is trained on ``train`` only; so are the baselines: the constant (mean training label),
the roughness of the patch (std about its plane) through an isotonic map per speed level, and two class-table
oracles that know each cell's true terrain class, which no other predictor sees: the planner's shipped table
(``planners/tables/provisional.json``: the estimator's mean prediction on straight constant-speed trials,
interpolated at the window's speed) and the mean training label per (class, speed level). Oracles have no value
for a class they lack (the unseen terrain). Every split gets MSE, R^2, Spearman and the AUROC of cells above
the planner's threshold (``stability_nav.planners.DEFAULT_THRESHOLD``) per cell (window-centre cell at its speed).
It also times ``predict_grid`` on a 100 m x 100 m map at 0.1 m.

    MUJOCO_GL=egl python experiments/near_to_far/dataset_and_model.py            # slow: the full size
    MUJOCO_GL=egl python experiments/near_to_far/dataset_and_model.py --train-maps 2 --test-maps 1 \\
        --unseen-maps 1 --drives 1 --size 12 --duration 15 --epochs 5 --out /tmp/n2f_tiny  # under a minute

Writes ``results.md`` and ``results.json`` into ``--out`` (default: beside this file); earlier ones are replaced
only with ``--overwrite`` (checked before any drive).
"""

from __future__ import annotations

import argparse
import json
import platform
import resource
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stability_nav.app.near2far import CLASS_MIXES, MapRecipe, collect_drive
from stability_nav.envs.sensed_drive import SensedDriveConfig
from stability_nav.errors import StabilityNavError
from stability_nav.estimator.near2far.evaluate import ConstantPrior, RoughnessPrior, cell_metrics, true_class_names
from stability_nav.estimator.near2far.samples import Near2FarSamples, PairConfig, concat_samples
from stability_nav.estimator.near2far.train import Near2FarConfig, fit_near2far
from stability_nav.estimator.path_labels.rasterise import speed_level_index
from stability_nav.estimator.regression_metrics import format_markdown
from stability_nav.estimator.runtime import default_weights_path
from stability_nav.io.jsonio import to_jsonable
from stability_nav.io.outputs import staged_output
from stability_nav.parallel import run_tasks
from stability_nav.planners import DEFAULT_THRESHOLD
from stability_nav.provenance import default_world_text, file_sha256, pin_warning, software_versions

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]

#: Class mixes of generated maps: (rough core, rough rim), (smooth background, paving); cycled by map seed.
MIXES = CLASS_MIXES

SPEEDS_MPS = (0.5, 1.0, 1.5)
SPLITS = ("train", "held-out maps", "unseen terrain")
#: The drives are paired without the turning rule (PairConfig's upper bound of ``max_yaw_rate_radps``); the
#: study applies ``--max-yaw-rate`` itself, so one set of drives gives both the pairs of the rule and the turning
#: windows it leaves out.
NO_TURNING_RULE_RADPS = 100.0
#: The held-out splits' turning windows (mean |yaw rate| above ``--max-yaw-rate``), for the two models only.
TURNING_SPLITS = ("held-out maps, turning", "unseen terrain, turning")

#: What the study writes into ``--out`` (refused, before any work, where they exist without ``--overwrite``).
RESULT_FILES = ("results.md", "results.json")


@dataclass(frozen=True)
class DriveTask:
    """One drive: its split, map and drive settings (picklable for the worker pool)."""

    split: str
    recipe: MapRecipe
    drive: SensedDriveConfig
    pair: PairConfig

    def __str__(self) -> str:
        return f"{self.split} map {self.recipe.seed} drive {self.drive.seed}"


def drive_task(task: DriveTask):
    """Drive, label and pair one task (a worker's job): ``(samples, drive summary, sensed elevation grid)``."""
    from stability_nav.estimator.path_labels.table import DriveLabeller

    samples, drive = collect_drive(task.recipe.build(), task.drive, DriveLabeller("default"), task.pair)
    return samples, {**drive.summary(), "split": task.split, "pairs": len(samples)}, drive.elevation


def make_tasks(args) -> list[DriveTask]:
    """Every drive of the study, split by split."""
    pair = PairConfig(max_yaw_rate_radps=NO_TURNING_RULE_RADPS)
    seeds = {
        "train": list(range(args.train_maps)),
        "held-out maps": list(range(1000, 1000 + args.test_maps)),
        "unseen terrain": list(range(2000, 2000 + args.unseen_maps)),
    }
    tasks = []
    for split, map_seeds in seeds.items():
        for s in map_seeds:
            rough, smooth = MIXES[s % len(MIXES)]
            if split == "unseen terrain":
                rough, smooth = (str(args.unseen_terrain), "dirt"), ("grass", "pavement")
            recipe = MapRecipe(s, args.size, 0.1, rough, smooth)
            for j in range(args.drives):
                cfg = SensedDriveConfig(duration_s=args.duration, seed=1000 * s + j, speeds_mps=SPEEDS_MPS)
                tasks.append(DriveTask(split, recipe, cfg, pair))
    return tasks


def class_names(samples: Near2FarSamples, tasks: list[DriveTask]) -> np.ndarray:
    """(N,) true terrain class name under each sample (for the oracles only; no model input holds it)."""
    return true_class_names(samples, lambda i: tasks[i].recipe.build())


def table_oracle(names: np.ndarray, speed: np.ndarray) -> np.ndarray:
    """The planner's shipped per-class table at each sample's class, interpolated at its speed (NaN: no row)."""
    from stability_nav.planners.table import provisional_table

    table = provisional_table()
    out = np.full(len(names), np.nan)
    for c in set(names) & set(table.classes):
        sel = names == c
        out[sel] = np.interp(speed[sel], table.speeds_mps, table.instability[table.classes.index(c)])
    return out


def class_means(train_names, train: Near2FarSamples, names, samples: Near2FarSamples) -> np.ndarray:
    """Mean training label per (class, speed level), looked up for ``samples`` (NaN: a class training lacks)."""
    lt, ls = speed_level_index(train.speed, SPEEDS_MPS), speed_level_index(samples.speed, SPEEDS_MPS)
    out = np.full(len(samples), np.nan)
    for c in set(train_names):
        for k in range(len(SPEEDS_MPS)):
            ref = (train_names == c) & (lt == k)
            if ref.any():
                out[(names == c) & (ls == k)] = float(train.label[ref].mean())
    return out


def evaluate(
    model, splits: dict[str, Near2FarSamples], names: dict[str, np.ndarray], turning_model=None, turning=None
) -> list[dict]:
    """Rows of the results table: every predictor on every split; ``turning_model`` (trained on the turning
    windows too) beside the model, and both on the ``turning`` splits (their names: :data:`TURNING_SPLITS`)."""
    train = splits["train"]
    constant, rough = ConstantPrior().fit(train), RoughnessPrior(SPEEDS_MPS).fit(train)
    rows = []
    for split, s in {**splits, **(turning or {})}.items():
        if len(s) == 0:
            continue
        models = {"near-to-far model": model, "near-to-far model, turning windows too": turning_model}
        preds = {name: m.predict(s.elevation, s.speed) for name, m in models.items() if m is not None}
        if split in splits:
            preds = {
                "constant": constant.predict(s),
                "roughness + isotonic": rough.predict(s),
                **preds,
                "oracle: shipped class table": table_oracle(names[split], s.speed),
                "oracle: class x speed means (train)": class_means(names["train"], train, names[split], s),
            }
        for name, p in preds.items():
            m = cell_metrics(s.label, p, DEFAULT_THRESHOLD)
            rows.append({"split": split, "predictor": name, **m})
    return rows


def time_predict_grid(model, elevation) -> dict:
    """Wall time of ``predict_grid`` at the three levels on a 1000 x 1000 map (a sensed map tiled)."""
    from stability_nav.grid import Grid

    e = elevation.layers["elevation"]
    reps = (int(np.ceil(1000 / e.shape[0])), int(np.ceil(1000 / e.shape[1])))
    big = Grid(0.1, (0.0, 0.0), {"elevation": np.tile(e, reps)[:1000, :1000]})
    t0 = time.perf_counter()
    pred = model.predict_grid(big, SPEEDS_MPS)
    return {
        "cells": 1_000_000,
        "map_m": 100.0,
        "levels": len(SPEEDS_MPS),
        "wall_s": time.perf_counter() - t0,
        "known_share": float(np.isfinite(pred.layers["instability_0"]).mean()),
    }


def collect(tasks: list[DriveTask], jobs: int):
    """``(samples per drive, drive summaries, the elevation map of the first held-out drive)``."""
    results = run_tasks(drive_task, tasks, jobs=jobs, desc="drives", unit="drive", catch=())
    held_out = next((r.value[2] for r in results if r.task.split != "train"), results[0].value[2])
    return [r.value[0] for r in results], [r.value[1] for r in results], held_out


def page(rows: list[dict], info: dict) -> str:
    """The results page."""
    d, t, tt, tw = info["drives"], info["training"], info["training_turning_too"], info["turning_windows"]
    train_n = next(r["n"] for r in rows if r["split"] == "train")
    dropped = {k: v for k, v in d["dropped"].items() if k != "turning"}
    lines = [
        "# Near to far: the model against its baselines, per cell — world: "
        f"{default_world_text()}; estimator (the labels): the shipped default "
        f"(`estimator/weights/default.pt`, sha256 {info['estimator_sha256'][:12]}); command: `{info['command']}`",
        "",
        f"{d['count']} drives of {info['args']['duration']:g} s on {info['args']['size']:g} m maps "
        f"({d['pairs']} pairs of {d['windows']} windows; left out: {dropped}); "
        f"{d['wall_s_mean']:.1f} s per drive ({d['real_time_factor']:.1f}x real time), {info['jobs']} job(s).",
        f"Turning rule: {tw['pairs']} of the pairs turn faster than {tw['max_yaw_rate_radps']:g} rad/s (mean "
        "|yaw rate| over the window). Every predictor is fitted and tested on the others; only the model "
        "*turning windows too* also trains on the training maps' turning pairs, and the *turning* splits test both "
        "models on the held-out turning pairs.",
        f"Threshold of the AUROC: {DEFAULT_THRESHOLD} (the planner's default).",
        "",
        format_markdown(rows, digits=3),
        "",
        f"Training the near-to-far model: {t['epochs']} epochs on the {train_n} training pairs in "
        f"{t['train_s']:.0f} s (final loss {t['final_loss']:.5f}); with the turning windows too, in "
        f"{tt['train_s']:.0f} s (final loss {tt['final_loss']:.5f}); peak memory {info['peak_rss_gb']:.2f} GB per "
        "process.",
        "",
        f"`predict_grid` on a 100 m x 100 m map at 0.1 m (10^6 cells), 3 speed levels: "
        f"{info['predict_grid']['wall_s']:.2f} s.",
        "",
        f"The default study ({info['full_size_estimate']['drives']} drives of {parse([]).duration:g} s on "
        f"{parse([]).size:g} m maps) at this run's rate: about "
        f"{info['full_size_estimate']['wall_s_one_job'] / 60:.0f} min of drives on one job, plus training.",
        "",
    ]
    return "\n".join(lines)


def summarise(drives: list[dict], samples: list[Near2FarSamples], wall_s: float) -> dict:
    windows = sum(s.meta["drives"][0]["windows"] for s in samples)
    dropped = {k: sum(s.meta["dropped"][k] for s in samples) for k in samples[0].meta["dropped"]}
    drive_s = sum(d["drive_s"] for d in drives)
    sim_s = sum(d["wall_s"] + d["label_s"] for d in drives)
    return {
        "count": len(drives),
        "windows": windows,
        "pairs": int(sum(len(s) for s in samples)),
        "dropped": dropped,
        "wall_s_mean": sim_s / len(drives),
        "real_time_factor": drive_s / sim_s,
        "collect_wall_s": wall_s,
        "per_drive": drives,
    }


def parse(argv=None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--train-maps", type=int, default=12, help="training map seeds 0..N-1")
    ap.add_argument("--test-maps", type=int, default=4, help="held-out map seeds 1000..")
    ap.add_argument("--unseen-maps", type=int, default=2, help="maps with the unseen terrain, seeds 2000..")
    ap.add_argument("--unseen-terrain", type=Path, default=REPO / "experiments" / "terrains" / "rock.yaml")
    ap.add_argument("--drives", type=int, default=2, help="drives per map")
    ap.add_argument("--size", type=float, default=30.0, help="map side (m)")
    ap.add_argument("--duration", type=float, default=120.0, help="drive duration (s)")
    ap.add_argument("--epochs", type=int, default=60)
    ap.add_argument("--seed", type=int, default=0, help="training seed")
    ap.add_argument(
        "--max-yaw-rate",
        type=float,
        default=PairConfig().max_yaw_rate_radps,
        help="the turning rule (rad/s): windows turning faster are left out of the pairs, except for the model "
        "trained on the turning windows too and the turning splits",
    )
    ap.add_argument("--jobs", type=int, default=1, help="drives in parallel (worker processes)")
    ap.add_argument("--out", type=Path, default=HERE)
    ap.add_argument("--overwrite", action="store_true", help="replace results.md and results.json in --out")
    return ap.parse_args(argv)


def main(argv=None) -> int:
    args = parse(argv)
    if warning := pin_warning(REPO / "constraints.txt"):
        print(warning, file=sys.stderr)
    results = [args.out / n for n in RESULT_FILES]
    try:
        with staged_output(args.out, kind="dir", overwrite=args.overwrite, results=results) as out:
            text = run(args, out, argv)
    except StabilityNavError as err:
        print(f"ERROR: {err}", file=sys.stderr)
        return 2
    print(text)
    return 0


def run(args: argparse.Namespace, out: Path, argv) -> str:
    """The study; writes ``results.json`` and ``results.md`` into ``out`` and returns the page."""
    tasks = make_tasks(args)
    t0 = time.perf_counter()
    parts, drives, held_out = collect(tasks, args.jobs)
    collect_s = time.perf_counter() - t0
    all_samples = concat_samples(parts)
    split_of = np.array([t.split for t in tasks])[all_samples.columns["drive"]]
    ruled = all_samples.columns["yaw_rate"] <= args.max_yaw_rate  # the pairing's turning rule
    splits = {s: all_samples.subset((split_of == s) & ruled) for s in SPLITS}
    turning = {t: all_samples.subset((split_of == s) & ~ruled) for s, t in zip(SPLITS[1:], TURNING_SPLITS, strict=True)}
    cfg = Near2FarConfig(epochs=args.epochs, seed=args.seed)
    model = fit_near2far(splits["train"], cfg)
    turning_model = fit_near2far(all_samples.subset(split_of == "train"), cfg)
    names = {s: class_names(splits[s], tasks) for s in SPLITS}
    rows = evaluate(model, splits, names, turning_model, turning)
    info = {
        "command": " ".join(["python", "experiments/near_to_far/dataset_and_model.py", *(argv or sys.argv[1:])]),
        "args": {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()},
        "jobs": args.jobs,
        "drives": summarise(drives, parts, collect_s),
        "turning_windows": {"max_yaw_rate_radps": args.max_yaw_rate, "pairs": int((~ruled).sum())},
        "training": {k: model.training[k] for k in ("epochs", "final_loss", "train_s", "loss_history")},
        "training_turning_too": {k: turning_model.training[k] for k in ("epochs", "final_loss", "train_s")},
        "predict_grid": time_predict_grid(model, held_out),
        "full_size_estimate": full_size_estimate(parse([]), drives),
        "estimator_sha256": file_sha256(default_weights_path()),
        "peak_rss_gb": peak_rss_gb(),
        "machine": platform.platform(),
        "software": software_versions(),
        "threshold": DEFAULT_THRESHOLD,
    }
    (out / "results.json").write_text(json.dumps(to_jsonable({"rows": rows, **info}, nan="null"), indent=1) + "\n")
    text = page(rows, info)
    (out / "results.md").write_text(text)
    return text


def peak_rss_gb() -> float:
    """Peak resident memory (GB) of this process or of any one of its workers so far."""
    usage = (resource.getrusage(w).ru_maxrss for w in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN))
    return max(usage) / 1e6  # ru_maxrss is in kB on Linux


def full_size_estimate(defaults: argparse.Namespace, drives: list[dict]) -> dict:
    """Drive time of the default study and its wall time at the measured drives' rate (one job)."""
    n = (defaults.train_maps + defaults.test_maps + defaults.unseen_maps) * defaults.drives
    drive_s = n * defaults.duration
    rate = sum(d["drive_s"] for d in drives) / sum(d["wall_s"] + d["label_s"] for d in drives)
    return {"drives": n, "drive_s": drive_s, "wall_s_one_job": drive_s / rate}


if __name__ == "__main__":
    raise SystemExit(main())
