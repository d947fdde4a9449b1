"""How much does the run-time input clamp matter, and at which percentile? Every fold's saved networks, rescored.

    python experiments/generalisation/clamp_sensitivity.py [--work runs/generalisation] [--dataset D]
        [--results R] [--percentiles none,100,99.99,99.9,99.5] [--out DIR] [--overwrite]

Reads the networks ``run.py`` saved (``WORK/<fold>_s<seed>/imunet.pt``) and scores each fold's test windows again
with each clamp (:attr:`~stability_nav.estimator.checkpoint.InputTransform.clip_low`: every channel clamped to the
``100 - p`` .. ``p`` percentiles of that network's own training windows, as
:func:`~stability_nav.estimator.protocol.clamped` computes them; ``none``: no clamp). The weights are the same in
every column (the clamp acts at run time only), so the differences are the clamp's alone. Ratios are MSE over the
feature baseline's mean MSE over seeds from ``results.json`` (as in ``ensemble.md``); "ensemble" is the mean of the
seeds' clamped scores. The percentile was chosen on these held-out folds (99.9 is the best of the five on held-out
dirt with rocks, the one fold it changes), so this page is the evidence for the choice, not an independent test of
it. Writes ``clamp_sensitivity.md`` / ``.json`` to ``--out`` (existing ones replaced only with ``--overwrite``).
Inference only: a few minutes on 2 cores.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from stability_nav.estimator import protocol
from stability_nav.estimator.checkpoint import load_checkpoint
from stability_nav.estimator.labels.dataset import load_dataset
from stability_nav.estimator.runtime import StabilityEstimator
from stability_nav.estimator.train import TrainConfig

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import run as study  # noqa: E402 - the study's fold names, folders and option parsing
from run import ALL, slug  # noqa: E402

DEFAULT_PERCENTILES = "none,100,99.99,99.9,99.5"


def _estimator(path: Path, X_train: np.ndarray, percentile: float | None) -> StabilityEstimator:
    """The network at ``path`` with the clamp of ``percentile`` over its (transformed) training windows."""
    ckpt = load_checkpoint(path, expected_task="stability")
    plain = replace(ckpt.input_transform, clip_low=(), clip_high=())
    transform = protocol.clamped(plain, plain.apply(X_train), percentile)
    return StabilityEstimator(
        ckpt.build_model(), ckpt.mean, ckpt.std, ckpt.spec, checkpoint=ckpt, input_transform=transform
    )


def fold_rows(
    held_out: str, seeds: list[int], percentiles: list[float | None], data, unseen, table: dict, work: Path
) -> list[dict]:
    """Per test terrain of one fold: each clamp's single-network MSEs, ensemble MSE and R^2."""
    preds: dict[str, list[np.ndarray]] = {}  # percentile text -> per seed, the predictions on the test set
    for seed in seeds:
        cfg = protocol.ProtocolConfig(test_terrain=held_out, seed=seed, train=TrainConfig(seed=seed))
        parts = protocol.split_given_test(data, unseen, cfg) if held_out == ALL else protocol.split(data, cfg)
        for q in percentiles:
            est = _estimator(work / f"{slug(held_out)}_s{seed}" / "imunet.pt", parts.train.X, q)
            preds.setdefault(study._clip_text(q), []).append(est.predict(parts.test.X))
    test, rows = parts.test, []
    for terrain in sorted(set(test.terrain)):
        m = test.terrain == terrain
        y = test.y[m]
        feat = float(table[terrain]["models"]["features"]["mse"][0])
        row = {"terrain": terrain, "held_out": held_out, "n": int(m.sum()), "features_mse": feat, "clamp": {}}
        for q, per_seed in preds.items():
            ens = np.mean([p[m] for p in per_seed], axis=0)
            row["clamp"][q] = {
                "single_mse": [float(np.mean((p[m] - y) ** 2)) for p in per_seed],
                "ensemble_mse": float(np.mean((ens - y) ** 2)),
                "ensemble_r2": float(1.0 - np.mean((ens - y) ** 2) / max(float(np.var(y)), 1e-30)),
            }
        rows.append(row)
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, default=study.DEFAULT_WORK)
    ap.add_argument("--dataset", type=Path, default=study.DEFAULT_DATASET)
    ap.add_argument("--results", type=Path, default=HERE / "results.json")
    ap.add_argument("--percentiles", default=DEFAULT_PERCENTILES, help="comma-separated percentiles or none")
    ap.add_argument("--out", type=Path, default=HERE, help="folder for clamp_sensitivity.md / .json")
    ap.add_argument("--overwrite", action="store_true", help="replace the clamp_sensitivity.json already in --out")
    args = ap.parse_args(argv)
    try:
        percentiles = [study._clip_arg(p) for p in args.percentiles.split(",")]
    except argparse.ArgumentTypeError as err:
        print(f"ERROR: --percentiles: {err}", file=sys.stderr)
        return 2
    if (args.out / "clamp_sensitivity.json").exists() and not args.overwrite:
        print(
            f"ERROR: {args.out / 'clamp_sensitivity.json'} exists; pass --overwrite to replace it, or --out another "
            "folder.",
            file=sys.stderr,
        )
        return 2
    unseen_path = args.work / "unseen.npz"
    for p, what in ((args.results, "run.py's results"), (args.dataset, "the dataset"), (unseen_path, "unseen")):
        if not p.is_file():
            print(f"ERROR: {what} not found at {str(p)!r}; run experiments/generalisation/run.py.", file=sys.stderr)
            return 2
    results = json.loads(args.results.read_text())
    seeds = [int(s) for s in str(results["config"]["seeds"]).split(",")]
    table = results["summary"]
    data, unseen = load_dataset(args.dataset), load_dataset(unseen_path)
    rows = []
    for held_out in sorted({e["fold"] for e in table.values()}):
        missing = [p for s in seeds if not (p := args.work / f"{slug(held_out)}_s{s}" / "imunet.pt").is_file()]
        if missing:
            print(f"ERROR: checkpoint {str(missing[0])!r} is missing; rerun generalisation/run.py.", file=sys.stderr)
            return 2
        rows += fold_rows(held_out, seeds, percentiles, data, unseen, table, args.work)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "clamp_sensitivity.json").write_text(json.dumps({"seeds": seeds, "rows": rows}, indent=2) + "\n")
    names = [study._clip_text(q) for q in percentiles]
    lines = [
        "# The run-time input clamp: which percentile, and how much it matters",
        "",
        f"`python experiments/generalisation/clamp_sensitivity.py --percentiles {args.percentiles}`: the networks of "
        f"`run.py` (seeds {','.join(map(str, seeds))}), each scored with its inputs clamped to the given percentile "
        "range of its own training windows per channel (`none`: not clamped). Cells: single-network MSE / feature "
        "baseline MSE (mean over seeds), then the seed ensemble's ratio and R^2.",
        "",
        "| held-out terrain | n | " + " | ".join(f"clamp {n}: single / ensemble ratio, R^2" for n in names) + " |",
        "|---|---:|" + "---:|" * len(names),
    ]
    for r in rows:
        f = r["features_mse"]
        cells = [
            f"{np.mean(c['single_mse']) / f:.2f} / {c['ensemble_mse'] / f:.2f}, {c['ensemble_r2']:.2f}"
            for c in (r["clamp"][n] for n in names)
        ]
        lines.append(f"| {r['terrain']} | {r['n']} | " + " | ".join(cells) + " |")
    (args.out / "clamp_sensitivity.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
