"""``stability-nav demo``: the main job on embedded simulated defaults, one stage per capability.

1. simulate a 4 terrain x 3 speed grid of field trials (ROS 2 bags);
2. label them with C3, build the balanced dataset and print the paper's Table I;
3. fine-tune the shipped estimator for a few epochs on pavement, dirt and dirt_rocks and evaluate it on the
   held-out grass trials beside the baselines.
"""

from __future__ import annotations

import importlib.resources
import os
from pathlib import Path
from typing import Annotated

import typer


def _shipped_weights() -> bool:
    from stability_nav.estimator.runtime import DEFAULT_WEIGHTS

    return importlib.resources.files("stability_nav.estimator").joinpath(DEFAULT_WEIGHTS).is_file()


def demo(
    out: Annotated[Path, typer.Option(help="Working folder of the demo (replaced on every run).")] = Path("runs/demo"),
    seed: Annotated[int, typer.Option(help="Seed of the simulated trial grid.")] = 0,
    jobs: Annotated[int, typer.Option(min=1, help="Parallel processes.")] = max(1, min(2, os.cpu_count() or 1)),
    epochs: Annotated[int, typer.Option(min=1, help="Fine-tuning epochs of the training stage.")] = 3,
) -> None:
    """Simulate a trial grid, label it with C3, print Table I, fine-tune and evaluate on unseen grass."""
    from stability_nav.envs.cli import simulate
    from stability_nav.estimator.cli import dataset, dataset_stats
    from stability_nav.estimator.cli_model import evaluate, train

    bags, data = out / "bags", out / "dataset.npz"
    print(f"[1/3] simulate: 4 terrains x 3 speeds, 1 run each, seed {seed} -> {bags}")
    simulate(
        out=bags, terrain=["all"], speed=["all"], runs=1, seed=seed, jobs=jobs, resolution="640x480", overwrite=True
    )
    print(f"\n[2/3] label + dataset: C3 labels, 8x200 dataframes, speed-balanced -> {data}")
    dataset(inputs=[bags], out=data, jobs=jobs, overwrite=True, seed=seed)
    dataset_stats(path=data, figure=out / "ground_truth.png", test_terrain=["grass"])
    init = "default" if _shipped_weights() else "none"
    print(
        f"\n[3/3] train ({epochs} epochs from {'the shipped weights' if init == 'default' else 'scratch'}) on "
        "pavement, dirt, dirt_rocks; evaluate on unseen grass"
    )
    train(dataset=data, out=out / "model.pt", test_terrain="grass", init=init, epochs=epochs, seed=seed)
    evaluate(model=out / "model.pt", dataset=data, out=out / "evaluation", terrain="grass", seed=seed)


def register(app: typer.Typer) -> None:
    app.command("demo")(demo)
