"""``stability-nav demo``: the main job on embedded simulated defaults, one stage per capability."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated

import typer


def demo(
    out: Annotated[Path, typer.Option(help="Working folder of the demo (replaced on every run).")] = Path("runs/demo"),
    seed: Annotated[int, typer.Option(help="Seed of the simulated trial grid.")] = 0,
    jobs: Annotated[int, typer.Option(min=1, help="Parallel processes.")] = max(1, min(2, os.cpu_count() or 1)),
) -> int:
    """Simulate a small trial grid (4 terrains x 3 speeds) and summarise what was recorded."""
    from stability_nav.envs.cli import simulate

    print(f"[1/1] simulate: 4 terrains x 3 speeds, 1 run each, seed {seed} -> {out / 'bags'}")
    return simulate(out=out / "bags", terrain=["all"], speed=["all"], runs=1, seed=seed, jobs=jobs,
                    resolution="640x480", overwrite=True)


def register(app: typer.Typer) -> None:
    app.command("demo")(demo)
