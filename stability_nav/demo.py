"""The demo: the main job on embedded simulated defaults, one stage per capability, each a library call.

1. simulate a 4 terrain x 3 speed grid of field trials (ROS 2 bags; :func:`~stability_nav.envs.record.simulate_grid`);
2. label them with C3, build the balanced dataset (:func:`~stability_nav.estimator.labels.build.build_dataset`)
   and print the paper's Table I;
3. fine-tune the shipped estimator for a few epochs on pavement, dirt and dirt_rocks and evaluate it on the
   held-out grass trials beside the baselines (:mod:`stability_nav.estimator.protocol`).

Run it with ``stability-nav demo`` (which first prepares OpenGL for the simulated camera).
"""

from __future__ import annotations

import importlib.resources
from pathlib import Path


def _shipped_weights() -> str | None:
    from stability_nav.estimator.runtime import DEFAULT_WEIGHTS

    ref = importlib.resources.files("stability_nav.estimator").joinpath(DEFAULT_WEIGHTS)
    return str(ref) if ref.is_file() else None


def simulate_stage(bags: Path, seed: int, jobs: int) -> None:
    from stability_nav.cli.simulate import format_summary, run_grid
    from stability_nav.envs.record import GridSpec, check_rendering
    from stability_nav.envs.trial import PAPER_SPEEDS_MPS
    from stability_nav.terrain import TERRAIN_CLASSES

    print(f"[1/3] simulate: 4 terrains x 3 speeds, 1 run each, seed {seed} -> {bags}")
    check_rendering()
    grid = GridSpec(terrains=list(TERRAIN_CLASSES.values()), speeds_mps=list(PAPER_SPEEDS_MPS), runs=1, seed=seed)
    print(format_summary(run_grid(grid, bags, overwrite=True, jobs=jobs)))


def dataset_stage(bags: Path, data_path: Path, figure: Path, seed: int, jobs: int):
    from stability_nav.estimator.labels.build import build_dataset, format_dataset_report
    from stability_nav.estimator.labels.dataset import save_dataset
    from stability_nav.estimator.labels.inputs import expand_inputs
    from stability_nav.estimator.labels.stats import format_table1, plot_ground_truth, table1

    print(f"\n[2/3] label + dataset: C3 labels, 8x200 windows, speed-balanced -> {data_path}")
    sources = expand_inputs([bags])
    config = {"inputs": [str(s) for s in sources], "balance": True, "seed": seed}
    data, report = build_dataset(sources, balance=True, seed=seed, jobs=jobs, config=config, log=print)
    save_dataset(data, data_path)
    print(format_dataset_report(data, report, data_path))
    print(format_table1(table1(data), "text", test_terrains=("grass",)), end="")
    plot_ground_truth(data, figure)
    print(f"{len(data)} windows, {len(data.terrains)} terrain(s), C3_max {data.c3_max:.6g}; figure -> {figure}")
    return data


def model_stage(data, out: Path, seed: int, epochs: int) -> None:
    from stability_nav.estimator import protocol
    from stability_nav.estimator.checkpoint import save_checkpoint
    from stability_nav.estimator.runtime import StabilityEstimator
    from stability_nav.estimator.train import TrainConfig

    init = _shipped_weights()
    print(
        f"\n[3/3] train ({epochs} epochs from {'the shipped weights' if init else 'scratch'}) on "
        "pavement, dirt, dirt_rocks; evaluate on unseen grass"
    )
    cfg = protocol.ProtocolConfig(test_terrain="grass", seed=seed, train=TrainConfig(epochs=epochs, seed=seed))
    info = {"dataset": str(out / "dataset.npz"), "init": "default" if init else "none"}
    ckpt, res = protocol.train_checkpoint(data, cfg, init, training_data=info)
    save_checkpoint(out / "model.pt", ckpt)
    print(
        f"best validation MSE {res.best_val_loss:.5f} at epoch {res.best_epoch + 1}/{len(res.val_losses)} "
        f"({res.seconds:.0f} s) -> {out / 'model.pt'}"
    )
    est = StabilityEstimator.from_checkpoint(out / "model.pt")
    ev = protocol.evaluate_estimator(est, data, "grass", seed=seed)
    print(protocol.write_evaluation(ev, out / "evaluation", "model.pt"))


def run_demo(out: Path = Path("runs/demo"), *, seed: int = 0, jobs: int = 1, epochs: int = 3) -> None:
    """Simulate, label, build the dataset, print Table I, fine-tune and evaluate; everything under ``out``.

    ``out`` is locked for the run (:func:`~stability_nav.io.outputs.prepare_output`; a second demo into it is
    refused) and its earlier contents are replaced stage by stage.

    Raises:
        ConfigError: ``out`` is a file or cannot be written, or ``seed`` / ``jobs`` / ``epochs`` are out of
            their documented ranges (:data:`stability_nav.limits.RANGES`).
        OutputBusyError: Another run holds ``out``.
    """
    from stability_nav.io.outputs import prepare_output
    from stability_nav.limits import check_setting

    seed, jobs = check_setting("seed", seed, "seed"), check_setting("jobs", jobs, "jobs")
    epochs = check_setting("epochs", epochs, "epochs")
    with prepare_output(out, kind="dir", overwrite=True) as out:
        simulate_stage(out / "bags", seed, jobs)
        data = dataset_stage(out / "bags", out / "dataset.npz", out / "ground_truth.png", seed, jobs)
        model_stage(data, out, seed, epochs)
