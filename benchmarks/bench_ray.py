"""Scaling of the per-trial work from 1 to 2 workers: local process pool and a local Ray instance.

One small grid (4 terrains x 1 speed x 1 run, 424x240 camera, marker ``--marker-distance`` m ahead) is recorded
with ``simulate_grid`` four times, into fresh folders: ``jobs=1`` and ``jobs=2`` (process pool), then on a local
Ray instance started here with ``num_cpus=1`` and ``num_cpus=2`` (``cluster="auto"`` uses the session already
initialised in this process). Wall seconds and the speed-up of 2 workers over 1 are reported, and every run's
bags are checked byte for byte against the first run's. Ray is the optional extra ``stability-nav[cluster]``;
without it only the pool rows are measured.

Usage: ``python benchmarks/bench_ray.py [--marker-distance 5] [--out benchmarks/results/ray.md]``
"""

from __future__ import annotations

import argparse
import hashlib
import importlib.util
import os
import resource
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("OMP_NUM_THREADS", "1")

from stability_nav.envs.trial import TrialConfig
from stability_nav.envs.trial_bags import GridSpec, simulate_grid
from stability_nav.envs.world import CameraSpec
from stability_nav.marker import MarkerSpec
from stability_nav.terrain import TERRAIN_CLASSES


def _digests(folder: Path) -> dict[str, str]:
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file() and p.suffix in (".mcap", ".json")
    }


def _run(grid: GridSpec, out: Path, jobs: int, cluster: str | None) -> tuple[float, float]:
    """(wall s, CPU s of this process and its finished children, all threads)."""
    t0, c0 = time.perf_counter(), _cpu_s()
    simulate_grid(grid, out, jobs=jobs, cluster=cluster)
    return time.perf_counter() - t0, _cpu_s() - c0


def _cpu_s() -> float:
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--marker-distance", type=float, default=5.0)
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/ray.md"))
    a = ap.parse_args()
    base = TrialConfig(terrain=TERRAIN_CLASSES["dirt"], marker=MarkerSpec(distance_m=a.marker_distance))
    grid = GridSpec(
        terrains=list(TERRAIN_CLASSES.values()),
        speeds_mps=[1.0],
        camera=CameraSpec(width=424, height=240),
        base=base,
    )
    load0 = os.getloadavg()
    rows, ref = [], None
    with tempfile.TemporaryDirectory() as tmp:
        for jobs in (1, 2):
            out = Path(tmp) / f"pool{jobs}"
            rows.append((f"process pool, jobs={jobs}", *_run(grid, out, jobs, None)))
            ref = ref or _digests(out)
            assert _digests(out) == ref, "pool outputs differ"
        if importlib.util.find_spec("ray") is not None:
            import ray

            for cpus in (1, 2):
                ray.init(num_cpus=cpus, include_dashboard=False, log_to_driver=False)
                try:
                    out = Path(tmp) / f"ray{cpus}"
                    rows.append((f"local Ray, num_cpus={cpus}", *_run(grid, out, 1, "auto")))
                finally:
                    ray.shutdown()
                assert _digests(out) == ref, "Ray outputs differ from the local run"
    load1 = os.getloadavg()
    n = len(grid.trials())
    lines = [
        "# Per-trial work on 1 and 2 workers (`python benchmarks/bench_ray.py`)",
        "",
        f"{n} trials (every terrain at 1.0 m/s, 424x240 camera, marker {a.marker_distance:g} m); machine: "
        f"{os.cpu_count()} CPUs, load average {tuple(round(x, 1) for x in load0)} at the start and "
        f"{tuple(round(x, 1) for x in load1)} at the end. Every run's bags and trial.json are byte-identical "
        "to the first run's (checked).",
        "",
        f"One worker alone keeps {rows[0][2] / rows[0][1]:.1f} cores busy (the pool's jobs=1 run, in-process: CPU s "
        "of all its threads over wall s; Mesa rasterises on its own threads, the bag's writer thread develops, "
        "encodes and writes the frames), so on a machine of 2 cores a second worker can add little: the scaling "
        "of per-trial work shows where there are more cores than one worker fills.",
        "",
        "| backend | wall s | speed-up over 1 worker |",
        "|---|---:|---:|",
    ]
    for i, (name, t, _) in enumerate(rows):
        one = rows[i - 1][1] if i % 2 else t
        lines.append(f"| {name} | {t:.1f} | {one / t:.2f}x |")
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
