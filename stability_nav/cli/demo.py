"""``stability-nav demo``: the main job on embedded simulated defaults (:func:`stability_nav.demo.run_demo`)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated

import typer


def demo(
    out: Annotated[Path, typer.Option(help="Working folder of the demo (replaced on every run).")] = Path("runs/demo"),
    seed: Annotated[int, typer.Option(help="Seed of the simulated trial grid.")] = 0,
    jobs: Annotated[int, typer.Option(min=1, help="Parallel processes.")] = max(1, min(2, os.cpu_count() or 1)),
    epochs: Annotated[int, typer.Option(min=1, help="Fine-tuning epochs of the training stage.")] = 3,
) -> None:
    """Simulate a trial grid, label it with C3, print Table I, fine-tune and evaluate on unseen grass."""
    from stability_nav.cli.gl import prepare_gl

    prepare_gl()
    from stability_nav.demo import run_demo

    run_demo(out, seed=seed, jobs=jobs, epochs=epochs)
