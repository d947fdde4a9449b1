"""Probe: the roughness limited to ISO 8608's fit range (``TerrainSpec.roughness_max_cpm``) against the full band.

    python experiments/paper_reproduction/probe_band.py [--runs 2] [--max-cpm 1000,2.83] [--jobs 2]
        [--gd0 grass=1024e-6,dirt=5793e-6] [--out probe_band.md]

Records ``--runs`` trials per terrain (grass, dirt, dirt_rocks) and speed (0.5, 1.0, 1.5 m/s) for each upper
limit (1000 = the whole band the 5 cm grid resolves, i.e. the world before the limit; same seeds, so the
variants compare paired), labels them with the dataset pipeline and prints each cell's mean raw window C3, the
growth from 0.5 to 1.5 m/s beside the paper's, and each cell's mean over dirt_rocks' at the same speed against
the paper's ratio (what a terrain's parameters decide, see ``calibrate_terrain.py``). ``--gd0`` overrides
classes' roughness (m^3) for a retune. Bags go to ``--work`` (default ``runs/probe_band``).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from functools import partial
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

from stability_nav.envs.trial_bags import GridSpec, simulate_grid
from stability_nav.estimator.labels.build import build_dataset
from stability_nav.terrain import TERRAIN_CLASSES

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
sys.path.insert(0, str(HERE))
from probe_envelope import _cell_mean  # noqa: E402
from table1_vs_paper import PAPER_TABLE1  # noqa: E402

NAMES = ("grass", "dirt", "dirt_rocks")
SPEEDS = (0.5, 1.0, 1.5)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=2)
    ap.add_argument("--max-cpm", default="1000,2.83", help="roughness upper limits (cycles/m) to compare")
    ap.add_argument("--gd0", default="", help="roughness overrides, e.g. grass=2048e-6,dirt=8192e-6 (m^3)")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--work", type=Path, default=REPO / "runs" / "probe_band")
    ap.add_argument("--out", type=Path, default=HERE / "probe_band.md")
    a = ap.parse_args(argv)
    gd0 = {k: float(v) for k, v in (kv.split("=") for kv in a.gd0.split(",") if kv)}
    cmd = f"python experiments/paper_reproduction/probe_band.py --runs {a.runs} --max-cpm {a.max_cpm}"
    lines = [
        "# Probe: roughness limited to ISO 8608's fit range (one-off, `probe_band.py`)",
        "",
        f"`{cmd}{' --gd0 ' + a.gd0 if a.gd0 else ''}`. Mean raw window C3 per cell (the same seeded trials for "
        "every limit); growth = mean at 1.5 m/s / mean at 0.5 m/s; *vs dirt_rocks* = the cell's mean over "
        "dirt_rocks' at the same speed / the same ratio of the paper's Table I means (1 = the paper's relation).",
        "",
        "| max (cycles/m) | terrain | G_d(n0) (1e-6 m^3) | speed (m/s) | windows | mean C3 | growth | paper growth "
        "| vs dirt_rocks (sim / paper) |",
        "|---:|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for max_cpm in (float(x) for x in a.max_cpm.split(",")):
        t0 = time.time()
        terrains = [
            dataclasses.replace(
                TERRAIN_CLASSES[n],
                roughness_max_cpm=max_cpm,
                roughness_gd0_m3=gd0.get(n, TERRAIN_CLASSES[n].roughness_gd0_m3),
            )
            for n in NAMES
        ]
        grid = GridSpec(terrains=terrains, speeds_mps=SPEEDS, runs=a.runs, seed=0)
        tag = "_".join(f"{k}{v:g}" for k, v in sorted(gd0.items()))
        results = simulate_grid(grid, a.work / f"max{max_cpm:g}{tag}", overwrite=True, jobs=a.jobs)
        data, _ = build_dataset([p for p, _ in results], jobs=a.jobs)

        mean = partial(_cell_mean, data)
        for spec in terrains:
            t = spec.name
            m_lo, m_hi = mean(t, 0.5), mean(t, 1.5)
            growth = f"{m_hi / m_lo:.1f}x" if m_lo > 0 else "inf"
            paper = PAPER_TABLE1[f"{t}_1.5"][1] / PAPER_TABLE1[f"{t}_0.5"][1]
            for v in SPEEDS:
                n = int(((data.terrain == t) & np.isclose(data.speed, v)).sum())
                rel = ""
                if t != "dirt_rocks":
                    sim_r = mean(t, v) / mean("dirt_rocks", v)
                    rel = f"{sim_r / (PAPER_TABLE1[f'{t}_{v:.1f}'][1] / PAPER_TABLE1[f'dirt_rocks_{v:.1f}'][1]):.2f}"
                lines.append(
                    f"| {max_cpm:g} | {t} | {spec.roughness_gd0_m3 * 1e6:.0f} | {v:g} | {n} | {mean(t, v):.2f} "
                    f"| {growth} | {paper:.1f}x | {rel} |"
                )
        print(*lines[-len(NAMES) * len(SPEEDS) :], f"({time.time() - t0:.0f} s)", sep="\n", flush=True)
    a.out.write_text("\n".join(lines) + "\n")
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
