"""``stability-nav demo``: the main job on embedded simulated defaults (:func:`stability_nav.demo.run_demo`)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated

import typer

from stability_nav.cli.options import ranged


def demo(
    out: Annotated[Path, typer.Option(help="Working folder of the demo (replaced on every run).")] = Path("runs/demo"),
    seed: Annotated[int, ranged("seed", "Seed of the simulated trial grid.")] = 0,
    jobs: Annotated[int, ranged("jobs", "Parallel processes.")] = max(1, min(2, os.cpu_count() or 1)),
    epochs: Annotated[int, ranged("epochs", "Fine-tuning epochs of the training stage.")] = 3,
) -> None:
    """Simulate a trial grid, label it with C3, print Table I, fine-tune and evaluate on unseen grass."""
    from stability_nav.cli.gl import prepare_gl
    from stability_nav.io.outputs import check_location

    check_location(out, "dir")

    prepare_gl()
    from stability_nav.demo import run_demo

    run_demo(out, seed=seed, jobs=jobs, epochs=epochs)
