"""The shipped default estimator: one IMUNet trained on straight and curved trials, labelled with the
steering-compensated C3, and measured on trials it never trained on.

    MUJOCO_GL=egl python experiments/default_estimator/run.py [--work runs/default] [--jobs 2] [--install-default]
        [--loto pavement,grass,dirt,dirt_rocks]

Stages (each reuses what ``--work`` already holds from the very same inputs):

1. **simulate** four grids of ROS 2 bags (:func:`~stability_nav.envs.trial_bags.simulate_grid`, ``resume``):
   the paper's straight grid (4 classes x 0.5 / 1.0 / 1.5 m/s x ``--runs`` runs, seed 0), the curved grid
   (:data:`~stability_nav.envs.paths.CURVED_GRID`: arcs up to 0.5 rad/s, S-curves, slaloms, speed steps; the same
   cells x ``--curved-runs``, seed 0), and two test grids on grid seed 1 (other terrain realisations): four curved
   paths (:data:`TEST_PATHS`) once per cell on the four classes and on the terrain files ``gravel`` and ``rock``
   (never trained on), and straight trials on the terrain files (``--test-runs`` per cell);
2. **dataset**: every bag labelled with the steering-compensated C3
   (:mod:`~stability_nav.estimator.labels.compensation`) through the one dataset pipeline; C3_max is the training
   grids' largest C3, the test sets are normalised by it;
3. **pretrain** IMUNet on its own task (mean body velocity) on free drives over the four classes;
4. **train** one network (not an ensemble) with the recipe of ``experiments/generalisation`` (mirror and time-shift
   augmentation, lr 3e-4, the mean of the weights of the later epochs, run-time clamp at the 99.9th percentile of
   the training windows), ``--epochs`` 12 (the training set is 1.5x the straight grid's, so 12 epochs take about as
   many steps as that study's 20) averaged from ``--average-from-epoch`` 7;
5. **evaluate** it and the estimator shipped before it (``--before``, default the package's current default) on
   the test sets: per terrain and path family Spearman, R^2 and MSE against the compensated label; the shift of each
   curved test window's prediction when the window's mean yaw rate is taken out of its gyro z channel (beside the
   label's own difference between turning and straight windows); batch-1 latency and checkpoint size;
6. ``results.json`` and ``results.md`` in this folder; ``--install-default`` ships the network with its model card;
7. ``--loto CLASSES``: leave-one-terrain-out folds of the same recipe (pretraining on the drives of the other
   classes only, training on every straight and curved window of the other classes), tested on the held-out
   class's straight and curved windows and compared with ``experiments/generalisation``'s IMUNet on the same
   straight trials in raw C3^2 (``--work/loto``; folds already there are reported too).

The turning table of the shipped default is ``experiments/turning/run.py --estimator PATH``.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

from stability_nav import __version__
from stability_nav.envs.drives import DriveConfig, run_drive
from stability_nav.envs.paths import CURVED_GRID
from stability_nav.envs.trial import PAPER_SPEEDS_MPS, is_curved_trial_id
from stability_nav.envs.trial_bags import GridSpec, simulate_grid
from stability_nav.estimator import protocol
from stability_nav.estimator.checkpoint import load_checkpoint, save_checkpoint
from stability_nav.estimator.labels.build import build_dataset
from stability_nav.estimator.labels.dataset import Dataset, leave_one_terrain_out, load_dataset, save_dataset
from stability_nav.estimator.labels.inputs import MarkerOptions
from stability_nav.estimator.labels.windows import WindowConfig, make_windows
from stability_nav.estimator.regression_metrics import regression_metrics
from stability_nav.estimator.runtime import StabilityEstimator, default_weights_path
from stability_nav.estimator.shipping import CardFacts, ship_default
from stability_nav.estimator.train import TrainConfig, pretrain_velocity
from stability_nav.io.jsonio import to_jsonable
from stability_nav.parallel import run_tasks
from stability_nav.provenance import file_sha256, read_record, record_path, software_versions, write_record
from stability_nav.spec import WINDOW_SPEC
from stability_nav.terrain import TERRAIN_CLASSES, load_terrain

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
UNSEEN_FILES = ("experiments/terrains/gravel.yaml", "experiments/terrains/rock.yaml")
#: The curved paths of the test grid (one arc each way, an S-curve, a slalom of :data:`CURVED_GRID`).
TEST_PATHS = (CURVED_GRID[1], CURVED_GRID[3], CURVED_GRID[4], CURVED_GRID[6])
#: Index of gyro z in a window (``spec.channels``).
GYRO_Z = WINDOW_SPEC.channels.index("gyro_z")
#: Windows whose |mean gyro z| reaches this (rad/s) count as turning in the label comparison.
TURNING_RADPS = 0.1


def log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


@dataclass(frozen=True)
class Grids:
    """The four grids of stage 1."""

    straight: GridSpec
    curved: GridSpec
    test_curved: GridSpec
    test_straight: GridSpec


def grids(args: argparse.Namespace) -> Grids:
    classes = list(TERRAIN_CLASSES.values())
    files = [load_terrain(REPO / f) for f in UNSEEN_FILES]
    speeds = list(PAPER_SPEEDS_MPS)
    return Grids(
        straight=GridSpec(terrains=classes, speeds_mps=speeds, runs=args.runs, seed=0),
        curved=GridSpec(terrains=classes, speeds_mps=speeds, runs=args.curved_runs, seed=0, paths=CURVED_GRID),
        test_curved=GridSpec(terrains=classes + files, speeds_mps=speeds, runs=1, seed=1, paths=TEST_PATHS),
        test_straight=GridSpec(terrains=files, speeds_mps=speeds, runs=args.test_runs, seed=1),
    )


def stage_simulate(args: argparse.Namespace) -> dict[str, list[Path]]:
    """Every grid's bags (recorded now or kept from an earlier run of the same trials)."""
    out = {}
    for name, grid in asdict_shallow(grids(args)).items():
        t0 = time.time()
        res = simulate_grid(grid, args.work / name, resume=True, jobs=args.jobs)
        out[name] = sorted((p for p, _ in res), key=lambda p: p.name)
        log(f"simulate {name}: {len(res)} trials in {time.time() - t0:.0f} s -> {args.work / name}")
    return out


def asdict_shallow(obj) -> dict:
    return {k: getattr(obj, k) for k in obj.__dataclass_fields__}


def _cached_dataset(path: Path, bags: list[Path], c3_max: float | None, jobs: int) -> Dataset:
    """The compensated-C3 dataset of ``bags`` (normalised by ``c3_max``, None: their own largest C3), cached."""
    key = {
        "bags": [b.name for b in bags],
        "c3_max": c3_max,
        "c3": "compensated",
        "software": software_versions(("numpy", "opencv-python-headless")),
    }
    if read_record(record_path(path), key, [path]) is not None:
        return load_dataset(path)
    config = {"inputs": [str(b) for b in bags], "balance": False}
    data, _ = build_dataset(bags, marker=MarkerOptions(c3="compensated"), c3_max=c3_max, jobs=jobs, config=config)
    save_dataset(data, path)
    write_record(record_path(path), key)
    return data


def merged(parts: list[Dataset]) -> Dataset:
    """One dataset of ``parts`` normalised by their largest C3 (their build records joined)."""
    top = max(p.c3_max for p in parts)
    data = Dataset.concat([p.with_c3_max(top) for p in parts])
    data.metadata["build"] = [b for p in parts for b in p.metadata.get("build", [])]
    return data


def stage_dataset(args: argparse.Namespace, bags: dict[str, list[Path]]) -> tuple[Dataset, dict[str, Dataset]]:
    t0 = time.time()
    train = merged([_cached_dataset(args.work / f"{g}.npz", bags[g], None, args.jobs) for g in ("straight", "curved")])
    tests = {
        name: _cached_dataset(args.work / f"{name}.npz", bags[name], train.c3_max, args.jobs)
        for name in ("test_curved", "test_straight")
    }
    log(
        f"dataset: {len(train)} training windows (C3_max {train.c3_max:.3f}), "
        + ", ".join(f"{k} {len(v)}" for k, v in tests.items())
        + f", in {time.time() - t0:.0f} s"
    )
    return train, tests


def _drive(cfg: DriveConfig) -> tuple[np.ndarray, np.ndarray]:
    """IMU windows (N, 6, 200) and their mean body (vx, vy) (N, 2) m/s from odometry."""
    w = make_windows(run_drive(cfg).recording(), WindowConfig(stride=50), velocity_source="odom")
    return w.X[:, :6], w.X[:, 6:].mean(axis=2)


def stage_pretrain(args: argparse.Namespace, without: str | None = None) -> Path:
    """Velocity pretraining on ``--drives`` free drives of 60 s per class (15 epochs), cached; ``without``: leave
    that class's drives out (a leave-one-terrain-out fold sees nothing of its held-out class)."""
    path = args.work / ("pretrained_velocity.pt" if without is None else f"loto/pretrained_{without}.pt")
    path.parent.mkdir(parents=True, exist_ok=True)
    drives = [
        DriveConfig(terrain=t, duration_s=60.0, seed=0, run=r)
        for name, t in TERRAIN_CLASSES.items()
        if name != without
        for r in range(args.drives)
    ]
    cfg = TrainConfig(epochs=15, seed=0, num_threads=args.jobs)
    key = {"drives": to_jsonable([asdict(d) for d in drives]), "train": to_jsonable(asdict(cfg))}
    key["software"] = software_versions(("mujoco", "torch", "numpy"))
    if read_record(record_path(path), key, [path]) is not None:
        log(f"pretrain: reusing {path}")
        return path
    t0 = time.time()
    parts = [r.value for r in run_tasks(_drive, drives, jobs=args.jobs, desc="pretrain drives", unit="drive", catch=())]
    X6, v = np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])
    res = pretrain_velocity(X6, v, cfg)
    info = {"drives": len(drives), "terrains": [n for n in TERRAIN_CLASSES if n != without], "windows": int(len(X6))}
    save_checkpoint(path, res.to_checkpoint(task="velocity", training_data=info))
    write_record(record_path(path), key, seconds=time.time() - t0)
    log(f"pretrain: {len(X6)} windows, best val MSE {res.best_val_loss:.4f} (m/s)^2, {time.time() - t0:.0f} s")
    return path


def recipe(args: argparse.Namespace) -> protocol.ProtocolConfig:
    return protocol.ProtocolConfig(
        test_terrain="",
        seed=args.seed,
        train=TrainConfig(
            epochs=args.epochs,
            lr=3e-4,
            mirror=True,
            time_shift=True,
            average_from_epoch=args.average_from_epoch,
            input_clip_percentile=99.9,
            seed=args.seed,
            num_threads=args.jobs,
        ),
    )


def stage_train(args: argparse.Namespace, train: Dataset, test: Dataset, pretrained: Path) -> tuple[Path, dict]:
    """One IMUNet on every training window (speed-balanced per terrain, 85/15 stratified split), cached."""
    path = args.work / "imunet.pt"
    cfg = recipe(args)
    key = {
        "dataset": train.content_digest(),
        "train": to_jsonable(asdict(cfg)),
        "pretrained": file_sha256(pretrained),
        "software": software_versions(("torch", "numpy")),
    }
    parts = protocol.split_given_test(train, test, cfg)
    curved = int(np.sum([is_curved_trial_id(r) for r in parts.train.run_id]))
    if (rec := read_record(record_path(path), key, [path])) is not None:
        log(f"train: reusing {path} ({rec['summary']['seconds']:.0f} s to train)")
        return path, rec["summary"] | {"curved_windows": curved}
    log(f"train: {len(parts.train)} / validation {len(parts.val)} windows")
    res = protocol.train_estimator(parts, cfg, pretrained, progress=True)
    info = {
        "train_terrains": sorted(set(parts.train.terrain)),
        "windows": len(parts.train),
        "curved_windows": curved,
        "balance": parts.balance_summary,
        "c3": dict(train.metadata.get("c3") or {"method": "paper"}),
        "recipe": {
            "epochs": args.epochs,
            "lr": 3e-4,
            "mirror": True,
            "time_shift": True,
            "average_from_epoch": args.average_from_epoch,
        },
    }
    save_checkpoint(path, res.to_checkpoint(c3_max=train.c3_max, training_data=info))
    summary = {"seconds": float(res.seconds), "n_train": len(parts.train), "n_val": len(parts.val), **info}
    write_record(record_path(path), key, summary=summary)
    log(f"train: {res.seconds:.0f} s")
    return path, summary


#: The study the leave-one-terrain-out folds are compared with (straight trials, the paper's C3), and the C3_max
#: its labels were divided by (the straight grid's, the previous default's card).
LOTO_REFERENCE = REPO / "experiments" / "generalisation" / "results.json"
LOTO_REFERENCE_C3_MAX = 106.6
#: A fold meets the goal when its straight-trial MSE (raw C3^2) is at most this times the study's mean.
LOTO_TOLERANCE = 1.10


def stage_loto(args: argparse.Namespace, train: Dataset, held_out: str) -> dict:
    """One leave-one-terrain-out fold: pretrain and train the default's recipe on every training window (straight
    and curved) of the other classes, test on the held-out class's straight and curved windows; cached in
    ``--work/loto``."""
    path = args.work / "loto" / f"{held_out}.pt"
    rest, held = leave_one_terrain_out(train, held_out)
    curved = np.array([is_curved_trial_id(r) for r in held.run_id])
    tests = {"straight": held.subset(~curved), "curved": held.subset(curved)}
    pretrained = stage_pretrain(args, without=held_out)
    cfg = recipe(args)
    key = {
        "dataset": train.content_digest(),
        "held_out": held_out,
        "train": to_jsonable(asdict(cfg)),
        "pretrained": file_sha256(pretrained),
        "software": software_versions(("torch", "numpy")),
    }
    rec = read_record(record_path(path), key, [path])
    if rec is None:
        parts = protocol.split_given_test(rest, tests["straight"], cfg)
        log(f"loto {held_out}: {len(parts.train)} / validation {len(parts.val)} windows")
        res = protocol.train_estimator(parts, cfg, pretrained, progress=True)
        info = {"held_out": held_out, "windows": len(parts.train), "c3": dict(train.metadata.get("c3") or {})}
        save_checkpoint(path, res.to_checkpoint(c3_max=train.c3_max, training_data=info))
        write_record(record_path(path), key, summary={"seconds": float(res.seconds), "n_train": len(parts.train)})
        rec = read_record(record_path(path), key, [path])
    est = StabilityEstimator.from_checkpoint(path)
    row: dict = {"held_out": held_out, "seconds": rec["summary"]["seconds"], "n_train": rec["summary"]["n_train"]}
    for name, data in tests.items():
        m = _metrics(data.y, est.predict(data.X))
        row[name] = m | {"mse_raw_c3": m["mse"] * float(train.c3_max) ** 2}
    row["reference"] = loto_reference(held_out)
    if row["reference"] is not None:
        row["meets_goal"] = bool(row["straight"]["mse_raw_c3"] <= LOTO_TOLERANCE * row["reference"]["mse_raw_c3"])
    log(f"loto {held_out}: straight MSE {row['straight']['mse']:.3g}, curved MSE {row['curved']['mse']:.3g}")
    return row


def loto_reference(held_out: str) -> dict | None:
    """The study's IMUNet on the held-out class (mean and sd over its seeds of the MSE; raw C3^2 as well)."""
    if not LOTO_REFERENCE.is_file():
        return None
    entry = json.loads(LOTO_REFERENCE.read_text()).get("summary", {}).get(held_out)
    if entry is None:
        return None
    mean, sd, n = entry["models"]["imunet"]["mse"]
    scale = LOTO_REFERENCE_C3_MAX**2
    return {"mse": mean, "mse_sd": sd, "seeds": n, "mse_raw_c3": mean * scale, "mse_raw_c3_sd": sd * scale}


def _loto_folds(text: str) -> list[str]:
    folds = [f for f in text.split(",") if f]
    unknown = sorted(set(folds) - set(TERRAIN_CLASSES))
    if unknown:
        raise argparse.ArgumentTypeError(f"unknown class(es) {unknown}; choose from {list(TERRAIN_CLASSES)}")
    return folds


def _yaw_removed(X: np.ndarray) -> np.ndarray:
    """(N, 8, 200) windows with each window's mean gyro z taken out of its gyro z channel."""
    out = X.copy()
    out[:, GYRO_Z] -= out[:, GYRO_Z].mean(axis=1, keepdims=True)
    return out


def _metrics(y: np.ndarray, p: np.ndarray) -> dict:
    m = regression_metrics(y, p)
    return {"n": int(len(y)), "spearman": m["spearman"], "r2": m["r2"], "mse": m["mse"], "label_mean": float(y.mean())}


def evaluate(est: StabilityEstimator, tests: dict[str, Dataset]) -> dict:
    """Per test set and terrain: the metrics against the compensated label, and on curved windows the shift of the
    prediction when the mean yaw rate is removed."""
    out: dict = {}
    for name, data in tests.items():
        pred = est.predict(data.X)
        rows = {}
        for terrain in sorted(set(data.terrain)):
            m = data.terrain == terrain
            row = _metrics(data.y[m], pred[m])
            if name == "test_curved":
                shift = np.abs(est.predict(_yaw_removed(data.X[m])) - pred[m])
                yaw = np.abs(data.X[m, GYRO_Z].mean(axis=1))
                turning = yaw >= TURNING_RADPS
                row |= {
                    "yaw_removal_shift_median": float(np.median(shift)),
                    "yaw_removal_shift_p90": float(np.quantile(shift, 0.9)),
                    "turning_windows": int(turning.sum()),
                    "label_median_turning": float(np.median(data.y[m][turning])) if turning.any() else None,
                    "label_median_straight": float(np.median(data.y[m][~turning])) if (~turning).any() else None,
                    "pred_median_turning": float(np.median(pred[m][turning])) if turning.any() else None,
                    "pred_median_straight": float(np.median(pred[m][~turning])) if (~turning).any() else None,
                }
            rows[terrain] = row
        rows["all"] = _metrics(data.y, pred)
        out[name] = rows
    return out


#: |mean window yaw rate| bands (rad/s) of the ground-truth table.
YAW_BANDS = ((0.0, 0.1), (0.1, 0.3), (0.3, np.inf))


def yaw_bands(data: Dataset) -> list[dict]:
    """The training set's compensated label by terrain, speed and |mean window gyro z| band (every window)."""
    yaw = np.abs(data.X[:, GYRO_Z].mean(axis=1))
    rows = []
    for terrain in sorted(set(data.terrain)):
        for v in sorted(set(data.speed[data.terrain == terrain])):
            for lo, hi in YAW_BANDS:
                m = (data.terrain == terrain) & (data.speed == v) & (yaw >= lo) & (yaw < hi)
                if m.any():
                    rows.append(
                        {
                            "terrain": str(terrain),
                            "speed_mps": float(v),
                            "band_radps": [lo, hi if np.isfinite(hi) else None],
                            "windows": int(m.sum()),
                            "label_mean": float(data.y[m].mean()),
                            "label_p90": float(np.quantile(data.y[m], 0.9)),
                        }
                    )
    return rows


def latency_ms(est: StabilityEstimator, repeats: int = 50) -> float:
    """Median batch-1 ``predict`` time (ms)."""
    x = np.zeros((1, 8, 200), np.float32)
    est.predict(x)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        est.predict(x)
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


def markdown(results: dict, command: str) -> str:
    """The results page."""
    lines = [
        "# The shipped default estimator — world: default (16.7 ms exposure, potholed pavement); estimator: one "
        f"IMUNet on straight + curved trials, steering-compensated C3; command: `{command}`",
        "",
        f"stability-nav {__version__}. Training: {results['train']['windows']} windows "
        f"({results['train']['curved_windows']} from curved trials) of the straight grid ({results['runs']} runs per "
        f"terrain x speed) and the curved grid ({results['curved_runs']} runs of each of {len(CURVED_GRID)} paths), "
        f"grid seed 0; C3_max {results['c3_max']:.3f}; trained in {results['train']['seconds'] / 60:.0f} min. "
        "Tests: grid seed 1 (other terrain realisations), four curved paths (arcs at 0.25 and -0.5 rad/s, an S-curve, "
        "a slalom) once per cell on the four classes and "
        "on the terrain files gravel and rock (never trained on), and straight trials on the terrain files. Labels: "
        "the steering-compensated C3 / C3_max of the training set.",
        "",
    ]
    for name, title in (("test_curved", "Held-out curved trials"), ("test_straight", "Held-out straight trials")):
        lines += [
            f"## {title}",
            "",
            "| terrain | windows | model | Spearman | R^2 | MSE | label mean |",
            "|---|---:|---|---:|---:|---:|---:|",
        ]
        for terrain in results["after"][name]:
            for who in ("after", "before"):
                r = results[who][name][terrain]
                lines.append(
                    f"| {terrain} | {r['n']} | {'new default' if who == 'after' else 'previous default'} | "
                    f"{r['spearman']:.3f} | {r['r2']:.3f} | {r['mse']:.3g} | {r['label_mean']:.4f} |"
                )
        lines.append("")
    lines += [
        "## Mean yaw rate taken out of each curved test window",
        "",
        f"Shift = |prediction(window) - prediction(window with its mean gyro z removed)|; turning windows: |mean gyro "
        f"z| >= {TURNING_RADPS} rad/s. The label columns say how much the compensated label itself differs between "
        "turning and straight windows of the same test set.",
        "",
        "| terrain | model | shift median | shift p90 | turning windows | label median turning / straight | "
        "prediction median turning / straight |",
        "|---|---|---:|---:|---:|---|---|",
    ]
    for terrain in results["after"]["test_curved"]:
        if terrain == "all":
            continue
        for who in ("after", "before"):
            q = results[who]["test_curved"][terrain]
            lab = f"{_num(q['label_median_turning'])} / {_num(q['label_median_straight'])}"
            pr = f"{_num(q['pred_median_turning'])} / {_num(q['pred_median_straight'])}"
            name = "new default" if who == "after" else "previous default"
            lines.append(
                f"| {terrain} | {name} | {q['yaw_removal_shift_median']:.4f} | {q['yaw_removal_shift_p90']:.4f} | "
                f"{q['turning_windows']} | {lab} | {pr} |"
            )
    lines += [
        "",
        "## Ground truth by |yaw rate| band (training set)",
        "",
        "Every training window (straight and curved trials, grid seed 0), binned by |mean window gyro z|; label: "
        "compensated C3 / C3_max. The paper's Table I (straight grid, paper label) is "
        "`experiments/paper_reproduction/results.md`; both labels per band on curved trials: "
        "`experiments/turning/results.md`.",
        "",
        "| terrain | speed (m/s) | abs. yaw rate band (rad/s) | windows | label mean | label p90 |",
        "|---|---:|---|---:|---:|---:|",
    ]
    for r in results["yaw_bands"]:
        lo, hi = r["band_radps"]
        band = f"< {hi:g}" if lo == 0 else (f">= {lo:g}" if hi is None else f"{lo:g}-{hi:g}")
        lines.append(
            f"| {r['terrain']} | {r['speed_mps']:g} | {band} | {r['windows']} | {r['label_mean']:.4f} | "
            f"{r['label_p90']:.4f} |"
        )
    lines += _loto_lines(results.get("loto") or [], results["c3_max"])
    lines += [
        "",
        "## Size and speed",
        "",
        "| model | networks | checkpoint (MB) | batch-1 predict (ms, median) |",
        "|---|---:|---:|---:|",
    ]
    for who in ("after", "before"):
        s = results[f"{who}_size"]
        lines.append(
            f"| {'new default' if who == 'after' else 'previous default'} | {s['networks']} | {s['mb']:.1f} | "
            f"{s['latency_ms']:.2f} |"
        )
    lines += [
        "",
        "Latency measured in this run on this machine (load average "
        f"{results['load_average']}); `benchmarks/bench_inference.py` puts it against the FLOP floor.",
        "",
    ]
    return "\n".join(lines)


def _loto_lines(rows: list[dict], c3_max: float) -> list[str]:
    """The leave-one-terrain-out section: each fold's held-out straight and curved windows, beside the study's."""
    missing = [c for c in TERRAIN_CLASSES if c not in {r["held_out"] for r in rows}]
    lines = [
        "",
        "## Leave one terrain out",
        "",
        "Each fold trains the default's recipe (pretraining included, on the drives of the other classes only) on "
        "every "
        "training window, straight and curved, of the other three classes, and tests on the held-out class. Beside "
        "it, IMUNet of `experiments/generalisation` on the same straight trials (paper's C3, straight training trials "
        f"only, mean ± sd over its seeds). MSE in raw C3^2 (normalised MSE x C3_max^2; C3_max {c3_max:.2f} here, "
        f"{LOTO_REFERENCE_C3_MAX:g} there), so the two labels' scales do not enter; goal: at most "
        f"{LOTO_TOLERANCE:.2f} x the study's.",
        "",
        "| held-out class | straight windows | Spearman | R^2 | MSE (raw C3^2) | study MSE (raw C3^2) | ratio | goal | "
        "curved windows | curved Spearman | curved R^2 | training (min) |",
        "|---|---:|---:|---:|---:|---:|---:|---|---:|---:|---:|---:|",
    ]
    for r in rows:
        st, cu, ref = r["straight"], r["curved"], r.get("reference")
        ratio = st["mse_raw_c3"] / ref["mse_raw_c3"] if ref else None
        lines.append(
            f"| {r['held_out']} | {st['n']} | {_num(st['spearman'])} | {_num(st['r2'])} | {st['mse_raw_c3']:.3g} | "
            + (f"{ref['mse_raw_c3']:.3g} ± {ref['mse_raw_c3_sd']:.2g} | {ratio:.2f} | " if ref else "- | - | ")
            + ("met" if r.get("meets_goal") else "missed" if ref else "-")
            + f" | {cu['n']} | {_num(cu['spearman'])} | {_num(cu['r2'])} | {r['seconds'] / 60:.0f} |"
        )
    if missing:
        lines += ["", f"Folds not trained yet: {', '.join(missing)} (`--loto {','.join(missing)}`)."]
    return lines


def _num(x: float | None) -> str:
    return "-" if x is None else f"{x:.4f}"


def size_facts(path: Path) -> dict:
    est = StabilityEstimator.from_checkpoint(path)
    ckpt = load_checkpoint(path, expected_task="stability")
    members = getattr(ckpt, "members", None)
    return {
        "mb": path.stat().st_size / 1e6,
        "networks": len(members) if members else 1,
        "latency_ms": latency_ms(est),
    }


def card(results: dict) -> CardFacts:
    after = results["after"]
    rows = [
        f"| {t} | {r['n']} | {r['spearman']:.2f} | {r['r2']:.2f} | {r['mse']:.3g} |"
        for t, r in after["test_curved"].items()
        if t != "all"
    ]
    table = "\n".join(
        ["| test terrain (curved, seed 1) | windows | Spearman | R^2 | MSE |", "|---|---:|---:|---:|---:|", *rows]
    )
    t = results["train"]
    return CardFacts(
        model="One IMUNet (2024 layout, written afresh; noise block removed, k1 head conv, dropout 0.5, sigmoid "
        "output) mapping",
        c3_max=results["c3_max"],
        data=(
            "Simulated field trials only (MuJoCo): an AgileX Scout 2.0-like robot on all four terrain classes of "
            "`stability_nav.terrain` (pavement with potholes) at 0.5 / 1.0 / 1.5 m/s: the paper's straight drives "
            f"toward a 1 m ArUco marker ({results['runs']} runs per cell) and the curved grid "
            "(`stability_nav.envs.paths.CURVED_GRID`: arcs at 0.15-0.5 rad/s both ways, S-curves, slaloms, speed "
            f"steps; {results['curved_runs']} runs of each per cell, the board placed to stay in view). "
            "**Label: the steering-compensated C3** (`--c3 compensated`, "
            "`stability_nav.estimator.labels.compensation`): the marker-centre motion that the yaw rate below "
            "0.3 Hz explains is taken out before the circles are counted, so steady turning is not counted as "
            "shake; roll, pitch, bounce and the faster yaw stay in. Labels from the rendered 60 Hz frames through "
            f"`cv2.aruco`; velocity channels from the simulated 10 Hz GNSS. Trained on {t['windows']} windows "
            f"({t['curved_windows']} of them from curved trials; speed-balanced per terrain, 85/15 stratified split; "
            "`experiments/default_estimator/run.py`)."
        ),
        recipe=(
            "Recipe",
            "Pretrained on IMUNet's own task (mean body velocity from 6-channel IMU windows) on 3 free drives of "
            "60 s per terrain class (15 epochs), then fine-tuned on C3 with MSE, batch 32, Adam lr 0.0003, "
            f"{results['epochs']} epochs, the mean of the weights of epochs {results['average_from_epoch']}-"
            f"{results['epochs']} kept, each training "
            "window's left-right mirror image and a copy rolled circularly by 50-150 samples added "
            "(`TrainConfig(mirror=True, time_shift=True)`); at run time every channel is clamped to the 0.1-99.9 "
            "percentile range of the training windows (`experiments/generalisation/results.md` chose the recipe).",
        ),
        results=(
            "Held-out curved trials",
            "(`experiments/default_estimator/results.md`; grid seed 1, terrains gravel and rock never trained on; "
            "against the compensated label):\n\n" + table,
        ),
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--work", type=Path, default=REPO / "runs" / "default")
    ap.add_argument("--runs", type=int, default=28, help="straight runs per terrain x speed")
    ap.add_argument("--curved-runs", type=int, default=2, help="runs of each curved path per terrain x speed")
    ap.add_argument("--test-runs", type=int, default=1, help="straight test runs per terrain file x speed")
    ap.add_argument("--drives", type=int, default=3, help="pretraining drives per class")
    ap.add_argument("--epochs", type=int, default=12)
    ap.add_argument("--average-from-epoch", type=int, default=7, help="keep the mean of the weights from this epoch")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--before", type=Path, default=None, help="estimator to compare with (default: the shipped one)")
    ap.add_argument("--out", type=Path, default=HERE)
    ap.add_argument("--install-default", action="store_true", help="ship the network as the package's default")
    ap.add_argument(
        "--loto",
        type=_loto_folds,
        default=[],
        help="leave-one-terrain-out folds to train (held-out classes, comma-separated); folds already in "
        "--work/loto are reported too",
    )
    args = ap.parse_args(argv)
    before = args.before or default_weights_path()
    if not before.is_file():
        raise SystemExit(f"ERROR: --before {before} is not a file; pass an estimator checkpoint.")
    before_copy = args.work / "before.pt"
    args.work.mkdir(parents=True, exist_ok=True)
    if not before_copy.is_file():  # keep the previous default: --install-default replaces the shipped file
        before_copy.write_bytes(before.read_bytes())
    t0 = time.time()
    bags = stage_simulate(args)
    train, tests = stage_dataset(args, bags)
    pretrained = stage_pretrain(args)
    ckpt, summary = stage_train(args, train, tests["test_curved"], pretrained)
    done = [c for c in TERRAIN_CLASSES if (args.work / "loto" / f"{c}.pt").is_file()]
    folds = [c for c in TERRAIN_CLASSES if c in args.loto or c in done]
    loto = [stage_loto(args, train, c) for c in folds]
    results = {
        "runs": args.runs,
        "curved_runs": args.curved_runs,
        "epochs": args.epochs,
        "average_from_epoch": args.average_from_epoch,
        "c3_max": float(train.c3_max),
        "train": summary,
        "yaw_bands": yaw_bands(train),
        "after": evaluate(StabilityEstimator.from_checkpoint(ckpt), tests),
        "before": evaluate(StabilityEstimator.from_checkpoint(before_copy), tests),
        "after_size": size_facts(ckpt),
        "before_size": size_facts(before_copy),
        "loto": loto,
        "load_average": ", ".join(f"{x:.1f}" for x in os.getloadavg()),
        "wall_s": time.time() - t0,
    }
    command = "MUJOCO_GL=egl python experiments/default_estimator/run.py" + (
        " --install-default" if args.install_default else ""
    )
    command += f" --loto {','.join(folds)}" if folds else ""
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(json.dumps(to_jsonable(results), indent=1) + "\n")
    (args.out / "results.md").write_text(markdown(results, command))
    log(f"wrote {args.out / 'results.md'}")
    if args.install_default:
        log(f"shipped {ship_default(ckpt, card(results))}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
