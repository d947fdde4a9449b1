"""Table I's 1.0 / 1.5 m/s means against the paper's for the first k runs of every cell of the 28-run grid.

    python experiments/generalisation/x28_check/table1_by_grid_size.py [runs/paper_reproduction/dataset.npz]

Each subset is normalised by its own C3_max (the single largest window among its trials, the paper's Algorithm 1
normaliser), so this shows how the paper's normaliser ties Table I to the number of trials. Writes
``table1_by_grid_size.md`` here; a few seconds.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from stability_nav.estimator.labels.dataset import load_dataset

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[1] / "paper_reproduction"))
from table1_vs_paper import PAPER_TABLE1  # noqa: E402

FAST = [k for k in PAPER_TABLE1 if not k.endswith("_0.5")]


def main(argv: list[str]) -> int:
    path = Path(argv[0]) if argv else HERE.parents[2] / "runs" / "paper_reproduction" / "dataset.npz"
    if not path.is_file():
        print(
            f"ERROR: {path} not found; build it with experiments/paper_reproduction/run.py --stop-after dataset.",
            file=sys.stderr,
        )
        return 2
    d = load_dataset(path)
    run = np.array([int(str(r).rsplit("_r", 1)[1]) for r in d.run_id])
    lines = [
        "# Table I at 1.0 / 1.5 m/s by grid size (first k runs per cell of the 28-run grid)",
        "",
        f"`python experiments/generalisation/x28_check/table1_by_grid_size.py` on `{path.name}`. Cells: simulated "
        "mean / the paper's mean, each subset normalised by its own C3_max. The paper's Table I has 1800 windows.",
        "",
        "| runs per cell | windows | C3_max | within 2x | " + " | ".join(FAST) + " |",
        "|---:|---:|---:|---:|" + "---:|" * len(FAST),
    ]
    for k in (3, 6, 7, 10, 14, 21, 28):
        m = run < k
        c3, c3_max = d.c3[m], float(d.c3[m].max())
        ratios = []
        for key in FAST:
            terrain, speed = key.rsplit("_", 1)
            cell = (d.terrain[m] == terrain) & np.isclose(d.speed[m], float(speed))
            ratios.append(float(c3[cell].mean() / c3_max / PAPER_TABLE1[key][1]))
        within = sum(0.5 <= r <= 2 for r in ratios)
        cells = " | ".join(f"{r:.2f}" for r in ratios)
        lines.append(f"| {k} | {int(m.sum())} | {c3_max:.1f} | {within} of {len(FAST)} | {cells} |")
    (HERE / "table1_by_grid_size.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
