"""Reproduce the paper's study end to end with one command and a seed.

    python experiments/paper_reproduction/run.py --seed 0 [--runs 28] [--epochs 100] [--jobs 2]

Stages (each prints what it did):
1. simulate the 4 terrains x 3 speeds grid (``--runs`` trials per cell) as ROS 2 bags;
2. label them with C3 and build the dataset (Table I, against the paper's too; ground-truth figure);
3. pretrain IMUNet on its own task (velocity regression) on free drives over the *training* terrains only;
4. fine-tune on C3 (train on pavement, dirt, dirt_rocks; test on unseen grass): IMUNet, IMUNet without
   pretraining, IMUNet without the velocity channels; fit the baselines on the same split;
5. evaluate on grass: MSE, MAE, R^2, Spearman overall and per terrain x speed; the paper's two figures;
   ``results.json``, ``results.md``; with ``--install-default`` the IMUNet checkpoint becomes the package's
   shipped default estimator (``estimator/weights/default.pt``).

Intermediate data (bags, dataset, checkpoints, the Table I pieces of the page) goes to ``--work``; results to this
folder (``results.md``, whose first line names the world, the estimator and the command). The pretraining and
each fine-tuned variant keep a record of what they were made from beside their checkpoint
(``<checkpoint>.key.json``: settings, the split's content digests, the pretraining's bytes, library versions); a
later run whose inputs are the same reuses them, so a reproduction stopped part-way resumes (``--retrain``
trains everything again).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

from stability_nav import __version__
from stability_nav.envs.drives import DriveConfig, run_drive
from stability_nav.envs.trial import PAPER_SPEEDS_MPS
from stability_nav.envs.trial_bags import GridSpec, simulate_grid
from stability_nav.estimator import protocol
from stability_nav.estimator.checkpoint import save_checkpoint
from stability_nav.estimator.labels.build import build_dataset
from stability_nav.estimator.labels.dataset import Dataset, save_dataset
from stability_nav.estimator.labels.paper_table1 import compare
from stability_nav.estimator.labels.stats import format_table1, plot_ground_truth, table1
from stability_nav.estimator.labels.windows import WindowConfig, make_windows
from stability_nav.estimator.regression_metrics import regression_metrics
from stability_nav.estimator.runtime import StabilityEstimator
from stability_nav.estimator.shipping import CardFacts, ship_default
from stability_nav.estimator.train import TrainConfig, pretrain_velocity
from stability_nav.parallel import run_tasks
from stability_nav.provenance import (
    file_sha256,
    pin_warning,
    read_record,
    record_path,
    software_versions,
    write_record,
)
from stability_nav.robot import LABEL_CAMERA_EXPOSURE_S
from stability_nav.terrain import TERRAIN_CLASSES

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
PAPER_MSE = 0.0074


def log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


def stage_simulate(args, work: Path) -> list[Path]:
    """The grid's bags, in grid order (terrain, speed, run) whether simulated now or reused."""
    bags = work / "bags"
    grid = GridSpec(
        terrains=list(TERRAIN_CLASSES.values()), speeds_mps=PAPER_SPEEDS_MPS, runs=args.runs, seed=args.seed
    )
    t0, recorded = time.time(), []
    # --reuse keeps every bag recorded from the grid's very trial (same settings and MuJoCo version) and records
    # the rest (a grid stopped part-way or grown by --runs); without it the folder is simulated afresh.
    results = simulate_grid(
        grid, bags, overwrite=not args.reuse, resume=args.reuse, jobs=args.jobs, progress=recorded.append
    )
    kept = f", {len(results) - len(recorded)} reused" if args.reuse else ""
    log(f"simulate: {len(recorded)} trials recorded in {time.time() - t0:.0f} s{kept} -> {bags}")
    return [p for p, _ in results]


def stage_dataset(args, work: Path, bags: list[Path]) -> Dataset:
    t0 = time.time()
    # Not balanced here: the protocol balances the training terrains (the test terrain keeps every window).
    # Bags in name order, as `stability-nav dataset BAGS_FOLDER` takes them: both give the same dataset, bit for bit
    # (content digest), so a study trained on the command's dataset is reused by this one.
    bags = sorted(bags, key=lambda p: p.name)
    data, _ = build_dataset(bags, jobs=args.jobs, config={"inputs": [str(p) for p in bags], "balance": False})
    save_dataset(data, work / "dataset.npz")
    rows = table1(data)
    (work / "table1.md").write_text(format_table1(rows, "markdown", test_terrains=(args.test_terrain,)) + "\n")
    (work / "table1_vs_paper.md").write_text(compare(data, title="## Table I against the paper"))
    plot_ground_truth(data, HERE / "ground_truth_per_terrain.png")
    log(f"dataset: {len(data)} windows, C3_max {data.c3_max:.3f}, in {time.time() - t0:.0f} s")
    print(format_table1(rows, "text", test_terrains=(args.test_terrain,)))
    return data


def _drive(cfg: DriveConfig) -> tuple[np.ndarray, np.ndarray]:
    """IMU windows (N, 6, 200) and their mean body (vx, vy) (N, 2) from odometry, cut as bags are cut."""
    w = make_windows(run_drive(cfg).recording(), WindowConfig(stride=50), velocity_source="odom")
    return w.X[:, :6], w.X[:, 6:].mean(axis=2)


#: What a cached stage's result depends on besides its own settings: the numeric libraries (and, for drives, the
#: physics engine).
_KEY_SOFTWARE = ("mujoco", "torch", "numpy")


def _jsonable(obj) -> object:
    """``obj`` (a dataclass or a dict of them) as plain JSON values, for cache keys."""
    return json.loads(json.dumps(asdict(obj) if hasattr(obj, "__dataclass_fields__") else obj, default=str))


@dataclass(frozen=True)
class PretrainSummary:
    """What the results keep of the velocity pretraining (fresh or reused)."""

    best_val_loss: float
    best_epoch: int
    epochs: int
    n_windows: int
    seconds: float
    reused: bool = False


def stage_pretrain(args, work: Path) -> tuple[Path, PretrainSummary]:
    """Velocity pretraining on free drives over the training terrains; (checkpoint path, summary). A checkpoint in
    ``work`` made with the same drives, settings and libraries is reused (``--retrain``: train again)."""
    terrains = [t for n, t in TERRAIN_CLASSES.items() if n != args.test_terrain]
    drives = [
        DriveConfig(terrain=t, duration_s=args.drive_s, seed=args.seed, run=r)
        for t in terrains
        for r in range(args.drives)
    ]
    cfg = TrainConfig(epochs=args.pretrain_epochs, seed=args.seed, num_threads=args.threads)
    path = work / "pretrained_velocity.pt"
    key = {
        "drives": [_jsonable(d) for d in drives],
        "train": _jsonable(cfg),
        "software": software_versions(_KEY_SOFTWARE),
    }
    if not args.retrain and (rec := read_record(record_path(path), key, [path])) is not None:
        summary = PretrainSummary(**{**rec["summary"], "reused": True})
        log(
            f"pretrain: reusing {path} (best val MSE {summary.best_val_loss:.4f} (m/s)^2, "
            f"trained in {summary.seconds:.0f} s)"
        )
        return path, summary
    t0 = time.time()
    results = run_tasks(_drive, drives, jobs=args.jobs, desc="pretrain drives", unit="drive", catch=())
    parts = [r.value for r in results]
    X6 = np.concatenate([p[0] for p in parts])
    v = np.concatenate([p[1] for p in parts])
    log(
        f"pretrain: {len(drives)} drives on {[t.name for t in terrains]} -> {len(X6)} windows "
        f"in {time.time() - t0:.0f} s"
    )
    result = pretrain_velocity(X6, v, cfg, progress=True)
    save_checkpoint(
        path,
        result.to_checkpoint(
            task="velocity",
            training_data={"drives": len(drives), "terrains": [t.name for t in terrains], "windows": int(len(X6))},
        ),
    )
    summary = PretrainSummary(
        best_val_loss=float(result.best_val_loss),
        best_epoch=int(result.best_epoch),
        epochs=len(result.val_losses),
        n_windows=int(result.n_train + result.n_val),
        seconds=float(result.seconds),
    )
    write_record(record_path(path), key, summary={k: v for k, v in asdict(summary).items() if k != "reused"})
    log(
        f"pretrain: best val MSE {result.best_val_loss:.4f} (m/s)^2 at epoch {result.best_epoch + 1}, "
        f"{result.seconds:.0f} s"
    )
    return path, summary


VARIANTS = {
    "imunet": {"pretrained": True, "zero_velocity": False},
    "imunet_no_pretrain": {"pretrained": False, "zero_velocity": False},
    "imunet_no_velocity": {"pretrained": True, "zero_velocity": True},
}


@dataclass(frozen=True)
class VariantTask:
    """One IMUNet variant to fine-tune (picklable: ``stage_train`` runs these on ``--jobs`` processes)."""

    name: str
    parts: protocol.Split
    pcfg: protocol.ProtocolConfig
    pretrained: Path | None  # the velocity-pretraining checkpoint (used where VARIANTS[name] says so)
    c3_max: float
    out: Path  # checkpoint written here
    progress: bool
    retrain: bool = False


def variant_key(task: VariantTask) -> dict:
    """What a variant's network depends on: its settings, the split's content (windows and labels), C3_max, the
    bytes of the pretraining it starts from, and the numeric libraries."""
    variant = VARIANTS[task.name]
    return {
        "variant": task.name,
        **variant,
        "protocol": _jsonable(task.pcfg),
        "split": {k: getattr(task.parts, k).content_digest() for k in ("train", "val", "test")},
        "c3_max": float(task.c3_max),
        "pretrained_sha256": file_sha256(task.pretrained) if variant["pretrained"] and task.pretrained else None,
        "software": software_versions(_KEY_SOFTWARE),
    }


def train_variant(task: VariantTask) -> tuple[np.ndarray, np.ndarray, dict, str]:
    """Fine-tune one variant, save its checkpoint; returns (test predictions (N,), validation predictions, timing
    row, log line). A checkpoint at ``task.out`` made from this very :func:`variant_key` is scored instead of
    trained again (a reproduction stopped part-way resumes)."""
    parts, variant = task.parts, VARIANTS[task.name]
    key = variant_key(task)
    if not task.retrain and (rec := read_record(record_path(task.out), key, [task.out])) is not None:
        est = StabilityEstimator.from_checkpoint(task.out)
        timing = {**rec["timing"], "reused": True}
        line = f"train {task.name}: reusing {task.out} (trained in {timing['seconds']:.0f} s)"
        return est.predict(parts.test.X), est.predict(parts.val.X), timing, line
    pretrained = task.pretrained if variant["pretrained"] else None
    res = protocol.train_estimator(
        parts, task.pcfg, pretrained, zero_velocity=variant["zero_velocity"], progress=task.progress
    )
    info = {"train_terrains": sorted(set(parts.train.terrain)), "variant": task.name, **variant}
    save_checkpoint(task.out, res.to_checkpoint(c3_max=task.c3_max, training_data=info))
    est = StabilityEstimator.from_checkpoint(task.out)  # the input transform is applied inside
    timing = {
        "seconds": res.seconds,
        "epochs": len(res.val_losses),
        "best_epoch": res.best_epoch + 1,
        "seconds_per_epoch": res.seconds / max(1, len(res.val_losses)),
    }
    write_record(record_path(task.out), key, timing=timing)
    line = f"train {task.name}: best val MSE {res.best_val_loss:.5f} at epoch {res.best_epoch + 1}, {res.seconds:.0f} s"
    return est.predict(parts.test.X), est.predict(parts.val.X), timing, line


def stage_train(args, work: Path, parts: protocol.Split, pcfg: protocol.ProtocolConfig, pretrained, c3_max):
    """The three variants of ``VARIANTS``, on ``args.jobs`` processes (one torch thread each unless
    ``--threads``); returns (test predictions, validation predictions, timings), keyed by variant."""
    jobs = min(args.jobs, len(VARIANTS))
    if jobs > 1 and args.threads is None:
        pcfg = replace(pcfg, train=replace(pcfg.train, num_threads=1))
    tasks = [
        VariantTask(name, parts, pcfg, pretrained, c3_max, work / f"{name}.pt", jobs <= 1, args.retrain)
        for name in VARIANTS
    ]
    t0 = time.time()
    results = run_tasks(
        train_variant, tasks, jobs=jobs, desc="fine-tuning", unit="model", label=lambda t: t.name, catch=()
    )
    preds, val_preds, timings = {}, {}, {}
    for task, r in zip(tasks, results, strict=True):
        preds[task.name], val_preds[task.name], timings[task.name], line = r.value
        log(line)
    log(f"train: {len(tasks)} models on {jobs} process(es) in {time.time() - t0:.0f} s")
    return preds, val_preds, timings


def write_results(args, data: Dataset, parts, preds, val_preds, timings, pretrain_res) -> dict:
    ev = protocol.evaluate(preds, parts.test)
    out = {
        "test_terrain": args.test_terrain,
        "n_test": ev["n_test"],
        "n_train": len(parts.train),
        "n_val": len(parts.val),
        "paper_mse": PAPER_MSE,
        "mse": {k: m["mse"] for k, m in ev["metrics"].items()},
        "metrics": ev["metrics"],
        "per_group": ev["per_group"],
        "validation": {k: regression_metrics(parts.val.y, p) for k, p in val_preds.items()},
        "c3_max": data.c3_max,
        "timings": timings,
        "pretrain": {
            "best_val_mse": pretrain_res.best_val_loss,
            "epochs": pretrain_res.epochs,
            "n_windows": pretrain_res.n_windows,
            "reused": pretrain_res.reused,
        },
        "config": {k: v for k, v in vars(args).items() if k not in ("work",)},
        "package_version": __version__,
        "software": software_versions(),
        "balance": parts.balance_summary,
    }
    (HERE / "results.json").write_text(json.dumps(out, indent=2, default=float) + "\n")
    protocol.plot_errors(
        parts.test.y,
        preds["imunet"],
        HERE / "prediction_errors.png",
        title=f"IMUNet errors on unseen {args.test_terrain}",
    )
    protocol.plot_predictions(
        parts.test.y,
        preds["imunet"],
        parts.test.speed,
        HERE / "predictions.png",
        title=f"IMUNet on unseen {args.test_terrain}",
    )
    tables = [(args.work / name).read_text() for name in ("table1.md", "table1_vs_paper.md")]
    (HERE / "results.md").write_text(results_markdown(out, *tables, command=command_line(args)))
    return out


def world_text() -> str:
    """The simulated world the grid is recorded in: the package's default camera exposure and pavement."""
    pits = TERRAIN_CLASSES["pavement"].potholes.density_per_m2 > 0
    exposure = f"{LABEL_CAMERA_EXPOSURE_S * 1e3:.1f} ms exposure" if LABEL_CAMERA_EXPOSURE_S else "sharp frames"
    return f"default ({exposure}, {'potholed' if pits else 'plain'} pavement)"


def command_line(args) -> str:
    """The command that made the results: the grid's seed and size, and the options off their defaults."""
    defaults = {"epochs": 100, "pretrain_epochs": 30, "drives": 4, "drive_s": 60.0, "test_terrain": "grass"}
    shown = f"--seed {args.seed} --runs {args.runs}"
    shown += "".join(
        f" --{k.replace('_', '-')} {getattr(args, k):g}"
        if isinstance(v, float)
        else f" --{k.replace('_', '-')} {getattr(args, k)}"
        for k, v in defaults.items()
        if getattr(args, k) != v
    )
    work = Path(args.work).resolve()
    if work != (REPO / "runs" / "paper_reproduction").resolve():
        shown += f" --work {work.relative_to(REPO) if work.is_relative_to(REPO) else work}"
    shown += " --reuse" if args.reuse else ""
    return f"python experiments/paper_reproduction/run.py {shown} --jobs {args.jobs}"


#: What the page says about the world besides the numbers (the camera's exposure, the potholes, C3_max).
WORLD_NOTES = """\
## The world

- The label camera exposes each frame for 16.7 ms, one frame period at 60 Hz, the longest a RealSense D455's
  colour sensor (OV9782, global shutter) takes (`LABEL_CAMERA_EXPOSURE_S`); frames are blurred by the camera's
  rotation while the shutter is open. The paper does not give its exposure. With sharp frames the marker stayed
  in the most violent frames, one window set a C3_max of 149.6, and every rough cell sat at 0.40-0.46x of the
  paper's (0 of 8 cells at 1.0 / 1.5 m/s within 2x).
- Pavement (ISO 8608 class B) has medium potholes (ASTM D6433: 2.5-5 cm deep, 0.2-0.75 m across), 0.03 per m^2:
  plain class B and jointed slabs keep every pavement window at C3 = 0. No density fits both pavement cells: from
  1.0 to 1.5 m/s a pothole's C3 grows 1.4-3.5x, the paper's pavement 12.6x, and the paper's pavement means are a
  few rare events (1.2 and 2.9 standard errors from 0).
- The roughness ends at ISO 8608's fit range (wavelengths >= 0.35 m, `TerrainSpec.roughness_max_cpm` 2.83
  cycles/m; a tyre envelops shorter ones). Over the whole band to the 5 cm grid's limit the robot shook at
  walking speed and C3 grew 3x from 0.5 to 1.5 m/s instead of the paper's 10-145x.
- C3_max is set by the tallest rocks (9-12 cm) that the grid's trials meet at 1.5 m/s: whole-body pitch swings
  as the front and then the rear wheels climb a rock, not impacts (the rock model is resolved: on 2.5 cm cells the
  tail keeps its shape). The largest of n windows grows with n, so a grid several times the paper's size has
  smaller normalised means for the same world; `paper_sized_means` compares like with like.

The pages of earlier worlds (sharp frames; roughness over the whole band; 7- and 14-run grids) and the terrain
calibration probes are in git at commit 28fa881 (`experiments/paper_reproduction/`).
"""


def results_markdown(r: dict, table1_md: str = "", vs_paper_md: str = "", command: str | None = None) -> str:
    """``results.md``: its first line names the world, the estimator and ``command``; then the models on the unseen
    terrain, Table I (``table1_md``) and Table I against the paper's (``vs_paper_md``)."""
    from stability_nav.estimator.regression_metrics import format_markdown

    rows = [
        {"model": k, **{m: v[m] for m in ("mse", "mae", "r2", "spearman", "bias")}} for k, v in r["metrics"].items()
    ]
    rows.append(
        {
            "model": "paper (real data, IMUNet)",
            "mse": r["paper_mse"],
            "mae": float("nan"),
            "r2": float("nan"),
            "spearman": float("nan"),
            "bias": float("nan"),
        }
    )
    per = [
        {k: row[k] for k in ("terrain", "speed", "n", "mse", "mae", "mean_true", "mean_pred")}
        for row in r["per_group"]["imunet"]
    ]
    val_rows = [
        {"model": k, **{m: v[m] for m in ("n", "mse", "mae", "r2", "spearman")}}
        for k, v in r.get("validation", {}).items()
    ]
    c = r["config"]
    command = command or f"python experiments/paper_reproduction/run.py --seed {c['seed']} --runs {c['runs']}"
    return "\n".join(
        [
            f"# Paper reproduction — world: {world_text()}; estimator: IMUNet, paper recipe; command: `{command}`",
            "",
            f"`python experiments/paper_reproduction/run.py --seed {c['seed']} --runs {c['runs']} "
            f"--epochs {c['epochs']} "
            f"--pretrain-epochs {c['pretrain_epochs']} --drives {c['drives']}` (stability-nav {r['package_version']}).",
            "",
            f"Train: pavement, dirt, dirt_rocks ({r['n_train']} train + {r['n_val']} validation windows, "
            "speed-balanced); "
            f"test: unseen **{r['test_terrain']}**, all speeds ({r['n_test']} windows). C3_max = {r['c3_max']:.3f}.",
            "",
            "IMUNet here is trained with the paper's recipe (Adam 1e-4, no augmentation). The shipped default uses the "
            "recipe of `experiments/generalisation/` (mirror and time-shift augmentation, lr 3e-4), where every "
            "terrain is held out in turn with 3 seeds (`results.md` there).",
            "",
            "## Models on the unseen terrain",
            "",
            format_markdown(rows),
            "",
            "## Models on the seen terrains (validation split of pavement, dirt, dirt_rocks)",
            "",
            format_markdown(val_rows),
            "",
            "## IMUNet per terrain x speed",
            "",
            format_markdown(per),
            "",
            "## Ground truth (Table I)",
            "",
            table1_md,
            "",
            "Figures: `ground_truth_per_terrain.png`, `prediction_errors.png`, `predictions.png`.",
            "",
            vs_paper_md,
            WORLD_NOTES,
        ]
    )


def install_default(work: Path, out: dict) -> None:
    dst = ship_default(work / "imunet.pt", model_card(out))
    log(f"installed {work / 'imunet.pt'} as the default estimator: {dst} (+ MODEL_CARD.md)")


def model_card(r: dict) -> CardFacts:
    """The shipped estimator's model card, from the run's results."""
    m, c = r["metrics"]["imunet"], r["config"]
    ablations = ", ".join(f"{k} {v:.4f}" for k, v in r["mse"].items() if k.startswith("imunet_"))
    base = ", ".join(f"{k} {v:.4f}" for k, v in r["mse"].items() if not k.startswith("imunet"))
    better = [k for k, v in r["mse"].items() if not k.startswith("imunet") and v < m["mse"]]
    verdict = f"lower MSE than this model: {', '.join(better)}" if better else "this model has the lowest MSE"
    model = (
        "IMUNet (2024 layout, written afresh; noise block removed, k1 head conv, dropout 0.5, sigmoid\noutput) mapping"
    )
    data = f"""Simulated field trials only (stability-nav {r["package_version"]}, MuJoCo): an AgileX Scout 2.0-like
robot driving straight at 0.5 / 1.0 / 1.5 m/s toward a 1 m ArUco marker on four terrain classes; {c["runs"]}
trials per terrain x speed, seed {c["seed"]}. Labels from the camera frames with the paper's Algorithm 1; velocity
channels from the simulated 10 Hz RTK-like GNSS. Trained on pavement, dirt and dirt_rocks ({r["n_train"]} train +
{r["n_val"]} validation windows, balanced per speed, stratified split); grass held out."""
    protocol_text = f"""Pretrained on IMUNet's own task (mean body velocity from 6-channel IMU windows) on {c["drives"]}
free drives per training terrain ({r["pretrain"]["n_windows"]} windows, {r["pretrain"]["epochs"]} epochs; IMUNet's
published weights cannot be obtained), then fine-tuned with the paper's settings: {c["epochs"]} epochs, batch 32,
Adam 1e-4, MSE, best-validation checkpoint."""
    metrics = f"""({r["n_test"]} windows, all speeds): MSE {m["mse"]:.4f} (the paper reports 0.0074
on its real data), MAE {m["mae"]:.4f}, R^2 {m["r2"]:.3f}, Spearman {m["spearman"]:.3f}, bias {m["bias"]:+.4f}.
Ablations (MSE): {ablations}. Baselines on the same split (MSE): {base}; {verdict}. Full tables:
`experiments/paper_reproduction/results.md`; every terrain held out in turn, and terrain files never trained on,
with 3 seeds: `experiments/generalisation/results.md`."""
    return CardFacts(model, r["c3_max"], data, ("Protocol", protocol_text), ("Metrics on unseen grass", metrics))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--runs", type=int, default=28, help="trials per terrain x speed cell (7: a paper-sized dataset; 28: 4x that)"
    )
    ap.add_argument("--epochs", type=int, default=100, help="fine-tuning epochs (paper: 100)")
    ap.add_argument("--pretrain-epochs", type=int, default=30)
    ap.add_argument("--drives", type=int, default=4, help="pretraining drives per training terrain")
    ap.add_argument("--drive-s", type=float, default=60.0, help="duration of each pretraining drive (s)")
    ap.add_argument("--test-terrain", default="grass")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--threads", type=int, default=None, help="torch threads for training")
    ap.add_argument("--work", type=Path, default=REPO / "runs" / "paper_reproduction")
    ap.add_argument(
        "--reuse", action="store_true", help="keep the bags in --work recorded from the grid's trials, record the rest"
    )
    ap.add_argument("--install-default", action="store_true", help="ship the IMUNet checkpoint as the default")
    ap.add_argument(
        "--retrain",
        action="store_true",
        help="train the pretraining and every variant again, even where --work holds one made from the same inputs",
    )
    ap.add_argument(
        "--stop-after", choices=("simulate", "dataset"), default=None, help="stop after this stage (e.g. to grow data)"
    )
    args = ap.parse_args(argv)
    if warning := pin_warning(REPO / "constraints.txt"):
        print(warning, file=sys.stderr)
    args.work.mkdir(parents=True, exist_ok=True)
    bags = stage_simulate(args, args.work)
    if args.stop_after == "simulate":
        return 0
    data = stage_dataset(args, args.work, bags)
    if args.stop_after == "dataset":
        return 0
    pretrained, pretrain_res = stage_pretrain(args, args.work)
    pcfg = protocol.ProtocolConfig(
        test_terrain=args.test_terrain,
        seed=args.seed,
        train=TrainConfig(epochs=args.epochs, seed=args.seed, num_threads=args.threads),
    )
    parts = protocol.split(data, pcfg)
    log(
        f"split: {len(parts.train)} train, {len(parts.val)} val, {len(parts.test)} test; "
        f"balance:\n{parts.balance_summary}"
    )
    preds, val_preds, timings = stage_train(args, args.work, parts, pcfg, pretrained, data.c3_max)
    for name, model in protocol.fit_baselines(parts, args.seed).items():
        preds[name], val_preds[name] = model.predict(parts.test.X), model.predict(parts.val.X)
    out = write_results(args, data, parts, preds, val_preds, timings, pretrain_res)
    print((HERE / "results.md").read_text())
    if args.install_default:
        install_default(args.work, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
