"""One-off probe: would a tyre-enveloping filter of the terrain make C3 grow with speed as in the paper?

    python experiments/paper_reproduction/probe_envelope.py [--runs 2] [--lengths 0,0.15,0.25]

The wheels of the simulated Scout 2.0 meet the height field at a point, so roughness shorter than a tyre's
contact patch reaches the body undamped; a pneumatic tyre envelops it (Pacejka, *Tire and Vehicle Dynamics*,
ch. 10: the effective road profile). This probe smooths the generated roughness field with a square moving
average of side L (m) before the rocks are placed (L = 0: today's world), records ``--runs`` dirt and grass
trials at 0.5 and 1.5 m/s per L (same seeds, so the variants compare paired), labels them with the dataset
pipeline and prints each cell's mean raw window C3 and the growth from 0.5 to 1.5 m/s beside the paper's
(grass 145x, dirt 15.8x). Nothing in the package changes: the filter is patched into this process only
(``jobs=1``), and the results go to ``probe_envelope.md``. Bags go to ``--work`` (default ``runs/probe_envelope``).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
from scipy.ndimage import uniform_filter

from stability_nav.envs import heightfield
from stability_nav.envs.record import GridSpec, simulate_grid
from stability_nav.estimator.labels.build import build_dataset
from stability_nav.terrain import TERRAIN_CLASSES

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
sys.path.insert(0, str(HERE))
from table1_vs_paper import PAPER_TABLE1  # noqa: E402

_SCALE = heightfield._scale_to_class


def _enveloped(length_m: float):
    """``_scale_to_class`` followed by a square moving average of side ``length_m`` (0: unchanged)."""

    def scale(field: np.ndarray, spec) -> np.ndarray:
        h = _SCALE(field, spec)
        size = int(round(length_m / spec.cell_size_m))
        return uniform_filter(h, size=size, mode="nearest") if size > 1 else h

    return scale


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=2)
    ap.add_argument("--lengths", default="0,0.15,0.25", help="moving-average sides (m), 0 = today's world")
    ap.add_argument("--work", type=Path, default=REPO / "runs" / "probe_envelope")
    ap.add_argument("--out", type=Path, default=HERE / "probe_envelope.md")
    a = ap.parse_args(argv)
    terrains = [TERRAIN_CLASSES["grass"], TERRAIN_CLASSES["dirt"]]
    lines = [
        "# Probe: tyre-enveloping filter of the roughness (one-off, `probe_envelope.py`)",
        "",
        f"`python experiments/paper_reproduction/probe_envelope.py --runs {a.runs} --lengths {a.lengths}`. Mean raw "
        "window C3 per cell (the same seeded trials for every L); growth = mean at 1.5 m/s / mean at 0.5 m/s.",
        "",
        "| L (m) | terrain | windows 0.5 / 1.5 | mean C3 0.5 m/s | mean C3 1.5 m/s | growth | paper growth |",
        "|---:|---|---:|---:|---:|---:|---:|",
    ]
    for length in (float(x) for x in a.lengths.split(",")):
        t0 = time.time()
        heightfield._scale_to_class = _enveloped(length)
        try:
            grid = GridSpec(terrains=terrains, speeds_mps=(0.5, 1.5), runs=a.runs, seed=0)
            results = simulate_grid(grid, a.work / f"L{length:g}", overwrite=True, jobs=1)
        finally:
            heightfield._scale_to_class = _SCALE
        data, _ = build_dataset([p for p, _ in results], jobs=2)
        for terrain in ("grass", "dirt"):
            c = [data.c3[(data.terrain == terrain) & np.isclose(data.speed, v)] for v in (0.5, 1.5)]
            paper = PAPER_TABLE1[f"{terrain}_1.5"][1] / PAPER_TABLE1[f"{terrain}_0.5"][1]
            growth = c[1].mean() / c[0].mean() if c[0].mean() > 0 else float("inf")
            lines.append(
                f"| {length:g} | {terrain} | {c[0].size} / {c[1].size} | {c[0].mean():.2f} | {c[1].mean():.2f} | "
                f"{growth:.1f}x | {paper:.1f}x |"
            )
        print(lines[-2], lines[-1], f"({time.time() - t0:.0f} s)", sep="\n", flush=True)
    a.out.write_text("\n".join(lines) + "\n")
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
