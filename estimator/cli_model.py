"""``stability-nav train`` and ``stability-nav evaluate``: the estimator on the leave-one-terrain-out protocol."""

from __future__ import annotations

import importlib.resources
import json
from pathlib import Path
from typing import Annotated

import typer
from stability_nav.estimator import protocol
from stability_nav.estimator.checkpoint import save_checkpoint
from stability_nav.estimator.labels.dataset import load_dataset
from stability_nav.estimator.metrics import format_markdown
from stability_nav.estimator.models import ARCHITECTURES
from stability_nav.estimator.runtime import DEFAULT_WEIGHTS, StabilityEstimator
from stability_nav.estimator.train import TrainConfig

from stability_nav.errors import ConfigError, DatasetError
from stability_nav.io.atomic import atomic_open


def _init_source(init: str):
    """``default`` (the shipped estimator), ``none`` (from scratch) or a checkpoint path."""
    if init == "none":
        return None
    if init == "default":
        ref = importlib.resources.files("stability_nav.estimator").joinpath(DEFAULT_WEIGHTS)
        if not ref.is_file():
            raise ConfigError("--init default: the package ships no default weights; pass --init none or a checkpoint.")
        return str(ref)
    if not Path(init).is_file():
        raise ConfigError(f"--init {init!r}: no such checkpoint; use 'default', 'none' or a checkpoint path.")
    return init


def train(
    dataset: Annotated[Path, typer.Argument(help="Dataset .npz from `stability-nav dataset`.")],
    out: Annotated[Path, typer.Option(help="Checkpoint to write (.pt).")],
    test_terrain: Annotated[str, typer.Option(help="Terrain held out of training (the paper: grass).")] = "grass",
    init: Annotated[
        str, typer.Option(help="'default' (shipped weights), 'none' (scratch) or a checkpoint.")
    ] = "default",
    epochs: Annotated[int, typer.Option(min=1)] = 100,
    batch_size: Annotated[int, typer.Option(min=1)] = 32,
    lr: Annotated[float, typer.Option()] = 1e-4,
    seed: Annotated[int, typer.Option()] = 0,
    threads: Annotated[int | None, typer.Option(min=1, help="torch CPU threads.")] = None,
    balance: Annotated[bool, typer.Option(help="Balance speed levels within each terrain.")] = True,
    no_velocity: Annotated[bool, typer.Option("--no-velocity", help="Ablation: zero the vx, vy channels.")] = False,
    arch: Annotated[
        str, typer.Option(help="Architecture with --init none: imunet, imunet2022 or resnet1d.")
    ] = "imunet",
) -> None:
    """Train the stability estimator on every terrain except --test-terrain (paper settings by default)."""
    data = load_dataset(dataset)
    if arch not in ARCHITECTURES:
        raise ConfigError(f"Unknown --arch {arch!r}; choose one of {', '.join(ARCHITECTURES)}.")
    cfg = protocol.ProtocolConfig(
        test_terrain=test_terrain,
        balance=balance,
        seed=seed,
        train=TrainConfig(epochs=epochs, batch_size=batch_size, lr=lr, seed=seed, num_threads=threads),
    )
    parts = protocol.split(data, cfg)
    print(
        f"train {len(parts.train)} / validation {len(parts.val)} dataframes from "
        f"{', '.join(sorted(set(parts.train.terrain)))}; held out: {test_terrain} ({len(parts.test)})"
    )
    res = protocol.train_estimator(parts, cfg, _init_source(init), zero_velocity=no_velocity, arch=arch, progress=True)
    ckpt = res.to_checkpoint(
        c3_max=data.c3_max,
        training_data={
            "dataset": str(dataset),
            "train_terrains": sorted(set(parts.train.terrain)),
            "test_terrain": test_terrain,
            "init": init,
            "arch": res.model.arch,
            "zero_velocity": no_velocity,
            "balance": parts.balance_summary,
        },
    )
    save_checkpoint(out, ckpt)
    print(
        f"best validation MSE {res.best_val_loss:.5f} at epoch {res.best_epoch + 1}/{len(res.val_losses)} "
        f"({res.seconds:.0f} s) -> {out}"
    )


def evaluate(
    model: Annotated[Path, typer.Argument(help="Checkpoint from `stability-nav train`.")],
    dataset: Annotated[Path, typer.Argument(help="Dataset .npz.")],
    out: Annotated[Path, typer.Option(help="Folder for metrics.json, metrics.md and the figures.")],
    terrain: Annotated[str, typer.Option(help="Terrain to evaluate on (unseen in training).")] = "grass",
    baselines: Annotated[bool, typer.Option(help="Also fit and score the baselines on the other terrains.")] = True,
    seed: Annotated[int, typer.Option()] = 0,
) -> None:
    """Score a checkpoint on one terrain's dataframes, beside the baselines, and draw the paper's figures."""
    est = StabilityEstimator.from_checkpoint(model)
    data = load_dataset(dataset)
    if est.c3_max is not None and float(data.c3.max()) > est.c3_max * (1 + 1e-9):
        raise DatasetError(
            f"Dataset {str(dataset)!r} has C3 up to {float(data.c3.max()):.4g}, above the model's C3_max "
            f"{est.c3_max:.4g}: its labels do not fit the model's [0, 1] scale; train a model that saw such data."
        )
    if est.c3_max is not None and abs(est.c3_max - data.c3_max) > 1e-9 * max(1.0, data.c3_max):
        print(f"note: relabelling the dataset with the model's C3_max {est.c3_max:.4f} (dataset: {data.c3_max:.4f})")
        data = data.with_c3_max(est.c3_max)
    parts = protocol.split(data, protocol.ProtocolConfig(test_terrain=terrain, seed=seed))
    preds = {"model": est.predict(parts.test.X)}  # the checkpoint's input transform is applied inside
    if baselines:
        preds.update({k: m.predict(parts.test.X) for k, m in protocol.fit_baselines(parts, seed).items()})
    ev = protocol.evaluate(preds, parts.test)
    out.mkdir(parents=True, exist_ok=True)
    rows = [
        {"model": k, **{m: v[m] for m in ("n", "mse", "mae", "r2", "spearman", "bias")}}
        for k, v in ev["metrics"].items()
    ]
    per = [
        {k: r[k] for k in ("terrain", "speed", "n", "mse", "mae", "mean_true", "mean_pred")}
        for r in ev["per_group"]["model"]
    ]
    text = (
        f"# {model.name} on {terrain}\n\n{format_markdown(rows)}\n\n## Per terrain x speed\n\n{format_markdown(per)}\n"
    )
    _write_text(out / "metrics.md", text)
    _write_text(out / "metrics.json", json.dumps({"terrain": terrain, **ev}, indent=2, default=float))
    protocol.plot_errors(parts.test.y, preds["model"], out / "prediction_errors.png")
    protocol.plot_predictions(parts.test.y, preds["model"], parts.test.speed, out / "predictions.png")
    print(text)


def _write_text(path: Path, text: str) -> None:
    with atomic_open(path, "w") as fh:
        fh.write(text)


def register(app: typer.Typer) -> None:
    app.command("train")(train)
    app.command("evaluate")(evaluate)


__all__ = ["evaluate", "register", "train"]
