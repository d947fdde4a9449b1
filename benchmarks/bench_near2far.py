"""Benchmark of the near-to-far cost map: building a large map from a sensed elevation grid.

For each map size (squares at the model's cell size, default 0.1 m) it builds, in one process per size (so the
peak resident memory is that map's alone):

1. an elevation grid: a seeded random surface (a sum of Gaussian bumps over a gentle slope, heights in m) with
   an unsensed share (cells outside a few sensed corridors are NaN), the input ``costmap build --near2far`` reads;
2. the near-to-far cost map over it (:func:`stability_nav.planners.run.predicted_costmap`, what
   ``stability-nav costmap build --near2far MODEL --elevation MAP`` runs), every speed level of the model;
3. the baseline measured in the same process: the plainest classical roughness layer over the whole map, the
   sliding-window standard deviation of the heights in each cell's patch (``scipy.ndimage.uniform_filter``; not
   detrended, unlike :func:`~stability_nav.estimator.near2far.evaluate.roughness`, whose per-patch plane fit is
   the baseline of the model's accuracy, not of its speed).

The model is an untrained :class:`~stability_nav.estimator.near2far.model.Near2FarNet` of the default size
(seeded): the time of a forward pass does not depend on its weights. Reports wall time, cells per second, the
ratio to the baseline and the peak RSS of the process.

    OMP_NUM_THREADS=1 python benchmarks/bench_near2far.py [--sizes 50 100] [--resolution 0.1] [--threads 1]

Writes ``benchmarks/results/near2far.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"


def elevation_grid(size_m: float, resolution_m: float, seed: int = 0):
    """A seeded elevation :class:`~stability_nav.grid.Grid` of ``size_m`` square (m) with unsensed cells (NaN)."""
    from scipy.ndimage import gaussian_filter

    from stability_nav.grid import Grid

    rng = np.random.default_rng(seed)
    n = int(round(size_m / resolution_m)) + 1
    z = gaussian_filter(rng.normal(0.0, 1.0, (n, n)), sigma=0.3 / resolution_m)
    z *= 0.05 / max(float(z.std()), 1e-9)  # 5 cm rms bumps of ~0.3 m
    yy, xx = np.mgrid[0:n, 0:n] * resolution_m
    z += 0.02 * xx  # a 2 % slope
    sensed = np.zeros((n, n), bool)
    for r in rng.integers(0, n, 6):  # sensed corridors, 8 m wide, along x and y
        half = int(4.0 / resolution_m)
        sensed[max(0, r - half) : r + half] = True
        sensed[:, max(0, r - half) : r + half] = True
    z[~sensed] = np.nan
    return Grid(resolution_m=resolution_m, origin_m=(0.0, 0.0), layers={"elevation": z.astype(np.float32)})


def roughness_map(z: np.ndarray, patch_cells: int) -> np.ndarray:
    """(H, W) standard deviation of the heights in each cell's ``P x P`` patch (m), NaN-aware, sliding window."""
    from scipy.ndimage import uniform_filter

    known = np.isfinite(z)
    v = np.where(known, z, 0.0).astype(np.float64)
    k = uniform_filter(known.astype(np.float64), patch_cells, mode="constant")
    m1 = uniform_filter(v, patch_cells, mode="constant")
    m2 = uniform_filter(v * v, patch_cells, mode="constant")
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = m1 / k
        return np.sqrt(np.maximum(m2 / k - mean * mean, 0.0))


def measure(size_m: float, resolution_m: float, threads: int) -> dict:
    """One size, in this process: build times (s), throughput and peak RSS (MB)."""
    import torch

    from stability_nav.estimator.near2far.model import InputSpec, Near2FarModel, Near2FarNet
    from stability_nav.planners.run import predicted_costmap

    torch.set_num_threads(threads)
    with torch.random.fork_rng():
        torch.manual_seed(0)
        model = Near2FarModel(net=Near2FarNet(), spec=InputSpec(resolution_m=resolution_m))
    grid = elevation_grid(size_m, resolution_m)
    z = grid.layers["elevation"]
    t0 = time.perf_counter()
    rough = roughness_map(z, model.patch_cells)
    baseline_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    cm = predicted_costmap(model, grid)
    build_s = time.perf_counter() - t0
    cells = int(z.size)
    return {
        "size_m": size_m,
        "resolution_m": resolution_m,
        "cells": cells,
        "speed_levels": len(cm.speeds_mps),
        "sensed_share": float(np.isfinite(z).mean()),
        "known_share": float(np.isfinite(cm.instability[0]).mean()),
        "build_s": build_s,
        "baseline_s": baseline_s,
        "ratio": build_s / baseline_s,
        "mcells_per_s": cells * len(cm.speeds_mps) / build_s / 1e6,
        "baseline_finite": bool(np.isfinite(rough).any()),
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", type=float, nargs="+", default=[50.0, 100.0], help="map sides (m)")
    ap.add_argument("--resolution", type=float, default=0.1, help="cell size (m)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--one", type=float, default=None, help=argparse.SUPPRESS)  # a child process: one size
    ap.add_argument("--out", type=Path, default=RESULTS / "near2far.md")
    a = ap.parse_args(argv)
    if a.one is not None:
        print(json.dumps(measure(a.one, a.resolution, a.threads)))
        return 0
    load = os.getloadavg()
    rows = []
    for size in a.sizes:
        cmd = [sys.executable, __file__, "--one", str(size), "--resolution", str(a.resolution)]
        cmd += ["--threads", str(a.threads)]
        res = subprocess.run(cmd, check=True, capture_output=True, text=True)
        rows.append(json.loads(res.stdout.strip().splitlines()[-1]))
        print(rows[-1], flush=True)
    lines = [
        "# Near-to-far cost map build — world: a seeded random elevation surface (5 cm rms bumps, 2 % slope, "
        "sensed corridors); model: an untrained default Near2FarNet (timing only); command: "
        f"`OMP_NUM_THREADS={a.threads} python benchmarks/bench_near2far.py --sizes "
        f"{' '.join(f'{s:g}' for s in a.sizes)} --resolution {a.resolution:g} --threads {a.threads}`",
        "",
        f"Machine: {os.cpu_count()} CPUs; load average (1, 5, 15 min) before {tuple(round(x, 1) for x in load)}, "
        f"after {tuple(round(x, 1) for x in os.getloadavg())} (other processes share the CPUs). One process per "
        "size; baseline: the sliding-window roughness (height standard deviation per patch) of the same map in the "
        "same process.",
        "",
        "| map (m) | cells | speed levels | sensed | predicted | build (s) | Mcell-levels/s | roughness baseline (s) | "
        "build / baseline | peak RSS (MB) |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['size_m']:g} x {r['size_m']:g} at {r['resolution_m']:g} | {r['cells']} | {r['speed_levels']} | "
            f"{r['sensed_share']:.0%} | {r['known_share']:.0%} | {r['build_s']:.2f} | {r['mcells_per_s']:.2f} | "
            f"{r['baseline_s']:.3f} | {r['ratio']:.0f} | {r['peak_rss_mb']:.0f} |"
        )
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
