"""Seeds 0 and 1 of the 28-run all-classes fold averaged, on the terrain files gravel and rock (notes.md).

python experiments/generalisation/x28_check/ensemble_all_fold.py
"""

import json
import sys
from pathlib import Path

import numpy as np

from stability_nav.estimator.labels.dataset import load_dataset
from stability_nav.estimator.regression_metrics import regression_metrics
from stability_nav.estimator.runtime import StabilityEstimator

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[2]


def main() -> int:
    for p in (REPO / "runs" / "generalisation_x28" / "unseen.npz", HERE / "seed1" / "results.json"):
        if not p.is_file():
            print(f"ERROR: {p} not found; run the commands of notes.md first.", file=sys.stderr)
            return 2
    w = str(REPO / "runs" / "generalisation_x28")
    u = load_dataset(f"{w}/unseen.npz")
    nets = [StabilityEstimator.from_checkpoint(f"{w}/all_s{s}/imunet.pt", num_threads=1) for s in (0, 1)]
    r0 = json.loads((HERE / "results.json").read_text())
    r1 = json.loads((HERE / "seed1" / "results.json").read_text())
    feat = {}
    single = {}
    for r in (r0, r1):
        for row in r["rows"]:
            if row["held_out"].startswith("none"):
                for t, v in row["test"].items():
                    feat.setdefault(t, []).append(v["metrics"]["features"]["mse"])
                    single.setdefault(t, []).append(v["metrics"]["imunet"]["mse"])
    for t in ("gravel", "rock"):
        m = u.terrain == t
        p = np.mean([n.predict(u.X[m]) for n in nets], axis=0)
        e = regression_metrics(u.y[m], p)
        f = float(np.mean(feat[t]))
        print(
            f"{t}: single seeds {single[t]} ratios {[round(s / f, 2) for s in single[t]]}; features mean {f:.3g}; "
            f"2-seed ensemble MSE {e['mse']:.3g} ratio {e['mse'] / f:.2f} R2 {e['r2']:.3f} Spearman {e['spearman']:.3f}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
