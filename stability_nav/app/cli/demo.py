"""``stability-nav demo``: the end-to-end demo on embedded simulated defaults (``stability_nav.app.demo``)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated

import typer

from stability_nav.app.cli.options import ranged
from stability_nav.io.outputs import writes_output


def check_demo_out(out: Path, overwrite: bool) -> None:
    """The demo's own rule on top of the output policy (:func:`stability_nav.app.demo.check_demo_out`)."""
    from stability_nav.app.demo import check_demo_out

    check_demo_out(out, overwrite)


@writes_output("dir", check=check_demo_out, replace_all=True)
def demo(
    out: Annotated[
        Path, typer.Option(help="Folder of the demo's results; refused when it holds an earlier demo's.")
    ] = Path("runs/demo"),
    quick: Annotated[
        bool,
        typer.Option(
            "--quick", help="Shorter trials at 1 m/s only (424x240 frames), 1 epoch, a 10 m map: a few minutes."
        ),
    ] = False,
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Replace an earlier demo's results in --out.")] = False,
    seed: Annotated[int, ranged("seed", "Seed of the trials, training, the map, the drives and the rollout.")] = 0,
    jobs: Annotated[int, ranged("jobs", "Parallel processes.")] = max(1, min(2, os.cpu_count() or 1)),
    epochs: Annotated[int | None, ranged("epochs", "Fine-tuning epochs (default 3, or 1 with --quick).")] = None,
) -> None:
    """Simulate trials, label C3, fine-tune and evaluate on unseen grass, plan, drive, label the drive, run RL."""
    from stability_nav.app.cli.gl import prepare_gl

    prepare_gl()
    from stability_nav.app.demo import run_demo

    run_demo(out, seed=seed, jobs=jobs, epochs=epochs, quick=quick, overwrite=overwrite)
