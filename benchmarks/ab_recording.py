"""Recording throughput of this checkout against another one, interleaved on the same machine (A/B).

On shared cores a single benchmark run moves by 10-30 % within minutes, so a speed-up measured against a results
file of another hour says little. This script records the same trial pair (dirt, 1.5 m/s, marker 7 m, the
camera size given; the first trial of a fresh process and the next, as ``bench_sim.py`` table 2) in fresh
processes, alternating the two checkouts round by round, and reports each one's median real-time factor and the
ratio of the medians. The bags of both are compared too (sha256 of each mcap), so a speed-up that changed the
bytes shows.

The other checkout is imported through this environment's editable install (``make install`` /
``pip install -e .``): its ``stability_nav``, ``envs``, ``estimator`` and ``planners`` folders take the place
of this one's in the install's package mapping, in the child process only. Make it with e.g.
``git worktree add /tmp/base <commit>``.

Usage: ``python benchmarks/ab_recording.py --baseline /tmp/base [--rounds 4] [--size 640x480]``
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]

#: The child: remap the editable install onto ``root``, record two trials, print their RTFs and bag digests.
_CHILD = r"""
import glob, hashlib, importlib, json, os, sys, tempfile, time
root, here, width, height = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
os.environ.setdefault("MUJOCO_GL", "egl")
pattern = "__editable___stability_nav*finder.py"
finders = [os.path.basename(q)[:-3] for d in sys.path for q in glob.glob(os.path.join(d, pattern))]
if not finders:
    sys.exit("no editable install of stability_nav in this environment (pip install -e .)")
finder = importlib.import_module(finders[0])
for key, path in list(finder.MAPPING.items()):
    finder.MAPPING[key] = os.path.join(root, os.path.relpath(path, here))
from stability_nav.envs.trial_bags import record_trial
from stability_nav.envs.trial import TrialConfig
from stability_nav.envs.world import CameraSpec
from stability_nav.marker import MarkerSpec
from stability_nav.terrain import TERRAIN_CLASSES
import stability_nav.envs.sim as sim_module
assert os.path.realpath(sim_module.__file__).startswith(os.path.realpath(root)), sim_module.__file__
out = []
for run in (0, 1):
    cfg = TrialConfig(terrain=TERRAIN_CLASSES["dirt"], speed_mps=1.5, run=run, marker=MarkerSpec(distance_m=7.0),
                      camera=CameraSpec(width=width, height=height))
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        path, summary = record_trial(cfg, d)
        rtf = summary.duration_s / (time.perf_counter() - t0)
        digest = [hashlib.sha256(f.read_bytes()).hexdigest() for f in sorted(path.glob("*.mcap"))]
    out.append({"rtf": rtf, "mcap_sha256": digest})
print(json.dumps(out))
"""


def _one(root: Path, width: int, height: int) -> list[dict]:
    env = {**os.environ, "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "1")}
    # -u -X faulthandler: a child that crashes shows where (and what it printed) instead of a bare exit status
    cmd = [sys.executable, "-u", "-X", "faulthandler", "-c", _CHILD, str(root), str(HERE), str(width), str(height)]
    done = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=tempfile.gettempdir(), check=False)
    if done.returncode != 0:
        last = ((done.stderr or done.stdout).strip().splitlines() or [f"exit status {done.returncode}"])[-1]
        sys.exit(f"ab_recording: the child for {root} failed: {last}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--baseline", type=Path, required=True, help="The other checkout (e.g. a git worktree).")
    ap.add_argument("--rounds", type=int, default=4, help="Rounds; each runs both checkouts once, in turn.")
    ap.add_argument("--size", default="640x480", help="Camera size WIDTHxHEIGHT (px).")
    args = ap.parse_args()
    if not (args.baseline / "envs" / "sim.py").is_file():
        sys.exit(f"ab_recording: {str(args.baseline)!r} is not a stability-nav checkout (no envs/sim.py).")
    try:
        width, height = (int(v) for v in args.size.lower().split("x"))
    except ValueError:
        sys.exit(f"ab_recording: --size {args.size!r} is not WIDTHxHEIGHT, e.g. 640x480.")
    if args.rounds < 1:
        sys.exit("ab_recording: --rounds must be at least 1.")
    load0 = os.getloadavg()
    runs: dict[str, list[list[dict]]] = {"baseline": [], "this": []}
    for k in range(args.rounds):
        order = (("baseline", args.baseline), ("this", HERE))
        for name, root in order if k % 2 == 0 else order[::-1]:
            runs[name].append(_one(root, width, height))
    med = {n: [statistics.median(r[i]["rtf"] for r in rs) for i in (0, 1)] for n, rs in runs.items()}
    same = all(
        r[i]["mcap_sha256"] == runs["this"][0][i]["mcap_sha256"] for rs in runs.values() for r in rs for i in (0, 1)
    )
    print(
        f"{width}x{height}, {args.rounds} rounds (alternating), load average {load0[0]:.1f} -> {os.getloadavg()[0]:.1f}"
    )
    print("| checkout | first trial RTF (median, range) | next trial RTF (median, range) |")
    print("|---|---:|---:|")
    for name, rs in runs.items():
        cells = [
            f"{med[name][i]:.2f} ({min(r[i]['rtf'] for r in rs):.2f}-{max(r[i]['rtf'] for r in rs):.2f})"
            for i in (0, 1)
        ]
        print(f"| {name} ({args.baseline if name == 'baseline' else HERE}) | {cells[0]} | {cells[1]} |")
    print(
        f"this / baseline: first {med['this'][0] / med['baseline'][0]:.2f}x, "
        f"next {med['this'][1] / med['baseline'][1]:.2f}x; "
        f"bags byte-identical across checkouts and rounds: {'yes' if same else 'NO'}"
    )


if __name__ == "__main__":
    main()
