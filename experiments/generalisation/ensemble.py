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
``--overwrite``). ``--bootstrap N`` adds a 95 % interval to each ensemble ratio: the test windows resampled by
recording (whole trials, N times; windows of one trial overlap and share its events), the feature baseline
refitted per seed on the study's own split (:func:`run.fold_split`, same seed, same windows) so both models are
scored on each resample. ``--install-default`` ships the ensemble of the fold trained on all
four classes as the package's default estimator, with its model card. Inference only: a few minutes on 2 cores.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from stability_nav.estimator.checkpoint import ensemble_checkpoint, load_checkpoint, save_checkpoint
from stability_nav.estimator.labels.dataset import Dataset, load_dataset
from stability_nav.estimator.regression_metrics import regression_metrics, resample_runs
from stability_nav.estimator.runtime import StabilityEstimator

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import run as study  # noqa: E402 - the study's fold names, folder names and model card
from run import ALL, slug  # noqa: E402


def test_sets(
    dataset: Dataset, unseen: Dataset | None, held_out: str
) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """terrain -> (X (N, 8, 200), y (N,), run_id (N,)) of the fold's test windows (as ``protocol.split`` takes
    them); ``unseen`` is needed only for the terrain-file fold."""
    data = unseen if held_out == ALL else dataset
    names = sorted(set(data.terrain)) if held_out == ALL else [held_out]
    return {t: (data.X[data.terrain == t], data.y[data.terrain == t], data.run_id[data.terrain == t]) for t in names}


def _feature_predictions(
    results: dict, args: argparse.Namespace, held_out: str, seeds: list[int], data: Dataset, unseen: Dataset | None
) -> list[dict]:
    """Per seed, terrain -> the feature baseline's predictions on the fold's test windows, refitted on the
    study's split (gradient boosting with the seed: the numbers of ``results.json``)."""
    from stability_nav.estimator import protocol

    cfg = study.config_from_results(results)
    cfg.dataset, cfg.work = args.dataset, args.work
    out = []
    for s in seeds:
        task = study.fold_task(cfg, held_out, s, args.work / "unseen.npz", None)
        _, parts = study.fold_split(task, data, unseen if held_out == ALL else None)
        pred = protocol.fit_baselines(parts, s)["features"].predict(parts.test.X)
        out.append({t: pred[parts.test.terrain == t] for t in sorted(set(parts.test.terrain))})
    return out


def ratio_interval(
    y: np.ndarray, pred: np.ndarray, feature_preds: np.ndarray, run_id: np.ndarray, n: int, seed: int = 0
) -> list[float]:
    """95 % interval of MSE(pred) / mean over seeds of MSE(feature_preds), resampling whole recordings.

    Args:
        y, pred: (N,) labels and predictions.
        feature_preds: (S, N) the feature baseline's predictions, one row per seed.
        run_id: (N,) recording of each window; recordings are drawn with replacement, ``n`` times.
    """
    inverse, draws = resample_runs(run_id, n, np.random.default_rng(seed))
    n_runs = draws.shape[1]
    # per-recording sums of squared errors: a resample is a weighted sum over recordings
    sse = np.bincount(inverse, weights=(pred - y) ** 2, minlength=n_runs)
    fsse = np.stack([np.bincount(inverse, weights=(f - y) ** 2, minlength=n_runs) for f in feature_preds])
    ratios = (draws @ sse) / (draws @ fsse.T).mean(axis=1)
    return [float(q) for q in np.percentile(ratios, [2.5, 97.5])]


def _options(args: argparse.Namespace) -> str:
    """The non-default input options, as the results page's command shows them."""
    defaults = {"work": study.DEFAULT_WORK, "dataset": study.DEFAULT_DATASET, "results": HERE / "results.json"}
    defaults["out"] = HERE
    shown = "".join(f" --{k} {study._shown(getattr(args, k))}" for k, v in defaults.items() if getattr(args, k) != v)
    return shown + (f" --bootstrap {args.bootstrap}" if getattr(args, "bootstrap", 0) else "")


def _page(rows: list[dict], args: argparse.Namespace, seeds: list[int]) -> list[str]:
    """The lines of ``ensemble.md``."""
    columns = ["held-out terrain", "label sd", "single IMUNet MSE (mean ± sd)", "ratio", "ensemble MSE", "ratio"]
    columns += [*(["95 % interval"] if args.bootstrap else []), "ensemble R^2", "ensemble Spearman"]
    lines = [
        "# Seed ensemble of IMUNet against the feature baseline",
        "",
        f"`python experiments/generalisation/ensemble.py{_options(args)}`: the {len(seeds)} seeds' networks of each "
        "fold of "
        "`run.py` (results.json), their predictions averaged. Ratios are MSE / the feature baseline's mean MSE.",
        "",
        "| " + " | ".join(columns) + " |",
        "|---|" + "---:|" * (len(columns) - 1),
    ]
    for r in rows:
        s = np.asarray(r["single_mse"])
        e, f = r["ensemble"], r["features_mse"]
        interval = f" [{r['ratio_interval'][0]:.2f}, {r['ratio_interval'][1]:.2f}] |" if args.bootstrap else ""
        lines.append(
            f"| {r['terrain']} | {r['label_std']:.3f} | {s.mean():.3g} ± {s.std():.2g} | {s.mean() / f:.2f} | "
            f"{e['mse']:.3g} | {e['mse'] / f:.2f} |{interval} {e['r2']:.3f} | {e['spearman']:.3f} |"
        )
    if args.bootstrap:
        lines += [
            "",
            f"Intervals: {args.bootstrap} resamples of the test recordings (whole trials, with replacement), the "
            "ensemble against the feature baseline refitted per seed on the same split.",
        ]
    return lines


def _inputs(args: argparse.Namespace) -> tuple[dict, list[int]] | None:
    """``results.json`` and its seeds, once every input is checked (``None`` after a one-line error)."""
    if (args.out / "ensemble.json").exists() and not args.overwrite:
        print(
            f"ERROR: {args.out / 'ensemble.json'} exists; pass --overwrite to replace it, or --out another folder.",
            file=sys.stderr,
        )
        return None
    unseen = args.work / "unseen.npz"
    inputs = ((args.results, "run.py's results"), (args.dataset, "the dataset"), (unseen, "the unseen recordings"))
    for p, what in inputs:
        if not p.is_file():
            print(f"ERROR: {what} not found at {str(p)!r}; run experiments/generalisation/run.py.", file=sys.stderr)
            return None
    results = json.loads(args.results.read_text())
    seeds = [int(s) for s in str(results["config"]["seeds"]).split(",")]
    if len(seeds) < 2:
        print(
            f"ERROR: {args.results} has one seed ({seeds[0]}); an ensemble needs run.py --seeds with 2 or more.",
            file=sys.stderr,
        )
        return None
    if args.bootstrap < 0 or args.bootstrap > 100_000:
        print(f"ERROR: --bootstrap {args.bootstrap} must lie in 0..100000 resamples.", file=sys.stderr)
        return None
    return results, seeds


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
    ap.add_argument(
        "--bootstrap",
        type=int,
        default=0,
        metavar="N",
        help="resamples (by recording) for a 95%% interval of each ensemble ratio; 0: none",
    )
    args = ap.parse_args(argv)
    checked = _inputs(args)
    if checked is None:
        return 2
    results, seeds = checked
    table = results["summary"]
    rows = []
    folds = sorted({e["fold"] for e in table.values()})
    data = load_dataset(args.dataset)  # read once: every fold's test windows and the bootstrap's refits
    unseen = load_dataset(args.work / "unseen.npz") if ALL in folds else None
    for held_out in folds:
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
        feature_preds = _feature_predictions(results, args, held_out, seeds, data, unseen) if args.bootstrap else None
        for terrain, (X, y, run_id) in test_sets(data, unseen, held_out).items():
            preds = np.stack([n.predict(X) for n in nets])
            single = [regression_metrics(y, p) for p in preds]
            ens_pred = ensemble.predict(X)
            ens = regression_metrics(y, ens_pred)
            feat = float(np.mean(table[terrain]["models"]["features"]["mse"][0]))
            row = {
                "terrain": terrain,
                "held_out": held_out,
                "n": int(len(y)),
                "label_std": float(y.std()),
                "single_mse": [m["mse"] for m in single],
                "ensemble": ens,
                "features_mse": feat,
            }
            if feature_preds is not None:
                fp = np.stack([f[terrain] for f in feature_preds])
                row["ratio_interval"] = ratio_interval(y, ens_pred, fp, run_id, args.bootstrap, seed=0)
                row["features_mse_refit"] = float(np.mean((fp - y) ** 2))
            rows.append(row)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "ensemble.json").write_text(json.dumps({"seeds": seeds, "rows": rows}, indent=2))
    lines = _page(rows, args, seeds)
    (args.out / "ensemble.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    if args.install_default:
        card = study.model_card(table, results["rows"], study.config_from_results(results), ensemble_rows=rows)
        study.install_default(args.work / f"{slug(ALL)}_ensemble.pt", card)
    return 0


if __name__ == "__main__":
    sys.exit(main())
