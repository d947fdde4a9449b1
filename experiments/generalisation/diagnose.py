"""Why does IMUNet lose to the feature baseline on unseen terrain? One change at a time, on chosen folds.

    python experiments/generalisation/diagnose.py [--folds grass,dirt_rocks] [--epochs 30] [--jobs 2]

Each variant changes one thing against the paper's recipe (velocity-pretrained IMUNet, Adam 1e-4, batch 32,
per-channel normalisation over the training set, MSE on C3 / C3_max) and is trained on the leave-one-terrain-
out split of each fold (seed 0, or ``--seeds``); the feature baseline is fitted on the same split. Variants:

* ``paper``: the recipe;
* ``no_pretrain``: from scratch (does the velocity pretraining help or hurt?);
* ``lr3e-4``: 3x the learning rate (is 30-100 epochs at 1e-4 enough?);
* ``half_data``: a random half of the training windows (how much does data size buy?);
* ``mirror``: the training set plus its left-right mirror image (``mirror_windows``: gyro_x, gyro_z, accel_y,
  vy negated, the reflection y -> -y of the body frame; terrain has no handedness, so the label is unchanged;
  the normalisation here is that of the doubled set, ``TrainConfig(mirror=True)`` keeps the original's);
* ``centred``: each window's IMU channels minus their own mean over the window (the network sees only the
  vibration, not the gravity direction, biases or tilt, which differ between terrains and are not stability).

A second round (``--variants`` from :data:`RECIPE_VARIANTS`) starts from the recipe ``run.py`` ships (pretrained,
``TrainConfig(mirror=True)``, lr 3e-4) and changes one more thing:

* ``recipe``: that recipe;
* ``recipe_2x_epochs``: twice the epochs (is the budget still short?);
* ``recipe_wd``: Adam weight decay 1e-3 (does the 1600-wide head overfit the training terrains?);
* ``recipe_shift``: the training set (with its mirror images) plus a copy of each window circularly shifted by a
  random 50-150 samples (the label of a window does not depend on where in it a bump falls); normalised with the
  statistics of that whole augmented set. The library's ``TrainConfig(mirror=True, time_shift=True)``, which the
  shipped recipe now uses, draws the same shifts but normalises with the real windows' statistics.

A third round (``--variants`` from :data:`SHIPPED_VARIANTS`) starts from the recipe ``run.py`` ships now
(pretrained, lr 3e-4, ``TrainConfig(mirror=True, time_shift=True)``, the paper's speed balancing) and changes one
more thing:

* ``shipped``: that recipe (the same training as ``run.py``'s fold with that seed);
* ``shipped_2x_epochs``: twice the epochs (its best epochs were 27-30 of 30: is it still learning?);
* ``shipped_no_balance``: no speed balancing (balancing keeps as many windows per speed as the fastest level
  has, dropping ~40 % of the slower levels' windows: does the lost data matter more than the balance?);
* ``shipped_3_shifts``: three shifted copies of every window instead of one (``time_shift_copies=3``: more of
  what worked);
* ``shipped_linear_head``: an identity output instead of the sigmoid (``output_activation="identity"``; scores
  clipped to [0, 1] at run time). Many C3 labels are ~0, where the sigmoid's gradient vanishes: IMUNet predicts
  0.012 on average for held-out grass windows labelled ~0 (the feature baseline 0.004).

* ``shipped_swa``: the mean of the weights of epochs 11-30 (``average_from_epoch=11``, stochastic weight
  averaging) instead of the best-validation epoch: the validation loss of one epoch is noisy (dirt's seed 2 kept
  epoch 3 of 30 and scored 3.5x the feature baseline), and weight averaging is what generalised to unseen domains
  in SWAD (Cha et al. 2021).

A fourth round (:data:`PRETRAIN_VARIANTS`) changes the pretraining task of the shipped recipe:

* ``shipped_stats_pretrain``: the velocity pretraining also regresses each drive window's log vibration
  statistics (std and Welch band powers of every IMU channel, :func:`~stability_nav.estimator.train.imu_statistics`,
  standardised; ``pretrain_velocity(statistics=True)``, built by ``run.py --pretrain-statistics --stop-after
  pretrain`` as ``pretrained_stats_<fold>.pt``, on the fold's training terrains only). The feature baseline wins
  with exactly these quantities; 800 labelled windows may be too few for the network to find them from the C3
  label alone, while every unlabelled IMU window teaches them;
* ``shipped_stats_swa``: that pretraining and the weight averaging of ``shipped_swa``.

``--resume`` scores a variant's checkpoint already in ``--work`` instead of training it again.

Writes ``diagnose.md`` and ``diagnose.json`` beside this file; checkpoints to ``--work``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from stability_nav.estimator import protocol
from stability_nav.estimator.baselines import FeatureBaseline
from stability_nav.estimator.checkpoint import load_checkpoint, save_checkpoint
from stability_nav.estimator.labels.dataset import Dataset, load_dataset
from stability_nav.estimator.regression_metrics import regression_metrics
from stability_nav.estimator.runtime import StabilityEstimator
from stability_nav.estimator.train import TrainConfig, mirror_windows, time_shift_windows
from stability_nav.parallel import run_tasks

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
IMU = slice(0, 6)
VARIANTS = ("paper", "no_pretrain", "lr3e-4", "half_data", "mirror", "centred")
RECIPE_VARIANTS = ("recipe", "recipe_2x_epochs", "recipe_wd", "recipe_shift")
SHIPPED_VARIANTS = (
    "shipped",
    "shipped_2x_epochs",
    "shipped_no_balance",
    "shipped_3_shifts",
    "shipped_linear_head",
    "shipped_swa",
)
PRETRAIN_VARIANTS = ("shipped_stats_pretrain", "shipped_stats_swa")


def centred(X: np.ndarray) -> np.ndarray:
    """(N, 8, 200) windows whose IMU channels have zero mean over each window (velocity unchanged)."""
    out = X.copy()
    out[:, IMU] -= out[:, IMU].mean(axis=2, keepdims=True)
    return out


def _with(data: Dataset, X: np.ndarray, keep: np.ndarray | None = None) -> Dataset:
    if keep is None:
        return replace(data, X=X)
    mask = np.zeros(len(data), bool)
    mask[keep] = True
    return replace(data.subset(mask), X=X[mask])


@dataclass(frozen=True)
class Task:
    fold: str
    variant: str
    dataset: Path
    pretrained: Path
    epochs: int
    out: Path
    seed: int = 0
    resume: bool = False


def run(task: Task) -> dict:
    data = load_dataset(task.dataset)
    recipe = task.variant.startswith("recipe")
    shipped = task.variant.startswith("shipped")
    train = TrainConfig(
        epochs=task.epochs * (2 if task.variant in ("recipe_2x_epochs", "shipped_2x_epochs") else 1),
        lr=3e-4 if task.variant == "lr3e-4" or recipe or shipped else 1e-4,
        weight_decay=1e-3 if task.variant == "recipe_wd" else 0.0,
        mirror=shipped or (recipe and task.variant != "recipe_shift"),  # recipe_shift mirrors below, then shifts
        time_shift=shipped,
        time_shift_copies=3 if task.variant == "shipped_3_shifts" else 1,
        output_activation="identity" if task.variant == "shipped_linear_head" else "sigmoid",
        average_from_epoch=11 if task.variant in ("shipped_swa", "shipped_stats_swa") else None,
        seed=task.seed,
        num_threads=1,
    )
    balance = task.variant != "shipped_no_balance"
    cfg = protocol.ProtocolConfig(test_terrain=task.fold, seed=task.seed, train=train, balance=balance)
    parts = protocol.split(data, cfg)
    test_X = parts.test.X
    if task.variant == "recipe_shift":
        both = Dataset.concat([parts.train, _with(parts.train, mirror_windows(parts.train.X))])
        train_set = Dataset.concat([both, _with(both, time_shift_windows(both.X, np.random.default_rng(task.seed)))])
        parts = replace(parts, train=train_set)
    if task.variant == "half_data":
        keep = np.random.default_rng(task.seed).permutation(len(parts.train))[: len(parts.train) // 2]
        parts = replace(parts, train=_with(parts.train, parts.train.X, keep))
    elif task.variant == "mirror":
        train = Dataset.concat([parts.train, _with(parts.train, mirror_windows(parts.train.X))])
        parts = replace(parts, train=train)
    elif task.variant == "centred":
        parts = replace(
            parts, train=_with(parts.train, centred(parts.train.X)), val=_with(parts.val, centred(parts.val.X))
        )
        test_X = centred(test_X)
    pre = None if task.variant == "no_pretrain" else task.pretrained
    path = task.out / f"{task.fold}_{task.variant}{'' if task.seed == 0 else f'_s{task.seed}'}.pt"
    if task.resume and path.is_file():
        summary = load_checkpoint(path).training_data
        best_epoch, seconds = summary["best_epoch"], summary.get("seconds")
    else:
        res = protocol.train_estimator(parts, cfg, pre)
        info = {"variant": task.variant, "seconds": res.seconds}
        save_checkpoint(path, res.to_checkpoint(c3_max=data.c3_max, training_data=info))
        best_epoch, seconds = res.best_epoch, res.seconds
    est = StabilityEstimator.from_checkpoint(path)
    out = {
        "fold": task.fold,
        "variant": task.variant,
        "seed": task.seed,
        "n_train": len(parts.train),
        "best_epoch": best_epoch + 1,
        "seconds": seconds,
        "test": regression_metrics(parts.test.y, est.predict(test_X)),
        "val": regression_metrics(parts.val.y, est.predict(parts.val.X)),  # centred already for "centred"
    }
    if task.variant in ("paper", "recipe", "shipped", "shipped_no_balance"):
        feat = FeatureBaseline(seed=task.seed).fit(parts.train.X, parts.train.y)
        out["features_test"] = regression_metrics(parts.test.y, feat.predict(parts.test.X))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--folds", default="grass,dirt_rocks")
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--epochs", type=int, default=30)
    ap.add_argument("--seeds", default="0", help="training seeds (split, initialisation, batches), e.g. 0,1,2")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--dataset", type=Path, default=REPO / "runs" / "paper_reproduction" / "dataset.npz")
    ap.add_argument("--work", type=Path, default=REPO / "runs" / "generalisation")
    ap.add_argument(
        "--pretrained", type=Path, default=None, help="folder of run.py's pretrained_<fold>.pt (default: --work)"
    )
    ap.add_argument("--out", type=Path, default=HERE / "diagnose.md", help="report (.md; the .json beside it)")
    ap.add_argument("--resume", action="store_true", help="score checkpoints already in --work, train the rest")
    args = ap.parse_args(argv)
    t0 = time.time()
    out = args.work / "diagnose"
    tasks = [
        Task(
            f,
            v,
            args.dataset,
            (args.pretrained or args.work) / f"pretrained_{'stats_' if 'stats' in v else ''}{f}.pt",
            args.epochs,
            out,
            seed,
            args.resume,
        )
        for seed in (int(x) for x in args.seeds.split(","))
        for f in args.folds.split(",")
        for v in args.variants.split(",")
    ]
    missing = [str(p) for p in {args.dataset, *(t.pretrained for t in tasks)} if not Path(p).is_file()]
    if missing:
        print(
            f"ERROR: {', '.join(sorted(missing))} not found; build the dataset with "
            "`experiments/paper_reproduction/run.py --stop-after dataset` and the pretrained checkpoints with "
            "`experiments/generalisation/run.py --stop-after pretrain`.",
            file=sys.stderr,
        )
        return 2
    out.mkdir(parents=True, exist_ok=True)
    rows = [r.value for r in run_tasks(run, tasks, jobs=args.jobs, desc="variants", unit="run", catch=())]
    lines = [
        "# IMUNet on unseen terrain: one change at a time",
        "",
        f"`python experiments/generalisation/diagnose.py {' '.join(sys.argv[1:])}` (seeds {args.seeds}); "
        f"wall time {(time.time() - t0) / 60:.0f} min.",
        "",
        "| held out | variant | seed | n train | best epoch | test MSE | test R^2 | test Spearman | test bias "
        "| val R^2 |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        t = r["test"]
        lines.append(
            f"| {r['fold']} | {r['variant']} | {r['seed']} | {r['n_train']} | {r['best_epoch']} | {t['mse']:.5f} | "
            f"{t['r2']:.3f} | "
            f"{t['spearman']:.3f} | {t['bias']:+.4f} | {r['val']['r2']:.3f} |"
        )
        if "features_test" in r:
            f = r["features_test"]
            lines.append(
                f"| {r['fold']} | features baseline | {r['seed']} | {r['n_train']} | | {f['mse']:.5f} | "
                f"{f['r2']:.3f} | "
                f"{f['spearman']:.3f} | {f['bias']:+.4f} | |"
            )
    args.out.with_suffix(".json").write_text(json.dumps(rows, indent=2, default=float) + "\n")
    args.out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
