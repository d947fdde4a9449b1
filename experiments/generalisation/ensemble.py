"""Does averaging the seeds' IMUNets close the gap to the feature baseline? Seed ensembles of every fold.

    python experiments/generalisation/ensemble.py [--work runs/generalisation] [--dataset D] [--results R]
        [--out DIR] [--overwrite] [--install-default]

Reads the checkpoints ``run.py`` saved (``WORK/<fold>_s<seed>/imunet.pt``, the paper's architecture with the
generalisation recipe), joins each fold's seeds into one deep-ensemble checkpoint
(:func:`~stability_nav.estimator.checkpoint.ensemble_checkpoint`, ``WORK/<fold>_ensemble.pt``: the mean of the
networks' scores, no training) and, per held-out terrain, compares the MSE of each single network (mean ± sd over
seeds) with the ensemble's (scored through :class:`~stability_nav.estimator.runtime.StabilityEstimator`, as users
run it), against the feature baseline's mean MSE from ``results.json`` (same folds, same test windows). Writes
``ensemble.md`` and ``ensemble.json`` to ``--out`` (default this folder; existing ones are replaced only with
``--overwrite``). ``--install-default`` ships the ensemble of the fold trained on all
four classes as the package's default estimator, with its model card. Inference only: a few minutes on 2 cores.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from stability_nav.estimator.checkpoint import ensemble_checkpoint, load_checkpoint, save_checkpoint
from stability_nav.estimator.labels.dataset import load_dataset
from stability_nav.estimator.metrics import regression_metrics
from stability_nav.estimator.runtime import StabilityEstimator

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import run as study  # noqa: E402 - the study's fold names, folder names and model card
from run import ALL, slug  # noqa: E402


def test_sets(dataset: Path, unseen: Path, held_out: str) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """terrain -> (X (N, 8, 200), y (N,)) of the fold's test windows (as ``protocol.split`` takes them)."""
    data = load_dataset(unseen if held_out == ALL else dataset)
    names = sorted(set(data.terrain)) if held_out == ALL else [held_out]
    return {t: (data.X[data.terrain == t], data.y[data.terrain == t]) for t in names}


def _options(args: argparse.Namespace) -> str:
    """The non-default input options, as the results page's command shows them."""
    defaults = {"work": study.DEFAULT_WORK, "dataset": study.DEFAULT_DATASET, "results": HERE / "results.json"}
    defaults["out"] = HERE
    return "".join(f" --{k} {study._shown(getattr(args, k))}" for k, v in defaults.items() if getattr(args, k) != v)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, default=study.DEFAULT_WORK)
    ap.add_argument("--dataset", type=Path, default=study.DEFAULT_DATASET)
    ap.add_argument("--results", type=Path, default=HERE / "results.json")
    ap.add_argument("--out", type=Path, default=HERE, help="folder for ensemble.md / ensemble.json")
    ap.add_argument("--overwrite", action="store_true", help="replace the ensemble.json already in --out")
    ap.add_argument(
        "--install-default", action="store_true", help="ship the all-classes fold's seed ensemble as the default"
    )
    args = ap.parse_args(argv)
    if (args.out / "ensemble.json").exists() and not args.overwrite:
        print(
            f"ERROR: {args.out / 'ensemble.json'} exists; pass --overwrite to replace it, or --out another folder.",
            file=sys.stderr,
        )
        return 2
    unseen = args.work / "unseen.npz"
    inputs = ((args.results, "run.py's results"), (args.dataset, "the dataset"), (unseen, "the unseen recordings"))
    for p, what in inputs:
        if not p.is_file():
            print(f"ERROR: {what} not found at {str(p)!r}; run experiments/generalisation/run.py.", file=sys.stderr)
            return 2
    results = json.loads(args.results.read_text())
    seeds = [int(s) for s in str(results["config"]["seeds"]).split(",")]
    if len(seeds) < 2:
        print(
            f"ERROR: {args.results} has one seed ({seeds[0]}); an ensemble needs run.py --seeds with 2 or more.",
            file=sys.stderr,
        )
        return 2
    table = results["summary"]
    rows = []
    for held_out in sorted({e["fold"] for e in table.values()}):
        ckpts = [args.work / f"{slug(held_out)}_s{s}" / "imunet.pt" for s in seeds]
        missing = [str(c) for c in ckpts if not c.is_file()]
        if missing:
            print(f"ERROR: checkpoint {missing[0]!r} is missing; rerun generalisation/run.py.", file=sys.stderr)
            return 2
        nets = [StabilityEstimator.from_checkpoint(c) for c in ckpts]
        members = [load_checkpoint(c) for c in ckpts]
        info = {"held_out": held_out, "seeds": seeds, "members": [study._shown(c) for c in ckpts]}
        ens_path = save_checkpoint(args.work / f"{slug(held_out)}_ensemble.pt", ensemble_checkpoint(members, info))
        ensemble = StabilityEstimator.from_checkpoint(ens_path)
        for terrain, (X, y) in test_sets(args.dataset, args.work / "unseen.npz", held_out).items():
            preds = np.stack([n.predict(X) for n in nets])
            single = [regression_metrics(y, p) for p in preds]
            ens = regression_metrics(y, ensemble.predict(X))
            feat = float(np.mean(table[terrain]["models"]["features"]["mse"][0]))
            rows.append(
                {
                    "terrain": terrain,
                    "held_out": held_out,
                    "n": int(len(y)),
                    "label_std": float(y.std()),
                    "single_mse": [m["mse"] for m in single],
                    "ensemble": ens,
                    "features_mse": feat,
                }
            )
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "ensemble.json").write_text(json.dumps({"seeds": seeds, "rows": rows}, indent=2))
    lines = [
        "# Seed ensemble of IMUNet against the feature baseline",
        "",
        f"`python experiments/generalisation/ensemble.py{_options(args)}`: the {len(seeds)} seeds' networks of each "
        "fold of "
        "`run.py` (results.json), their predictions averaged. Ratios are MSE / the feature baseline's mean MSE.",
        "",
        "| held-out terrain | label sd | single IMUNet MSE (mean ± sd) | ratio | ensemble MSE | ratio | ensemble R^2 | "
        "ensemble Spearman |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        s = np.asarray(r["single_mse"])
        e, f = r["ensemble"], r["features_mse"]
        lines.append(
            f"| {r['terrain']} | {r['label_std']:.3f} | {s.mean():.3g} ± {s.std():.2g} | {s.mean() / f:.2f} | "
            f"{e['mse']:.3g} | {e['mse'] / f:.2f} | {e['r2']:.3f} | {e['spearman']:.3f} |"
        )
    (args.out / "ensemble.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    if args.install_default:
        card = study.model_card(table, results["rows"], study.config_from_results(results), ensemble_rows=rows)
        study.install_default(args.work / f"{slug(ALL)}_ensemble.pt", card)
    return 0


if __name__ == "__main__":
    sys.exit(main())
