"""One-off probe: would a tyre-enveloping filter of the terrain make C3 grow with speed as in the paper?

    python experiments/paper_reproduction/probe_envelope.py [--runs 2] [--lengths 0,0.15] [--speeds 0.5,1.0,1.5]
        [--terrains grass,dirt,dirt_rocks] [--out probe_envelope.md]

At walking speed the simulated body shakes at 2-5 Hz, i.e. 0.1-0.25 m wavelengths of the ground, which the
paper's robot does not show (its 0.5 m/s C3 is almost always 0); a pneumatic tyre swallows short bumps (Pacejka,
*Tire and Vehicle Dynamics*, ch. 10: enveloping), while the simulated tyres are rigid ellipsoids. This
probe smooths the generated roughness field with a square moving
average of side L (m) before the rocks are placed (L = 0: today's world), records ``--runs`` trials per
terrain and speed per L (same seeds, so the variants compare paired), labels them with the dataset
pipeline and prints each cell's mean raw window C3, the growth from the lowest to the highest speed beside the
paper's (0.5 -> 1.5 m/s: grass 145x, dirt 15.8x) and, with dirt_rocks among ``--terrains``, each cell's mean over
dirt_rocks' at the same speed against the paper's ratio (what a terrain's parameters decide, see
``calibrate_terrain.py``). Nothing in the package changes: the filter is patched into this process only
(``jobs=1``), and the results go to ``probe_envelope.md``. Bags go to ``--work`` (default ``runs/probe_envelope``).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from functools import partial
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
from scipy.ndimage import uniform_filter

from stability_nav.envs import heightfield
from stability_nav.envs.trial_bags import GridSpec, simulate_grid
from stability_nav.estimator.labels.build import build_dataset
from stability_nav.terrain import TERRAIN_CLASSES

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
sys.path.insert(0, str(HERE))
from table1_vs_paper import PAPER_TABLE1  # noqa: E402

_SCALE, _ROCKS = heightfield._scale_to_class, heightfield._add_rocks


def _smooth(h: np.ndarray, length_m: float, cell_m: float) -> np.ndarray:
    size = int(round(length_m / cell_m))
    return uniform_filter(h, size=size, mode="nearest") if size > 1 else h


def _enveloped(length_m: float, rocks_too: bool):
    """``_scale_to_class`` followed by a square moving average of side ``length_m`` (0: unchanged); with
    ``rocks_too`` a terrain with rocks is smoothed after its rocks are placed instead (the whole ground)."""

    def scale(field: np.ndarray, spec) -> np.ndarray:
        h = _SCALE(field, spec)
        return h if rocks_too and spec.rocks.density_per_m2 > 0 else _smooth(h, length_m, spec.cell_size_m)

    def rocks(h: np.ndarray, x0, y0, spec, rng, keep_clear) -> None:
        _ROCKS(h, x0, y0, spec, rng, keep_clear)
        h[...] = _smooth(h, length_m, spec.cell_size_m)

    return scale, (rocks if rocks_too else _ROCKS)


def _cell_mean(data, terrain: str, speed_mps: float) -> float:
    """Mean raw window C3 of one terrain x speed cell of ``data``."""
    return float(data.c3[(data.terrain == terrain) & np.isclose(data.speed, speed_mps)].mean())


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=2)
    ap.add_argument("--lengths", default="0,0.15", help="moving-average sides (m), 0 = today's world")
    ap.add_argument("--speeds", default="0.5,1.0,1.5", help="commanded speeds (m/s), of the paper's 0.5, 1.0, 1.5")
    ap.add_argument("--terrains", default="grass,dirt,dirt_rocks", help="terrain classes")
    ap.add_argument("--filter-rocks", action="store_true", help="smooth the rocks too (the whole ground)")
    ap.add_argument("--work", type=Path, default=REPO / "runs" / "probe_envelope")
    ap.add_argument("--out", type=Path, default=HERE / "probe_envelope.md")
    a = ap.parse_args(argv)
    names = [t.strip() for t in a.terrains.split(",")]
    speeds = tuple(float(v) for v in a.speeds.split(","))
    terrains = [TERRAIN_CLASSES[n] for n in names]
    lo, hi = f"{min(speeds):.1f}", f"{max(speeds):.1f}"
    lines = [
        "# Probe: tyre-enveloping filter of the roughness (one-off, `probe_envelope.py`)",
        "",
        f"`python experiments/paper_reproduction/probe_envelope.py --runs {a.runs} --lengths {a.lengths} --speeds "
        f"{a.speeds} --terrains {a.terrains}{' --filter-rocks' if a.filter_rocks else ''}`. Mean raw window C3 "
        "per cell (the same seeded trials for every L); "
        f"growth = mean at {hi} m/s / mean at {lo} m/s; *vs dirt_rocks* = the cell's mean over dirt_rocks' at the "
        "same speed / the same ratio of the paper's Table I means (1 = the paper's relation).",
        "",
        "| L (m) | terrain | speed (m/s) | windows | mean C3 | growth | paper growth | vs dirt_rocks (sim / paper) |",
        "|---:|---|---:|---:|---:|---:|---:|---:|",
    ]
    for length in (float(x) for x in a.lengths.split(",")):
        t0 = time.time()
        heightfield._scale_to_class, heightfield._add_rocks = _enveloped(length, a.filter_rocks)
        try:
            grid = GridSpec(terrains=terrains, speeds_mps=speeds, runs=a.runs, seed=0)
            results = simulate_grid(
                grid, a.work / f"L{length:g}{'_rocks' if a.filter_rocks else ''}", overwrite=True, jobs=1
            )
        finally:
            heightfield._scale_to_class, heightfield._add_rocks = _SCALE, _ROCKS
        data, _ = build_dataset([p for p, _ in results], jobs=2)

        mean = partial(_cell_mean, data)
        for terrain in names:
            m_lo, m_hi = mean(terrain, min(speeds)), mean(terrain, max(speeds))
            growth = f"{m_hi / m_lo:.1f}x" if m_lo > 0 else "inf"
            paper = PAPER_TABLE1[f"{terrain}_{hi}"][1] / PAPER_TABLE1[f"{terrain}_{lo}"][1]
            for v in speeds:
                n = int(((data.terrain == terrain) & np.isclose(data.speed, v)).sum())
                rel = ""
                if "dirt_rocks" in names and terrain != "dirt_rocks":
                    sim_r = mean(terrain, v) / mean("dirt_rocks", v)
                    paper_r = PAPER_TABLE1[f"{terrain}_{v:.1f}"][1] / PAPER_TABLE1[f"dirt_rocks_{v:.1f}"][1]
                    rel = f"{sim_r / paper_r:.2f}"
                cells = f"| {length:g} | {terrain} | {v:g} | {n} | {mean(terrain, v):.2f} | {growth} | {paper:.1f}x"
                lines.append(f"{cells} | {rel} |")
        print(*lines[-len(names) * len(speeds) :], f"({time.time() - t0:.0f} s)", sep="\n", flush=True)
    a.out.write_text("\n".join(lines) + "\n")
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
