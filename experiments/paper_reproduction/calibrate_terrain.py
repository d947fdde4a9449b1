"""Probe candidate terrain parameters against the paper's Table I before retuning the world (issue 11).

Table I's means are C3 / C3_max with C3_max taken over all terrains, so what a terrain's parameters decide is its
C3 *relative to the others*. For each candidate :class:`~stability_nav.terrain.TerrainSpec` (sourced values
only, see ``CANDIDATES``) and speed, this records ``--runs`` trials of the default grid's kind (same trial
settings, camera, marker) as bags, labels them with the dataset pipeline (``build_dataset``, raw C3), and
prints each cell's mean window C3 divided by the mean C3 of ``dirt_rocks`` (unchanged) at the same speed,
beside the paper's ratio::

    python experiments/paper_reproduction/calibrate_terrain.py --runs 2 --jobs 2 [--speeds 1.0,1.5]

Writes ``--out`` (default ``calibration.md`` here) and the bags under ``--work``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

from stability_nav.envs.trial_bags import GridSpec, simulate_grid
from stability_nav.envs.world import CameraSpec
from stability_nav.estimator.labels.build import build_dataset
from stability_nav.terrain import ISO8608_CLASSES, PASTURE_WAVINESS, TERRAIN_CLASSES, PotholeSpec, SlabSpec

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]

sys.path.insert(0, str(HERE))
from table1_vs_paper import PAPER_TABLE1  # noqa: E402  (the paper's Table I, defined once beside run.py)


def paper_mean(terrain: str, speed_mps: float) -> float:
    """The paper's Table I mean (C3 / C3_max) of a terrain class at a speed."""
    return PAPER_TABLE1[f"{terrain}_{speed_mps:.1f}"][1]


_G, _D = TERRAIN_CLASSES["grass"], TERRAIN_CLASSES["dirt"]
#: name -> (paper class it stands for, spec). Sources: ../shared/reference/terrain.md (ISO 8608 class ranges:
#: D 512-2048e-6 m^3 "grass field", E 2048-8192e-6 m^3 "rough dirt track"; friction grass 0.36 +- 0.07,
#: dirt 0.6 +- 0.1; grass softer than pavement, time constant >= 2 physics steps).
CANDIDATES = {
    "grass": ("grass", _G),
    "grass_D_upper": ("grass", dataclasses.replace(_G, name="grass_D_upper", roughness_gd0_m3=2048e-6)),
    "grass_D_upper_firm": (
        "grass",
        dataclasses.replace(
            _G, name="grass_D_upper_firm", roughness_gd0_m3=2048e-6, solref_timeconst_s=0.03, solref_dampratio=1.0
        ),
    ),
    "grass_D_upper_firm_grip": (
        "grass",
        dataclasses.replace(
            _G,
            name="grass_D_upper_firm_grip",
            roughness_gd0_m3=2048e-6,
            solref_timeconst_s=0.03,
            solref_dampratio=1.0,
            friction=0.43,  # grass prior 0.36 + 1 sd
        ),
    ),
    # ISO 8608's waviness is 2 for most surfaces; a smaller w keeps more short-wavelength roughness (tufts).
    # Informative only: ../shared/reference/terrain.md gives no other w for grass.
    "grass_D_upper_w18": (
        "grass",
        dataclasses.replace(_G, name="grass_D_upper_w18", roughness_gd0_m3=2048e-6, waviness=1.8),
    ),
    # Pasture's measured PSD exponent N = 1.6 (Wong, Theory of Ground Vehicles, table of terrain PSDs after
    # Van Deusen: "pasture" and "plowed field" N = 1.6 against N = 2.1 for highways), with G_d(n0) kept in
    # ISO 8608 class D: its centre, and the geometric centre of its upper half sqrt(1024e-6 * 2048e-6).
    "grass_pasture_w16": (
        "grass",
        dataclasses.replace(
            _G, name="grass_pasture_w16", roughness_gd0_m3=ISO8608_CLASSES["D"], waviness=PASTURE_WAVINESS
        ),
    ),
    "grass_pasture_w16_upper_half": (
        "grass",
        dataclasses.replace(
            _G,
            name="grass_pasture_w16_upper_half",
            roughness_gd0_m3=float(np.sqrt(1024e-6 * 2048e-6)),
            waviness=PASTURE_WAVINESS,
        ),
    ),
    "pavement": ("pavement", TERRAIN_CLASSES["pavement"]),
    # Pavement at the top of ISO 8608 class B ("good road, pavement", 32-128e-6 m^3).
    "pavement_B_upper": (
        "pavement",
        dataclasses.replace(TERRAIN_CLASSES["pavement"], name="pavement_B_upper", roughness_gd0_m3=128e-6),
    ),
    # Pavement as a jointed concrete walk: class B plus 1.5 m slabs (sidewalk joints at about the walk's width)
    # whose edges are up to 3 mm (typical faulting) or 6 mm (the ADA 303.2 limit without a bevel) apart.
    **{
        f"pavement_slabs_{mm}mm": (
            "pavement",
            dataclasses.replace(
                TERRAIN_CLASSES["pavement"], name=f"pavement_slabs_{mm}mm", slabs=SlabSpec(1.5, mm / 1000)
            ),
        )
        for mm in (3, 6)
    },
    # Pavement with potholes, sized by ASTM D6433's severity table (diameter 100-450 mm at low severity, depth
    # 13-25 mm; 200-750 mm and 25-50 mm at medium). Their density is the site's: 0.2, 0.1, 0.05 and 0.03 per m^2
    # (one in 5, 10, 20 or 33 m^2 of a worn path or parking lot) are probes, not sourced values.
    **{
        f"pavement_potholes_{severity}{suffix}": (
            "pavement",
            dataclasses.replace(
                TERRAIN_CLASSES["pavement"],
                name=f"pavement_potholes_{severity}{suffix}",
                potholes=PotholeSpec(density, depth_range_m=depth, diameter_range_m=diameter),
            ),
        )
        for severity, suffix, density, depth, diameter in (
            ("low", "", 0.1, (0.013, 0.025), (0.1, 0.45)),
            ("low", "_dense", 0.2, (0.013, 0.025), (0.1, 0.45)),
            ("medium", "", 0.05, (0.025, 0.05), (0.2, 0.75)),
            ("medium", "_sparse", 0.03, (0.025, 0.05), (0.2, 0.75)),
        )
    },
    "dirt": ("dirt", _D),
    "dirt_E_upper": ("dirt", dataclasses.replace(_D, name="dirt_E_upper", roughness_gd0_m3=ISO8608_CLASSES["F"] / 2)),
    "dirt_E_upper_half": (  # geometric centre of E's upper half, sqrt(4096e-6 * 8192e-6)
        "dirt",
        dataclasses.replace(_D, name="dirt_E_upper_half", roughness_gd0_m3=5793e-6),
    ),
    "dirt_rocks": ("dirt_rocks", TERRAIN_CLASSES["dirt_rocks"]),
    # The same rocks on 2.5 cm cells: at 5 cm a rock of 5 cm radius is one raised grid point, a pyramid 10 cm
    # wide; a resolution check of the rock model, not a new parameter.
    "dirt_rocks_fine": (
        "dirt_rocks",
        dataclasses.replace(TERRAIN_CLASSES["dirt_rocks"], name="dirt_rocks_fine", cell_size_m=0.025),
    ),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=2)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--speeds", default="1.0,1.5")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--only", default="", help="comma-separated candidate names (default: all)")
    ap.add_argument("--exposure-ms", type=float, default=0.0, help="label camera exposure (ms); 0 = sharp frames")
    ap.add_argument("--work", type=Path, default=REPO / "runs" / "calibrate_terrain")
    ap.add_argument("--out", type=Path, default=HERE / "calibration.md")
    a = ap.parse_args()
    speeds = tuple(float(s) for s in a.speeds.split(","))
    names = [n for n in (a.only.split(",") if a.only else CANDIDATES) if n]
    if "dirt_rocks" not in names:
        names.append("dirt_rocks")  # the reference of every ratio
    t0 = time.time()
    camera = CameraSpec(exposure_s=a.exposure_ms / 1000.0) if a.exposure_ms else None
    grid = GridSpec(
        terrains=[CANDIDATES[n][1] for n in names], speeds_mps=speeds, runs=a.runs, seed=a.seed, camera=camera
    )
    results = simulate_grid(grid, a.work / "bags", overwrite=True, jobs=a.jobs)
    data, _ = build_dataset([p for p, _ in results], jobs=a.jobs)
    mean = {(t, v): float(np.mean(data.c3[(data.terrain == t) & (data.speed == v)])) for t in names for v in speeds}
    lines = [
        "# Terrain calibration probe (experiments/paper_reproduction/calibrate_terrain.py)",
        "",
        f"`python experiments/paper_reproduction/calibrate_terrain.py {' '.join(sys.argv[1:])}`: "
        f"{a.runs} trials per cell, seed {a.seed}; raw window C3 mean, and its ratio to dirt_rocks at the same speed "
        f"beside the paper's (Table I means). Wall time {time.time() - t0:.0f} s.",
        "",
        "| candidate | speed (m/s) | windows | share C3 > 0 | 75 % C3 | max C3 | mean C3 | / dirt_rocks (sim) "
        "| / dirt_rocks (paper) | sim / paper |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for n in names:
        cls = CANDIDATES[n][0]
        for v in speeds:
            cell = data.c3[(data.terrain == n) & (data.speed == v)]
            r_sim = mean[(n, v)] / mean[("dirt_rocks", v)]
            r_paper = paper_mean(cls, v) / paper_mean("dirt_rocks", v)
            lines.append(
                f"| {n} | {v:g} | {cell.size} | {np.mean(cell > 0):.2f} | {np.percentile(cell, 75):.4g} "
                f"| {cell.max():.4g} | {mean[(n, v)]:.4g} "
                f"| {r_sim:.3f} | {r_paper:.3f} | {r_sim / r_paper:.2f} |"
            )
    lines += ["", "Candidates:", ""]
    for n in names:
        spec = CANDIDATES[n][1]
        lines.append(f"- `{n}`: " + json.dumps({k: v for k, v in spec.to_dict().items() if k != "description"}))
    text = "\n".join(lines) + "\n"
    a.out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
