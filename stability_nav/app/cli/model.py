"""``stability-nav train`` and ``evaluate``: thin commands over :mod:`stability_nav.estimator.protocol`."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from stability_nav.app.cli.options import ranged
from stability_nav.errors import ConfigError
from stability_nav.io.outputs import final_path, writes_output


def init_source(init: str) -> str | None:
    """``default`` (the shipped estimator), ``none`` (from scratch) or a checkpoint path -> path or None."""
    from stability_nav.errors import ModelError
    from stability_nav.estimator.runtime import default_weights_path

    if init == "none":
        return None
    if init == "default":
        try:
            return str(default_weights_path())
        except ModelError as err:
            raise ConfigError(
                "--init default: the package ships no default weights; pass --init none or a checkpoint."
            ) from err
    if not Path(init).is_file():
        raise ConfigError(f"--init {init!r}: no such checkpoint; use 'default', 'none' or a checkpoint path.")
    return init


#: What ``evaluate`` writes into its ``--out`` folder (earlier results: refused without ``--overwrite``).
EVALUATION_FILES: tuple[str, ...] = ("metrics.md", "metrics.json", "prediction_errors.png", "predictions.png")


@writes_output("file")
def train(
    dataset: Annotated[Path, typer.Argument(help="Dataset .npz from `stability-nav dataset`.")],
    out: Annotated[Path, typer.Option(help="Checkpoint to write (.pt).")],
    test_terrain: Annotated[str, typer.Option(help="Terrain held out of training (the paper: grass).")] = "grass",
    init: Annotated[
        str, typer.Option(help="'default' (shipped weights), 'none' (scratch) or a checkpoint.")
    ] = "default",
    epochs: Annotated[int, ranged("epochs", "Passes over the training set.")] = 100,
    batch_size: Annotated[int, ranged("batch_size", "Windows per mini-batch.")] = 32,
    lr: Annotated[float, ranged("lr", "Adam learning rate.")] = 1e-4,
    seed: Annotated[int, ranged("seed", "Seeds initialisation, dropout, shuffling and the split.")] = 0,
    threads: Annotated[Optional[int], ranged("threads", "torch CPU threads.")] = None,
    balance: Annotated[bool, typer.Option(help="Balance speed levels within each terrain.")] = True,
    no_velocity: Annotated[bool, typer.Option("--no-velocity", help="Ablation: zero the vx, vy channels.")] = False,
    mirror: Annotated[
        bool, typer.Option("--mirror", help="Add each training window's left-right mirror image (augmentation).")
    ] = False,
    time_shift: Annotated[
        bool,
        typer.Option(
            "--time-shift", help="Add a copy of each training window rolled 0.25-0.75 of its length (augmentation)."
        ),
    ] = False,
    time_shift_copies: Annotated[
        int, ranged("time_shift_copies", "Shifted copies per window with --time-shift, each with its own shifts.")
    ] = 1,
    output_activation: Annotated[
        str, typer.Option(help="C3 head output: sigmoid (the paper) or identity (scores clipped at run time).")
    ] = "sigmoid",
    average_from_epoch: Annotated[
        Optional[int],
        ranged("epochs", "Average the weights of this epoch and every later one (SWA) instead of the best epoch."),
    ] = None,
    input_clip: Annotated[
        Optional[float],
        ranged(
            "clip_percentile",
            "Clamp run-time windows to this percentile range of the training windows, per channel (e.g. 99.9).",
        ),
    ] = None,
    arch: Annotated[
        str, typer.Option(help="Architecture with --init none: imunet, imunet2022 or resnet1d.")
    ] = "imunet",
    overwrite: Annotated[bool, typer.Option(help="Replace an existing checkpoint at --out.")] = False,
) -> None:
    """Train the stability estimator on every terrain except --test-terrain (paper settings by default)."""
    settings = {
        "epochs": epochs,
        "batch_size": batch_size,
        "lr": lr,
        "seed": seed,
        "num_threads": threads,
        "mirror": mirror,
        "time_shift": time_shift,
        "time_shift_copies": time_shift_copies,
        "output_activation": output_activation,
        "average_from_epoch": average_from_epoch,
        "input_clip_percentile": input_clip,
    }
    ckpt, res = _train(dataset, init, arch, no_velocity, balance, test_terrain, settings)
    from stability_nav.estimator.checkpoint import save_checkpoint

    save_checkpoint(out, ckpt)
    print(
        (
            f"validation MSE {res.best_val_loss:.5f} of the weights averaged over epochs {average_from_epoch}-"
            f"{len(res.val_losses)} "
            if average_from_epoch is not None
            else f"best validation MSE {res.best_val_loss:.5f} at epoch {res.best_epoch + 1}/{len(res.val_losses)} "
        )
        + f"({res.seconds:.0f} s) -> {final_path(out)}"
    )


def _train(dataset, init, arch, no_velocity, balance, test_terrain, settings: dict):
    """``train``'s library calls: read the dataset, check the split, train; returns ``(checkpoint, result)``."""
    from stability_nav.estimator import protocol
    from stability_nav.estimator.labels.dataset import load_dataset
    from stability_nav.estimator.models import ARCHITECTURES
    from stability_nav.estimator.train import TrainConfig

    train = TrainConfig(**settings)
    train.validate()  # bad combinations (e.g. averaging after the last epoch) stop before any work
    if arch not in ARCHITECTURES:
        raise ConfigError(f"Unknown --arch {arch!r}; choose one of {', '.join(ARCHITECTURES)}.")
    data = load_dataset(dataset)
    cfg = protocol.ProtocolConfig(test_terrain=test_terrain, balance=balance, seed=settings["seed"], train=train)
    protocol.split(data, cfg)  # the held-out terrain exists and leaves terrains to train on, before training
    return protocol.train_checkpoint(
        data,
        cfg,
        init_source(init),
        zero_velocity=no_velocity,
        arch=arch,
        training_data={"dataset": str(dataset), "init": init},
    )


@writes_output("file")
def ensemble(
    members: Annotated[
        list[Path],
        typer.Argument(help="Two or more stability checkpoints of one architecture and C3 scale (e.g. one per seed)."),
    ],
    out: Annotated[Path, typer.Option(help="Ensemble checkpoint to write (.pt).")],
    overwrite: Annotated[bool, typer.Option(help="Replace an existing checkpoint at --out.")] = False,
) -> None:
    """Combine checkpoints into one deep-ensemble checkpoint that scores the mean of their scores."""
    from stability_nav.estimator.checkpoint import ensemble_checkpoint, load_checkpoint, save_checkpoint

    ckpts = [load_checkpoint(p, expected_task="stability") for p in members]
    save_checkpoint(out, ensemble_checkpoint(ckpts, training_data={"members": [str(p) for p in members]}))
    print(f"ensemble of {len(members)} {ckpts[0].arch} networks -> {final_path(out)}")


@writes_output("dir", results=EVALUATION_FILES)
def evaluate(
    model: Annotated[Path, typer.Argument(help="Checkpoint from `stability-nav train` or `ensemble`.")],
    dataset: Annotated[Path, typer.Argument(help="Dataset .npz.")],
    out: Annotated[Path, typer.Option(help="Folder for metrics.json, metrics.md and the figures.")],
    terrain: Annotated[str, typer.Option(help="Terrain to evaluate on (unseen in training).")] = "grass",
    baselines: Annotated[bool, typer.Option(help="Also fit and score the baselines on the other terrains.")] = True,
    seed: Annotated[int, ranged("seed", "Seeds the baselines' split.")] = 0,
    overwrite: Annotated[bool, typer.Option(help="Replace the results of an earlier evaluation in --out.")] = False,
) -> None:
    """Score a checkpoint on one terrain's windows, beside the baselines, and draw the paper's figures."""
    from stability_nav.estimator import protocol
    from stability_nav.estimator.labels.dataset import load_dataset
    from stability_nav.estimator.runtime import StabilityEstimator

    est = StabilityEstimator.from_checkpoint(model)
    ev = protocol.evaluate_estimator(est, load_dataset(dataset), terrain, baselines=baselines, seed=seed)
    print(protocol.write_evaluation(ev, out, model.name))
