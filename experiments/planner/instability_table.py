"""Measure the per-class, per-speed instability table r(class, v) that turns terrain maps into cost maps.

For each terrain class and speed level, simulate straight constant-speed field trials (physics only, no camera)
into memory (:class:`~stability_nav.envs.sim.MemorySink`), cut the recording into the estimator's 8 x 200
windows with :func:`~stability_nav.estimator.labels.windows.make_windows` (``WINDOW_SPEC``, stride
``WINDOW_STRIDE`` unless ``--stride``; velocity channels from the simulated odometry), keep the cruising windows
(mean forward speed within 15 % of the command: no ramps or stops) and take the shipped estimator's mean
prediction (:func:`~stability_nav.planners.table.table_from_windows`).

    python experiments/planner/instability_table.py --runs 2 --out planners/tables/provisional.json

Writes the table JSON with its provenance (estimator, seeds, runs, window cutting, windows per cell, command).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

import numpy as np

from stability_nav.estimator.labels.windows import WindowConfig, make_windows
from stability_nav.planners.table import table_from_windows
from stability_nav.spec import WINDOW_SPEC, WINDOW_STRIDE
from stability_nav.terrain import TERRAIN_CLASSES

SPEEDS_MPS = (0.25, 0.5, 0.75, 1.0, 1.25, 1.5)

#: A window is "cruising" when its mean forward speed is within this fraction of the commanded speed.
CRUISE_TOLERANCE = 0.15


def cruise_windows(recording, speed_mps: float, stride: int) -> np.ndarray:
    """(N, 8, 200) windows of a trial recording whose mean forward speed is within 15 % of ``speed_mps``."""
    w = make_windows(recording, WindowConfig(stride=stride), velocity_source="odom")
    return w.X[np.abs(w.speed - speed_mps) < CRUISE_TOLERANCE * speed_mps]


def _git_commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=2, help="trials per class x speed")
    ap.add_argument("--seed", type=int, default=100, help="trial-grid seed (surfaces differ from the training set)")
    ap.add_argument("--stride", type=int, default=WINDOW_STRIDE, help="window stride (samples)")
    ap.add_argument("--out", default="planners/tables/provisional.json")
    args = ap.parse_args(argv)
    os.environ.setdefault("MUJOCO_GL", "egl")
    from stability_nav.envs.sim import MemorySink
    from stability_nav.envs.trial import TrialConfig, run_trial

    windows: dict[tuple[str, float], np.ndarray] = {}
    t0 = time.perf_counter()
    for name, spec in TERRAIN_CLASSES.items():
        for v in SPEEDS_MPS:
            parts = []
            for run in range(args.runs):
                sink = MemorySink()
                run_trial(TrialConfig(terrain=spec, speed_mps=v, seed=args.seed, run=run, render=False), sink)
                parts.append(cruise_windows(sink.recording(source=f"{name}_{v}_r{run}"), v, args.stride))
            windows[(name, v)] = np.concatenate(parts)
            print(f"{name} {v:.2f} m/s: {len(windows[(name, v)])} windows ({time.perf_counter() - t0:.0f} s)")
    wall = time.perf_counter() - t0
    table = table_from_windows(
        windows,
        data=(
            f"simulated straight trials (stability_nav.envs.trial), physics only, seed {args.seed}, "
            f"{args.runs} runs per cell, recorded in memory"
        ),
        window_cutting=(
            f"stability_nav.estimator.labels.windows.make_windows: {WINDOW_SPEC.n_channels} x {WINDOW_SPEC.length} "
            f"at {WINDOW_SPEC.rate_hz:g} Hz, stride {args.stride} samples, velocity_source 'odom'; cruise windows "
            f"only (mean vx within {CRUISE_TOLERANCE:.0%} of the command)"
        ),
        command="python " + " ".join(sys.argv),
        git_commit=_git_commit(),
        measured=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        wall_s=round(wall, 1),
        estimator_weights="stability_nav/estimator/weights/default.pt (load_default)",
    )
    table.save(args.out)
    print(f"wrote {args.out} ({wall:.0f} s)")
    for i, c in enumerate(table.classes):
        print(c, " ".join(f"{x:.3f}" for x in table.instability[i]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
