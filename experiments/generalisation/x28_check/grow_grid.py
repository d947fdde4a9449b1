"""The paper grid with 28 runs per cell instead of 14, for the data-size check of this folder.

    python experiments/generalisation/x28_check/grow_grid.py [--jobs 2]

Records runs 14-27 of every terrain x speed cell (seed 0: the trials ``run.py --runs 28`` would record, since a
trial's seed depends only on the grid seed and its run index) into ``runs/paper_x28/bags_extra``, next to runs
0-13 of ``runs/paper_reproduction/bags`` (``experiments/paper_reproduction/run.py --stop-after dataset``), and
builds the 336 trials' dataset in grid order as that script's dataset stage does: ``runs/paper_x28/dataset.npz``
(no committed page is written). About 13 min to record and 10 min to label on 2 cores.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

from stability_nav.envs.trial import PAPER_SPEEDS_MPS
from stability_nav.envs.trial_bags import GridSpec, simulate_grid
from stability_nav.estimator.labels.build import build_dataset
from stability_nav.estimator.labels.dataset import save_dataset
from stability_nav.terrain import TERRAIN_CLASSES

REPO = Path(__file__).resolve().parents[3]
RUNS, FIRST_NEW = 28, 14


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--base", type=Path, default=REPO / "runs" / "paper_reproduction" / "bags")
    ap.add_argument("--work", type=Path, default=REPO / "runs" / "paper_x28")
    ap.add_argument("--overwrite", action="store_true", help="re-record runs 14-27 over a partly filled folder")
    args = ap.parse_args(argv)
    grid = GridSpec(terrains=list(TERRAIN_CLASSES.values()), speeds_mps=PAPER_SPEEDS_MPS, runs=RUNS, seed=0)
    trials = grid.trials()
    base = [args.base / t.trial_id for t in trials if t.run < FIRST_NEW]
    if not all((b / "trial.json").is_file() for b in base):
        print(
            f"ERROR: runs 0-{FIRST_NEW - 1} are not all in {args.base}; record them first with "
            "`python experiments/paper_reproduction/run.py --stop-after dataset`.",
            file=sys.stderr,
        )
        return 2
    out = args.work / "dataset.npz"
    if out.exists():
        print(f"ERROR: {out} exists; delete it to build it again.", file=sys.stderr)
        return 2
    extra = args.work / "bags_extra"
    new = GridSpec(terrains=grid.terrains, speeds_mps=grid.speeds_mps, runs=RUNS, seed=0, first_run=FIRST_NEW)
    if not all((extra / t.trial_id / "trial.json").is_file() for t in new.trials()):
        simulate_grid(new, extra, overwrite=args.overwrite, jobs=args.jobs)  # refuses a partly filled folder
    bags = [(args.base if t.run < FIRST_NEW else extra) / t.trial_id for t in trials]
    data, _ = build_dataset(bags, jobs=args.jobs, config={"inputs": [str(p) for p in bags], "balance": False})
    save_dataset(data, out)
    print(f"{out}: {len(data)} windows from {len(bags)} trials, C3_max {data.c3_max:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
