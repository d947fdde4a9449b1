"""Does the estimator generalise to terrain it never saw? Leave-one-terrain-out, plus terrain files.

    python experiments/generalisation/run.py [--seeds 0,1,2] [--epochs 40] [--jobs 2] [--folds grass,all]
        [--out DIR] [--overwrite]

Folds: each of the four terrain classes held out in turn (train on the other three, the paper's protocol of
``stability_nav.estimator.protocol``), and a fifth fold trained on all four classes and tested on recordings of
terrain files that no fold trains on (``--unseen``, default ``experiments/terrains/gravel.yaml`` and ``rock.yaml``).
Every fold and seed fits every model on the same split: IMUNet (the paper's architecture, pretrained on velocity
regression over the fold's training terrains only, fine-tuned with the recipe that diagnosis runs found
(``results.md``, "How the recipe was chosen"): left-right mirror and circular time-shift augmentation, lr 3e-4,
``--epochs`` epochs, the mean of the weights from epoch ``--average-from-epoch`` on kept (stochastic weight averaging;
0: the best validation epoch), and clamping run-time windows to the 0.1-99.9 percentile range of the fold's training
windows, per channel (``--input-clip``, :attr:`~stability_nav.estimator.train.TrainConfig.input_clip_percentile`:
held-out dirt with rocks shakes 2-3x harder than anything in its training terrains)) and the baselines (constant, band
power, features + gradient boosting). Seeds vary the balancing, the split, the initialisation, the time shifts and the
batch order; the velocity pretraining is one per fold (seed 0).

The recipe found here trains the package's default estimator (``experiments/default_estimator/run.py``, which
ships it).

    python experiments/generalisation/run.py ensemble [--work runs/generalisation] [--dataset D] [--results R]
        [--out DIR] [--overwrite] [--bootstrap N]

joins each fold's seeds into one deep-ensemble checkpoint
(:func:`~stability_nav.estimator.checkpoint.ensemble_checkpoint`, ``WORK/<fold>_ensemble.pt``: the mean of the
networks' scores, no training) and, per held-out terrain, compares the MSE of each single network (mean ± sd over
seeds) with the ensemble's (scored through :class:`~stability_nav.estimator.runtime.StabilityEstimator`, as users
run it), against the feature baseline's mean MSE from ``results.json`` (same folds, same test windows). It writes
``ensemble.json`` and the page's "Seed ensemble" section (the end of ``results.md``) in ``--out`` (an existing
``ensemble.json`` is replaced only with ``--overwrite``). ``--bootstrap N`` adds a 95 % interval to each ensemble
ratio: the test windows resampled by recording (whole trials, N times; windows of one trial overlap and share its
events), the feature baseline refitted per seed on the study's own split (:func:`fold_split`, same seed, same
windows) so both models are scored on each resample. Inference only: a few minutes on 2 cores.

Inputs: the paper reproduction's dataset (``--dataset``, built by
``experiments/paper_reproduction/run.py --stop-after dataset`` or a full run). The unseen terrains are
recorded here through the same pipeline (bags, ArUco detection on rendered frames, ``build_dataset``) and
normalised with the dataset's C3_max, so their labels share its scale. Intermediate data goes to ``--work``;
``results.json`` and ``results.md`` to ``--out`` (default this folder; an existing ``results.json`` there is
replaced only with ``--overwrite``, checked before any work starts). ``--folds`` runs some folds only (held-out
class names, ``all`` for the terrain-file fold). Each fold x seed keeps its result in ``WORK/<fold>_s<seed>/row.json``
and its network's in ``train.json``, keyed by :func:`fold_key` (options, inputs' digests, library versions); a later
run with the same key reuses them (a study stopped part-way resumes, one grown by a seed trains only the new one, a
grown test set rescores the saved networks); ``--retrain`` trains everything again.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

from stability_nav import __version__
from stability_nav.envs.drives import DriveConfig, run_drive
from stability_nav.envs.trial import PAPER_SPEEDS_MPS
from stability_nav.envs.trial_bags import GridSpec, simulate_grid
from stability_nav.envs.world import CameraSpec
from stability_nav.errors import ConfigError
from stability_nav.estimator import protocol
from stability_nav.estimator.checkpoint import (
    ensemble_checkpoint,
    load_checkpoint,
    save_checkpoint,
)
from stability_nav.estimator.labels.build import build_dataset
from stability_nav.estimator.labels.dataset import Dataset, load_dataset, save_dataset
from stability_nav.estimator.labels.windows import WindowConfig, make_windows
from stability_nav.estimator.regression_metrics import regression_metrics, resample_runs
from stability_nav.estimator.runtime import StabilityEstimator
from stability_nav.estimator.train import TrainConfig, pretrain_velocity
from stability_nav.io.npz import Field, Schema, load_npz
from stability_nav.io.trial_meta import TRIAL_META_FILE, read_trial_meta
from stability_nav.parallel import run_tasks
from stability_nav.provenance import file_sha256, pin_warning, read_record, software_versions, write_record
from stability_nav.robot import LABEL_CAMERA_EXPOSURE_S
from stability_nav.terrain import TERRAIN_CLASSES, TERRAIN_NAMES, TerrainSpec, load_terrain

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
ALL = "none (terrain files)"


def slug(fold: str) -> str:
    """A file-name-safe fold name: the held-out class, or ``all`` for the terrain-file fold."""
    return "all" if fold == ALL else fold


MODELS = ("imunet", "constant", "bandpower", "features")

#: ``--folds`` default (every fold), ``--dataset`` and ``--work`` defaults.
ALL_FOLDS = ",".join([*TERRAIN_NAMES, "all"])
DEFAULT_DATASET = REPO / "runs" / "paper_reproduction" / "dataset.npz"
DEFAULT_WORK = REPO / "runs" / "generalisation"
#: ``--unseen-runs`` default: trials per terrain file x speed in the terrain-file fold's test set (was 3 until the
#: 28-run study: 45 windows of gravel at 1.5 m/s, too few for a stable MSE ratio).
UNSEEN_RUNS = 14
#: ``--input-clip`` default: the 0.1 / 99.9 percentiles of every channel over the training windows (a robust
#: maximum: the single largest sample of 640 000 is one rock hit; ``results.md`` compares 99.5-100).
DEFAULT_INPUT_CLIP = 99.9


def _drive(cfg: DriveConfig) -> tuple[np.ndarray, np.ndarray]:
    """IMU windows (N, 6, 200) and their mean body (vx, vy) (N, 2) from odometry, cut as bags are cut (the paper
    reproduction's pretraining drive; a module-level function, so spawned workers can run it)."""
    w = make_windows(run_drive(cfg).recording(), WindowConfig(stride=50), velocity_source="odom")
    return w.X[:, :6], w.X[:, 6:].mean(axis=2)


def log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


@dataclass(frozen=True)
class PretrainTask:
    """Velocity pretraining on the drives of ``terrains``, saved to ``out``."""

    terrains: tuple[str, ...]
    drives: Path
    out: Path
    epochs: int
    statistics: bool = False


@dataclass(frozen=True)
class FoldTask:
    """One fold x seed: fit every model, return its metrics on the fold's test set (cached in ``out/row.json``)."""

    held_out: str
    seed: int
    dataset: Path
    unseen: Path
    pretrained: Path | None
    epochs: int
    lr: float
    mirror: bool
    time_shift: bool
    out: Path
    average_from_epoch: int | None = None
    reuse: bool = True
    input_clip: float | None = None


def fold_task(
    args: argparse.Namespace, held_out: str, seed: int, unseen: Path, pretrained: Path | None, reuse: bool = True
) -> FoldTask:
    """One fold x seed of the study whose settings are ``args`` (``main``'s, or :func:`config_from_results`'),
    its results in ``args.work / <fold>_s<seed>``."""
    return FoldTask(
        held_out,
        seed,
        args.dataset,
        unseen,
        pretrained,
        args.epochs,
        args.lr,
        not args.no_mirror,
        not args.no_time_shift,
        args.work / f"{slug(held_out)}_s{seed}",
        args.average_from_epoch or None,
        reuse and not getattr(args, "retrain", False),
        args.input_clip,
    )


def fold_key(task: FoldTask, data: Dataset | None = None, unseen: Dataset | None = None) -> dict:
    """What a fold x seed's result depends on: the recipe, the content of its dataset and unseen set
    (:meth:`~stability_nav.estimator.labels.dataset.Dataset.content_digest`: windows and labels, not where or how
    the file was built), the bytes of its pretraining and the numeric libraries' versions.

    A cached ``row.json`` is reused only when its key is this one. ``data`` / ``unseen``: the task's datasets when
    already loaded (else read from ``task.dataset`` / ``task.unseen``)."""
    if task.held_out == ALL and unseen is None:
        unseen = load_dataset(task.unseen)
    return {
        "held_out": task.held_out,
        "seed": task.seed,
        "epochs": task.epochs,
        "lr": task.lr,
        "mirror": task.mirror,
        "time_shift": task.time_shift,
        "average_from_epoch": task.average_from_epoch,
        "input_clip": task.input_clip,
        "dataset_digest": (data if data is not None else load_dataset(task.dataset)).content_digest(),
        "unseen_digest": unseen.content_digest() if task.held_out == ALL else None,
        "pretrained_sha256": file_sha256(task.pretrained) if task.pretrained is not None else None,
        "software": software_versions(("torch", "numpy", "scikit-learn")),
    }


@dataclass(frozen=True)
class DatasetWorld:
    """The simulated world a dataset was recorded in, read from its trials' ``trial.json``.

    Attributes:
        exposure_s: The label camera's exposure (s; 0: sharp frames); the unseen terrain files are recorded with it.
            Without any readable ``trial.json`` it is the package's default (:class:`CameraSpec`).
        terrains: Terrain spec of each class as its trials drove it (a class whose bags are absent keeps the
            package's :data:`~stability_nav.terrain.TERRAIN_CLASSES` entry); the pretraining drives use them.
        source: Where it was read from (for the log).
        read: Whether any trial's ``trial.json`` was read (False: every field is the package's default).
    """

    exposure_s: float
    terrains: dict[str, TerrainSpec]
    source: str
    read: bool = True


def dataset_world(data: Dataset) -> DatasetWorld:
    """The camera exposure and class terrains of ``data``'s simulated trials (the first readable bag of each class).

    A dataset whose bags are gone (or a real robot's, without ``trial.json``) gives the package defaults.

    Raises:
        ConfigError: its trials were recorded with more than one exposure (the study would mix two cameras)."""
    exposures: set[float] = set()
    terrains = dict(TERRAIN_CLASSES)
    seen: set[str] = set()
    for rec in data.metadata.get("build", []):
        src, name = rec.get("source"), rec.get("terrain")
        if not src or not (Path(src) / TRIAL_META_FILE).is_file():
            continue
        meta = read_trial_meta(src)
        exposures.add(float(meta.camera.exposure_s) if meta.camera is not None else 0.0)
        if name in TERRAIN_CLASSES and name not in seen and meta.terrain:
            terrains[name] = TerrainSpec.from_dict(dict(meta.terrain))
            seen.add(name)
    if len(exposures) > 1:
        raise ConfigError(
            f"the dataset's trials were recorded with camera exposures {sorted(exposures)} s; "
            "rebuild it from one grid (`stability-nav simulate --exposure-ms ...`)."
        )
    source = f"{len(seen)} of {len(TERRAIN_CLASSES)} classes' trial.json" if seen else "package defaults (no bags)"
    if not exposures:
        return DatasetWorld(CameraSpec().exposure_s, terrains, source, read=False)
    return DatasetWorld(exposures.pop(), terrains, source)


def world_text(world: DatasetWorld) -> str:
    """The world of a results page's first line: ``default (16.7 ms exposure, potholed pavement)`` when the dataset
    was recorded in the package's default world, else its exposure and pavement."""
    if not world.read:
        return "not recorded with the dataset (package defaults assumed)"
    exposure = f"{world.exposure_s * 1e3:.1f} ms exposure" if world.exposure_s else "sharp frames"
    pits = world.terrains["pavement"].potholes.density_per_m2 > 0
    default = world.exposure_s == LABEL_CAMERA_EXPOSURE_S and world.terrains == dict(TERRAIN_CLASSES)
    return f"{'default' if default else 'not the default'} ({exposure}, {'potholed' if pits else 'plain'} pavement)"


#: The members of the pretraining drives cache (``drives.npz``).
DRIVES_SCHEMA: Schema = {
    "X6": Field("number", (None, None, None)),
    "v": Field("number"),
    "terrain": Field("text", (None,)),
    "specs": Field("text", "scalar"),
}


def record_drives(terrains: list[TerrainSpec], n: int, drive_s: float, seed: int, jobs: int, work: Path) -> Path:
    """Physics-only pretraining drives per terrain (IMU windows and odometry velocity), cached.

    The cache holds the terrains' specs; drives recorded on other specs are recorded again."""
    path = work / "drives.npz"
    specs = json.dumps([t.to_dict() for t in terrains], sort_keys=True)
    if path.is_file():
        try:
            old = load_npz(path, DRIVES_SCHEMA, "drives cache", fix="delete it to record the drives again")
        except ConfigError:
            old = {}  # a corrupt or foreign cache is recorded again
        if "specs" in old and str(old["specs"]) == specs:
            return path
    cfgs = [DriveConfig(terrain=t, duration_s=drive_s, seed=seed, run=r) for t in terrains for r in range(n)]
    res = run_tasks(_drive, cfgs, jobs=jobs, desc="pretrain drives", unit="drive", catch=())
    X6 = np.concatenate([r.value[0] for r in res])
    v = np.concatenate([r.value[1] for r in res])
    names = np.concatenate([np.full(len(r.value[0]), c.terrain.name) for r, c in zip(res, cfgs, strict=True)])
    np.savez(path, X6=X6, v=v, terrain=names, specs=np.array(specs))
    return path


def pretrain(task: PretrainTask) -> Path:
    if task.out.is_file():
        return task.out
    d = load_npz(task.drives, DRIVES_SCHEMA, "drives cache", fix="delete it to record the drives again")
    keep = np.isin(d["terrain"], task.terrains)
    cfg = TrainConfig(epochs=task.epochs, seed=0, num_threads=1)
    res = pretrain_velocity(d["X6"][keep], d["v"][keep], cfg, statistics=task.statistics)
    info = {"terrains": list(task.terrains), "statistics": task.statistics}
    kind = "velocity_stats" if task.statistics else "velocity"
    save_checkpoint(task.out, res.to_checkpoint(task=kind, training_data=info))
    return task.out


def record_unseen(
    files: list[str], runs: int, seed: int, c3_max: float, jobs: int, work: Path, exposure_s: float = 0.0
) -> Path:
    """Trials on the terrain files at the paper's speeds, labelled on the dataset's C3 scale, with the camera
    exposure of the dataset's trials (``exposure_s``).

    ``work/unseen.npz`` is reused when it holds these very trials on this scale and exposure; bags already in
    ``work/unseen_bags`` that were recorded from the same trials (camera included) are kept, the others recorded."""
    path = work / "unseen.npz"
    camera = CameraSpec(exposure_s=exposure_s)
    grid = GridSpec(
        terrains=[load_terrain(f) for f in files], speeds_mps=PAPER_SPEEDS_MPS, runs=runs, seed=seed, camera=camera
    )
    trials = [t.trial_id for t in grid.trials()]
    config = {"unseen_trials": trials, **({"exposure_s": exposure_s} if exposure_s else {})}
    if path.is_file():
        old = load_dataset(path)
        if old.c3_max == c3_max and {k: old.metadata.get("config", {}).get(k) for k in config} == config:
            return path
    bags = [p for p, _ in simulate_grid(grid, work / "unseen_bags", resume=True, jobs=jobs)]
    data, _ = build_dataset(bags, jobs=jobs, c3_max=c3_max, config=config)
    save_dataset(data, path)
    return path


def fold_split(task: FoldTask, data: Dataset, unseen: Dataset | None) -> tuple[protocol.ProtocolConfig, protocol.Split]:
    """The protocol settings and the train / validation / test split of one fold x seed (``unseen``: the
    terrain-file fold's test set, ``None`` for a held-out class)."""
    cfg = protocol.ProtocolConfig(
        test_terrain=task.held_out,
        seed=task.seed,
        train=TrainConfig(
            epochs=task.epochs,
            lr=task.lr,
            mirror=task.mirror,
            time_shift=task.time_shift,
            average_from_epoch=task.average_from_epoch,
            input_clip_percentile=task.input_clip,
            seed=task.seed,
            num_threads=1,
        ),
    )
    parts = protocol.split_given_test(data, unseen, cfg) if task.held_out == ALL else protocol.split(data, cfg)
    return cfg, parts


def fit_fold(task: FoldTask) -> dict:
    """Every model on one fold x seed; returns per-model metrics on the test set.

    The result is kept in ``task.out / "row.json"`` with its :func:`fold_key`; a later run with the same key (a
    study resumed, or grown by seeds or folds) reuses it and the saved ``imunet.pt`` instead of training again."""
    cache, trained, path = task.out / "row.json", task.out / "train.json", task.out / "imunet.pt"
    data = load_dataset(task.dataset)
    unseen = load_dataset(task.unseen) if task.held_out == ALL else None
    key = fold_key(task, data, unseen)
    # training never sees the test set, and the run-time clamp is computed after training (set on reuse below)
    train_key = {k: v for k, v in key.items() if k not in ("unseen_digest", "input_clip")}
    if task.reuse and (rec := read_record(cache, key, [path])) is not None:
        log(f"{slug(task.held_out)} seed {task.seed}: reusing {cache}")
        return rec["row"] | {"reused": True}
    cfg, parts = fold_split(task, data, unseen)
    preds: dict[str, np.ndarray] = {}
    seconds: dict[str, float] = {}
    trained_rec = read_record(trained, train_key, [path]) if task.reuse else None
    reuse_training = trained_rec is not None
    if reuse_training:  # e.g. the unseen test set grew: evaluate the saved network again, do not retrain
        log(f"{slug(task.held_out)} seed {task.seed}: reusing the network of {trained}")
        seconds["imunet"] = float(trained_rec["seconds"])
        _set_clamp(path, parts, task.input_clip)
    else:
        seconds["imunet"] = _train(task, parts, cfg, data.c3_max, path)
        write_record(trained, train_key, seconds=seconds["imunet"])
    preds["imunet"] = StabilityEstimator.from_checkpoint(path).predict(parts.test.X)
    for name, model in protocol.fit_baselines(parts, task.seed).items():
        preds[name] = model.predict(parts.test.X)
    out = {"held_out": task.held_out, "seed": task.seed, "n_train": len(parts.train), "seconds": seconds}
    if reuse_training:
        out["reused_network"] = True
    out["test"] = {}
    for terrain in sorted(set(parts.test.terrain)):
        m = parts.test.terrain == terrain
        y = parts.test.y[m]
        out["test"][terrain] = {
            "n": int(m.sum()),
            "label_mean": float(y.mean()),
            "label_std": float(y.std()),
            "metrics": {k: regression_metrics(y, p[m]) for k, p in preds.items()},
        }
    write_record(cache, key, row=out)
    return out


def _set_clamp(path: Path, parts: protocol.Split, percentile: float | None) -> None:
    """Give the saved network at ``path`` the run-time clamp of ``percentile`` over its training split (the one
    :func:`~stability_nav.estimator.protocol.train_estimator` records; the weights do not depend on it)."""
    ckpt = load_checkpoint(path, expected_task="stability")
    plain = replace(ckpt.input_transform, clip_low=(), clip_high=())
    wanted = protocol.clamped(plain, plain.apply(parts.train.X), percentile)
    if wanted != ckpt.input_transform:
        ckpt.input_transform = wanted
        save_checkpoint(path, ckpt)


def _train(task: FoldTask, parts: protocol.Split, cfg: protocol.ProtocolConfig, c3_max: float, path: Path) -> float:
    """Fine-tune IMUNet on the fold's training split, save it to ``path``; returns the training seconds."""
    res = protocol.train_estimator(parts, cfg, task.pretrained)
    info = {
        "held_out": task.held_out,
        "train_terrains": sorted(set(parts.train.terrain)),
        "windows": len(parts.train),
        "recipe": {
            "epochs": task.epochs,
            "lr": task.lr,
            "mirror": task.mirror,
            "time_shift": task.time_shift,
            "average_from_epoch": task.average_from_epoch,
            "pretrained": True,
        },
    }
    save_checkpoint(path, res.to_checkpoint(c3_max=c3_max, training_data=info))
    return float(res.seconds)


def summarise(rows: list[dict]) -> dict:
    """terrain -> model -> metric -> (mean, sd over seeds); plus each terrain's label stats and goals."""
    table: dict = {}
    for r in rows:
        for terrain, t in r["test"].items():
            e = table.setdefault(terrain, {"fold": r["held_out"], "n": t["n"], "label_std": [], "models": {}})
            e["label_std"].append(t["label_std"])
            for model, m in t["metrics"].items():
                for k in ("mse", "r2", "spearman", "bias"):
                    e["models"].setdefault(model, {}).setdefault(k, []).append(m[k])
    for e in table.values():
        e["label_std"] = float(np.mean(e["label_std"]))
        for model, ms in e["models"].items():
            e["models"][model] = {k: (float(np.nanmean(v)), float(np.nanstd(v)), len(v)) for k, v in ms.items()}
        m = e["models"]
        e["goals"] = {
            "varies (std > 0.01)": e["label_std"] > 0.01,
            "R2 >= 0.5": m["imunet"]["r2"][0] >= 0.5,
            "Spearman >= 0.7": m["imunet"]["spearman"][0] >= 0.7,
            "MSE < constant": m["imunet"]["mse"][0] < m["constant"]["mse"][0],
            "MSE < bandpower": m["imunet"]["mse"][0] < m["bandpower"]["mse"][0],
            "MSE <= 1.5 x features": m["imunet"]["mse"][0] <= 1.5 * m["features"]["mse"][0],
        }
    return table


def _shown(path: Path) -> str:
    """``path`` relative to the repository when inside it (results pages name no machine's folders)."""
    try:
        return str(Path(path).resolve().relative_to(REPO))
    except ValueError:
        return str(path)


def _extra_options(args) -> str:
    """The command-line options a results page names beyond the recipe's (folds, data and output folders)."""
    out = ""
    if getattr(args, "folds", None) and args.folds != ALL_FOLDS:
        out += f" --folds {args.folds}"
    if getattr(args, "dataset", None) and Path(args.dataset).resolve() != DEFAULT_DATASET.resolve():
        out += f" --dataset {_shown(args.dataset)}"
    if getattr(args, "work", None) and Path(args.work).resolve() != DEFAULT_WORK.resolve():
        out += f" --work {_shown(args.work)}"
    if getattr(args, "out", None) and Path(args.out).resolve() != HERE.resolve():
        out += f" --out {_shown(args.out)}"
    if getattr(args, "unseen_runs", UNSEEN_RUNS) != UNSEEN_RUNS:
        out += f" --unseen-runs {args.unseen_runs}"
    return out


def command_line(args) -> str:
    """The command that made the study's page (the recipe's options, then those off their defaults)."""
    return (
        f"python experiments/generalisation/run.py --seeds {args.seeds} --epochs {args.epochs} --lr {args.lr:g}"
        f" --average-from-epoch {args.average_from_epoch or 0}"
        f"{' --no-mirror' if args.no_mirror else ''}{' --no-time-shift' if args.no_time_shift else ''}"
        f" --input-clip {_clip_text(args.input_clip)}{_extra_options(args)} --jobs {args.jobs}"
    )


def _recipe(args) -> str:
    augment = [a for a, off in (("mirror", args.no_mirror), ("time shift", args.no_time_shift)) if not off]
    clip = "" if args.input_clip is None else f", input clamp {_clip_text(args.input_clip)}"
    return f"IMUNet, velocity-pretrained, {' + '.join(augment) or 'no augmentation'}, lr {args.lr:g}{clip}"


#: What the page says besides the numbers: how the recipe and its input clamp were chosen, and where earlier
#: worlds' pages are. Kept by every regeneration of the page.
NOTES = """\
## How the recipe was chosen

- **Data size** above all: half the data costs 0.4-0.8 in R^2; twice the data (14 trials per cell instead of 7)
  took the same recipe from 2.5x to 1.54x the features' MSE on grass and from 1.9x to 1.23x on dirt, and twice that
  again (28) to the table above, while the feature baseline gains much less; so the default grid is 28 runs.
- Not normalisation (per-window centring hurts); velocity pretraining helps, pretraining on IMU statistics as well
  does not. Mirror augmentation, a 3x learning rate and circular time shifts (a window's C3 does not depend on where
  in it a bump falls) each helped and are in the recipe; twice the epochs, three shifted copies, an identity output
  head, dropping the speed balancing change nothing or little; weight averaging keeps one noisy validation epoch
  from choosing the model.
- **The input clamp** (measured in the sharp-frame world, whose held-out dirt_rocks windows reach vertical
  accelerations 2-3x those of the three training terrains): with no clamp IMUNet extrapolates its "more shaking,
  more C3" line and over-predicts, 2.58x the features' MSE on dirt_rocks (seed ensemble 2.24x, R^2 0.59); clamping
  every channel at run time to the 0.1-99.9 percentile range of the network's own training windows gives 1.42x
  (1.37x, R^2 0.75), 100 / 99.99 / 99.5 give 1.81x / 1.61x / 1.72x, and grass, dirt and pavement change by less
  than 1 %. 99.9 was chosen on these held-out folds, so that measurement is the evidence for the choice rather than
  an independent test of it.

The pages of earlier worlds (sharp frames; roughness over the whole band; 7-, 14- and 28-run grids), the diagnosis
runs behind the recipe and the input-clamp sensitivity are in git at commit 28fa881 (`experiments/generalisation/`).
"""


def markdown(table: dict, args, wall_s: float, rows: list[dict] | None = None, world: str | None = None) -> str:
    """``results.md``: its first line names the world (``world``, :func:`world_text`), the estimator and the
    command; then every fold's models, IMUNet's goals and :data:`NOTES`."""
    seeds = args.seeds
    rows = rows or []
    reused = sum(bool(r.get("reused") or r.get("reused_network")) for r in rows)
    timing = f"wall time {wall_s / 60:.0f} min on this machine"
    if reused:
        train_min = sum(r["seconds"]["imunet"] for r in rows) / 60
        timing += (
            f" ({reused} of {len(rows)} fold x seeds reused from earlier runs in `--work`; IMUNet training of all"
            f" {len(rows)}: {train_min:.0f} min, one core each)"
        )
    lines = [
        f"# Generalisation to unseen terrain — world: {world or 'not recorded'}; estimator: {_recipe(args)}; "
        f"command: `{command_line(args)}`",
        "",
        f"Leave-one-terrain-out and terrain files (stability-nav {__version__}); {timing}. Mean ± sd over "
        f"{len(seeds.split(','))} seeds. Dataset: `{_shown(args.dataset)}`.",
        "",
        "| held-out terrain | n | label sd | model | MSE | R^2 | Spearman | bias |",
        "|---|---:|---:|---|---:|---:|---:|---:|",
    ]
    for terrain, e in table.items():
        for i, model in enumerate(MODELS):
            m = e["models"][model]
            head = f"| {terrain} | {e['n']} | {e['label_std']:.3f} " if i == 0 else "| | | "
            cells = " | ".join(f"{m[k][0]:.4g} ± {m[k][1]:.2g}" for k in ("mse", "r2", "spearman", "bias"))
            lines.append(f"{head}| {model} | {cells} |")
    lines += ["", "## IMUNet's goals per held-out terrain", ""]
    names = list(next(iter(table.values()))["goals"])
    lines += ["| terrain | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
    for terrain, e in table.items():
        lines.append(f"| {terrain} | " + " | ".join("yes" if e["goals"][n] else "no" for n in names) + " |")
    return "\n".join(lines) + "\n\n" + NOTES


def _clip_text(percentile: float | None) -> str:
    return "none" if percentile is None else f"{percentile:g}"


def _clip_arg(text: str) -> float | None:
    """``--input-clip``: a percentile in [50, 100] or ``none``."""
    if text.strip().lower() == "none":
        return None
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a percentile; pass e.g. 99.9, or none") from None
    if not 50.0 <= value <= 100.0:
        raise argparse.ArgumentTypeError(f"{value:g} is outside [50, 100]; pass e.g. 99.9, or none")
    return value


def config_from_results(results: dict) -> argparse.Namespace:
    """The study's settings as ``main`` parsed them, from ``results.json`` (its ``config`` holds strings)."""
    c = results["config"]
    return argparse.Namespace(
        seeds=c["seeds"],
        epochs=int(c["epochs"]),
        lr=float(c["lr"]),
        drives=int(c["drives"]),
        drive_s=float(c["drive_s"]),
        pretrain_epochs=int(c["pretrain_epochs"]),
        dataset=Path(c["dataset"]),
        average_from_epoch=int(c.get("average_from_epoch") or 0),
        unseen_runs=int(c.get("unseen_runs", 3)),  # 3: the default of the studies made before it was recorded
        input_clip=_clip_arg(c.get("input_clip", "None").replace("None", "none")),
        no_mirror=c.get("no_mirror") == "True",
        no_time_shift=c.get("no_time_shift") == "True",
    )


#: The heading of the page's seed-ensemble section, written by ``run.py ensemble`` at the end of ``results.md``.
ENSEMBLE_HEADING = "## Seed ensemble of IMUNet against the feature baseline"


def write_ensemble_section(page: Path, lines: list[str]) -> None:
    """Put ``lines`` (headed :data:`ENSEMBLE_HEADING`) at the end of ``page`` in place of an earlier such section."""
    head = page.read_text().split("\n" + ENSEMBLE_HEADING)[0].rstrip("\n") + "\n\n" if page.is_file() else ""
    page.write_text(head + "\n".join(lines) + "\n")


def test_sets(
    dataset: Dataset, unseen: Dataset | None, held_out: str
) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """terrain -> (X (N, 8, 200), y (N,), run_id (N,)) of the fold's test windows (as ``protocol.split`` takes
    them); ``unseen`` is needed only for the terrain-file fold."""
    data = unseen if held_out == ALL else dataset
    names = sorted(set(data.terrain)) if held_out == ALL else [held_out]
    return {t: (data.X[data.terrain == t], data.y[data.terrain == t], data.run_id[data.terrain == t]) for t in names}


def _feature_predictions(
    results: dict, args: argparse.Namespace, held_out: str, seeds: list[int], data: Dataset, unseen: Dataset | None
) -> list[dict]:
    """Per seed, terrain -> the feature baseline's predictions on the fold's test windows, refitted on the
    study's split (gradient boosting with the seed: the numbers of ``results.json``)."""
    from stability_nav.estimator import protocol

    cfg = config_from_results(results)
    cfg.dataset, cfg.work = args.dataset, args.work
    out = []
    for s in seeds:
        task = fold_task(cfg, held_out, s, args.work / "unseen.npz", None)
        _, parts = fold_split(task, data, unseen if held_out == ALL else None)
        pred = protocol.fit_baselines(parts, s)["features"].predict(parts.test.X)
        out.append({t: pred[parts.test.terrain == t] for t in sorted(set(parts.test.terrain))})
    return out


def ratio_interval(
    y: np.ndarray, pred: np.ndarray, feature_preds: np.ndarray, run_id: np.ndarray, n: int, seed: int = 0
) -> list[float]:
    """95 % interval of MSE(pred) / mean over seeds of MSE(feature_preds), resampling whole recordings.

    Args:
        y, pred: (N,) labels and predictions.
        feature_preds: (S, N) the feature baseline's predictions, one row per seed.
        run_id: (N,) recording of each window; recordings are drawn with replacement, ``n`` times.
    """
    inverse, draws = resample_runs(run_id, n, np.random.default_rng(seed))
    n_runs = draws.shape[1]
    # per-recording sums of squared errors: a resample is a weighted sum over recordings
    sse = np.bincount(inverse, weights=(pred - y) ** 2, minlength=n_runs)
    fsse = np.stack([np.bincount(inverse, weights=(f - y) ** 2, minlength=n_runs) for f in feature_preds])
    ratios = (draws @ sse) / (draws @ fsse.T).mean(axis=1)
    return [float(q) for q in np.percentile(ratios, [2.5, 97.5])]


def _ensemble_options(args: argparse.Namespace) -> str:
    """The non-default input options, as the results page's command shows them."""
    defaults = {"work": DEFAULT_WORK, "dataset": DEFAULT_DATASET, "results": HERE / "results.json"}
    defaults["out"] = HERE
    shown = "".join(f" --{k} {_shown(getattr(args, k))}" for k, v in defaults.items() if getattr(args, k) != v)
    return shown + (f" --bootstrap {args.bootstrap}" if getattr(args, "bootstrap", 0) else "")


def _ensemble_page(rows: list[dict], args: argparse.Namespace, seeds: list[int]) -> list[str]:
    """The lines of the page's "Seed ensemble" section."""
    columns = ["held-out terrain", "label sd", "single IMUNet MSE (mean ± sd)", "ratio", "ensemble MSE", "ratio"]
    columns += [*(["95 % interval"] if args.bootstrap else []), "ensemble R^2", "ensemble Spearman"]
    lines = [
        ENSEMBLE_HEADING,
        "",
        f"`python experiments/generalisation/run.py ensemble{_ensemble_options(args)}`: the {len(seeds)} seeds' "
        "networks of each fold of the study (results.json), their predictions averaged. Ratios are MSE / the feature "
        "baseline's mean MSE.",
        "",
        "| " + " | ".join(columns) + " |",
        "|---|" + "---:|" * (len(columns) - 1),
    ]
    for r in rows:
        s = np.asarray(r["single_mse"])
        e, f = r["ensemble"], r["features_mse"]
        interval = f" [{r['ratio_interval'][0]:.2f}, {r['ratio_interval'][1]:.2f}] |" if args.bootstrap else ""
        lines.append(
            f"| {r['terrain']} | {r['label_std']:.3f} | {s.mean():.3g} ± {s.std():.2g} | {s.mean() / f:.2f} | "
            f"{e['mse']:.3g} | {e['mse'] / f:.2f} |{interval} {e['r2']:.3f} | {e['spearman']:.3f} |"
        )
    if args.bootstrap:
        lines += [
            "",
            f"Intervals: {args.bootstrap} resamples of the test recordings (whole trials, with replacement), the "
            "ensemble against the feature baseline refitted per seed on the same split.",
        ]
    return lines


def _ensemble_inputs(args: argparse.Namespace) -> tuple[dict, list[int]] | None:
    """``results.json`` and its seeds, once every input is checked (``None`` after a one-line error)."""
    if (args.out / "ensemble.json").exists() and not args.overwrite:
        print(
            f"ERROR: {args.out / 'ensemble.json'} exists; pass --overwrite to replace it, or --out another folder.",
            file=sys.stderr,
        )
        return None
    unseen = args.work / "unseen.npz"
    inputs = ((args.results, "the study's results"), (args.dataset, "the dataset"), (unseen, "the unseen recordings"))
    for p, what in inputs:
        if not p.is_file():
            print(
                f"ERROR: {what} not found at {str(p)!r}; run experiments/generalisation/run.py first.", file=sys.stderr
            )
            return None
    results = json.loads(args.results.read_text())
    seeds = [int(s) for s in str(results["config"]["seeds"]).split(",")]
    if len(seeds) < 2:
        print(
            f"ERROR: {args.results} has one seed ({seeds[0]}); an ensemble needs run.py --seeds with 2 or more.",
            file=sys.stderr,
        )
        return None
    if args.bootstrap < 0 or args.bootstrap > 100_000:
        print(f"ERROR: --bootstrap {args.bootstrap} must lie in 0..100000 resamples.", file=sys.stderr)
        return None
    return results, seeds


def ensemble_main(argv: list[str] | None = None) -> int:
    """``run.py ensemble``: the seed ensembles of every fold (the module docstring)."""
    ap = argparse.ArgumentParser(prog="run.py ensemble", description="Seed ensembles of every fold of the study.")
    ap.add_argument("--work", type=Path, default=DEFAULT_WORK)
    ap.add_argument("--dataset", type=Path, default=DEFAULT_DATASET)
    ap.add_argument("--results", type=Path, default=HERE / "results.json")
    ap.add_argument(
        "--out", type=Path, default=HERE, help="folder of results.md (its Seed ensemble section) and ensemble.json"
    )
    ap.add_argument("--overwrite", action="store_true", help="replace the ensemble.json already in --out")
    ap.add_argument(
        "--bootstrap",
        type=int,
        default=0,
        metavar="N",
        help="resamples (by recording) for a 95%% interval of each ensemble ratio; 0: none",
    )
    args = ap.parse_args(argv)
    checked = _ensemble_inputs(args)
    if checked is None:
        return 2
    results, seeds = checked
    table = results["summary"]
    rows = []
    folds = sorted({e["fold"] for e in table.values()})
    data = load_dataset(args.dataset)  # read once: every fold's test windows and the bootstrap's refits
    unseen = load_dataset(args.work / "unseen.npz") if ALL in folds else None
    for held_out in folds:
        ckpts = [args.work / f"{slug(held_out)}_s{s}" / "imunet.pt" for s in seeds]
        missing = [str(c) for c in ckpts if not c.is_file()]
        if missing:
            print(
                f"ERROR: checkpoint {missing[0]!r} is missing; rerun experiments/generalisation/run.py first.",
                file=sys.stderr,
            )
            return 2
        nets = [StabilityEstimator.from_checkpoint(c) for c in ckpts]
        members = [load_checkpoint(c) for c in ckpts]
        info = {"held_out": held_out, "seeds": seeds, "members": [_shown(c) for c in ckpts]}
        ens_path = save_checkpoint(args.work / f"{slug(held_out)}_ensemble.pt", ensemble_checkpoint(members, info))
        ensemble = StabilityEstimator.from_checkpoint(ens_path)
        feature_preds = _feature_predictions(results, args, held_out, seeds, data, unseen) if args.bootstrap else None
        for terrain, (X, y, run_id) in test_sets(data, unseen, held_out).items():
            preds = np.stack([n.predict(X) for n in nets])
            single = [regression_metrics(y, p) for p in preds]
            ens_pred = ensemble.predict(X)
            ens = regression_metrics(y, ens_pred)
            feat = float(np.mean(table[terrain]["models"]["features"]["mse"][0]))
            row = {
                "terrain": terrain,
                "held_out": held_out,
                "n": int(len(y)),
                "label_std": float(y.std()),
                "single_mse": [m["mse"] for m in single],
                "ensemble": ens,
                "features_mse": feat,
            }
            if feature_preds is not None:
                fp = np.stack([f[terrain] for f in feature_preds])
                row["ratio_interval"] = ratio_interval(y, ens_pred, fp, run_id, args.bootstrap, seed=0)
                row["features_mse_refit"] = float(np.mean((fp - y) ** 2))
            rows.append(row)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "ensemble.json").write_text(json.dumps({"seeds": seeds, "rows": rows}, indent=2))
    lines = _ensemble_page(rows, args, seeds)
    write_ensemble_section(args.out / "results.md", lines)
    print("\n".join(lines))
    return 0


def main(argv: list[str] | None = None) -> int:
    """The study (``run.py [options]``) or its seed ensembles (``run.py ensemble [options]``)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["ensemble"]:
        return ensemble_main(argv[1:])
    return study_main(argv)


def study_main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--epochs", type=int, default=20, help="fine-tuning epochs")
    ap.add_argument("--lr", type=float, default=3e-4, help="fine-tuning learning rate (paper: 1e-4)")
    ap.add_argument("--no-mirror", action="store_true", help="no left-right mirror augmentation")
    ap.add_argument("--no-time-shift", action="store_true", help="no circular time-shift augmentation")
    ap.add_argument("--pretrain-epochs", type=int, default=15)
    ap.add_argument(
        "--pretrain-statistics",
        action="store_true",
        help="pretrain on velocity and the windows' log vibration statistics (pretrained_stats_<fold>.pt)",
    )
    ap.add_argument(
        "--average-from-epoch",
        type=int,
        default=9,
        help="keep the mean of the weights from this epoch (1-based) to the last; 0: the best validation epoch",
    )
    ap.add_argument(
        "--input-clip",
        type=_clip_arg,
        default=DEFAULT_INPUT_CLIP,
        help="clamp run-time windows to this percentile range of the training windows per channel, or none",
    )
    ap.add_argument("--drives", type=int, default=3, help="pretraining drives per terrain class")
    ap.add_argument("--drive-s", type=float, default=60.0)
    ap.add_argument("--unseen", default="experiments/terrains/gravel.yaml,experiments/terrains/rock.yaml")
    ap.add_argument("--unseen-runs", type=int, default=UNSEEN_RUNS, help="trials per terrain file x speed (test set)")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--dataset", type=Path, default=DEFAULT_DATASET)
    ap.add_argument("--work", type=Path, default=DEFAULT_WORK)
    ap.add_argument("--stop-after", choices=("pretrain",), default=None, help="stop after the pretraining stage")
    ap.add_argument("--folds", default=ALL_FOLDS, help="folds to run: held-out classes and/or 'all'")
    ap.add_argument("--out", type=Path, default=HERE, help="folder for results.json / results.md")
    ap.add_argument("--overwrite", action="store_true", help="replace the results.json already in --out")
    ap.add_argument("--retrain", action="store_true", help="train every fold x seed again, ignoring WORK/*/row.json")
    args = ap.parse_args(argv)
    folds = [ALL if f.strip() == "all" else f.strip() for f in args.folds.split(",") if f.strip()]
    bad = [f for f in folds if f != ALL and f not in TERRAIN_NAMES]
    if bad or not folds:
        print(
            f"ERROR: unknown fold {bad[0] if bad else args.folds!r}; use {', '.join(TERRAIN_NAMES)} or all.",
            file=sys.stderr,
        )
        return 2
    if (args.out / "results.json").exists() and not args.overwrite and args.stop_after is None:
        print(
            f"ERROR: {args.out / 'results.json'} exists; pass --overwrite to replace it, or --out another folder.",
            file=sys.stderr,
        )
        return 2
    if warning := pin_warning(REPO / "constraints.txt"):
        print(warning, file=sys.stderr)
    if not args.dataset.is_file():
        print(
            f"ERROR: dataset {args.dataset} does not exist; build it with "
            "`python experiments/paper_reproduction/run.py --stop-after dataset`.",
            file=sys.stderr,
        )
        return 2
    t0 = time.time()
    args.work.mkdir(parents=True, exist_ok=True)
    seeds = [int(s) for s in args.seeds.split(",")]
    data = load_dataset(args.dataset)
    try:
        world = dataset_world(data)
        log(f"world of the dataset ({world.source}): exposure {world.exposure_s * 1e3:g} ms")
        unseen = record_unseen(
            args.unseen.split(","), args.unseen_runs, 100, data.c3_max, args.jobs, args.work, world.exposure_s
        )
    except ConfigError as err:
        print(f"ERROR: {err}", file=sys.stderr)
        return 2
    log(f"unseen terrains: {len(load_dataset(unseen))} windows in {unseen}")
    drives = record_drives(
        [world.terrains[t] for t in TERRAIN_NAMES], args.drives, args.drive_s, 0, args.jobs, args.work
    )
    log(f"pretraining drives: {drives}")
    ptasks = [
        PretrainTask(
            terrains=tuple(t for t in TERRAIN_NAMES if t != f),
            drives=drives,
            out=args.work / f"pretrained_{'stats_' if args.pretrain_statistics else ''}{slug(f)}.pt",
            epochs=args.pretrain_epochs,
            statistics=args.pretrain_statistics,
        )
        for f in folds
    ]
    run_tasks(pretrain, ptasks, jobs=args.jobs, desc="pretraining", unit="fold", catch=())
    log("pretraining done")
    if args.stop_after == "pretrain":
        return 0
    tasks = [fold_task(args, f, s, unseen, p.out) for f, p in zip(folds, ptasks, strict=True) for s in seeds]
    for t in tasks:
        t.out.mkdir(exist_ok=True)
    rows = [r.value for r in run_tasks(fit_fold, tasks, jobs=args.jobs, desc="folds", unit="fold", catch=())]
    table = summarise(rows)
    wall = time.time() - t0
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(
        json.dumps(
            {
                "config": {k: str(v) for k, v in vars(args).items()},
                "rows": rows,
                "summary": table,
                "wall_s": wall,
                "software": software_versions(),
            },
            indent=2,
            default=float,
        )
        + "\n"
    )
    (args.out / "results.md").write_text(markdown(table, args, wall, rows, world_text(world)))
    print((args.out / "results.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
