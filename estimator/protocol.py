"""The paper's evaluation protocol: train on all terrains but one, test on the unseen one.

Train set: every terrain except ``test_terrain``, balanced to equal windows per speed level within each
terrain (paper IV-D), then split 85/15 into train/validation, stratified by binned ground truth. Test set: all
windows of ``test_terrain`` (all speeds, unbalanced). Models: the IMUNet estimator (pretrained on velocity
regression or from scratch; optionally with the velocity channels zeroed as an ablation) and the baselines of
``stability_nav.estimator.baselines``, all fitted on the same train split only.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from stability_nav.errors import DatasetError
from stability_nav.estimator.baselines import BASELINES
from stability_nav.estimator.checkpoint import Checkpoint
from stability_nav.estimator.labels.dataset import Dataset, balance_speeds, leave_one_terrain_out, stratified_split
from stability_nav.estimator.regression_metrics import group_table, regression_metrics
from stability_nav.estimator.runtime import StabilityEstimator
from stability_nav.estimator.train import Pretrained, TrainConfig, TrainResult, finetune_c3, input_range
from stability_nav.estimator.transform import NO_VELOCITY, InputTransform
from stability_nav.io.atomic import atomic_open


@dataclass(frozen=True)
class ProtocolConfig:
    """Leave-one-terrain-out protocol settings.

    Attributes:
        test_terrain: The unseen terrain (the paper: grass).
        balance: Balance speed levels within each training terrain.
        val_fraction: Validation share of the training terrains (paper: 15 %).
        n_bins: Ground-truth bins for the stratified split.
        seed: Seeds balancing and the split.
        train: Network training settings.
    """

    test_terrain: str = "grass"
    balance: bool = True
    val_fraction: float = 0.15
    n_bins: int = 10
    seed: int = 0
    train: TrainConfig = field(default_factory=TrainConfig)


@dataclass(frozen=True)
class Split:
    """The three parts of the protocol."""

    train: Dataset
    val: Dataset
    test: Dataset
    balance_summary: str


def split(data: Dataset, cfg: ProtocolConfig) -> Split:
    """Leave ``cfg.test_terrain`` out, balance the rest, and split it stratified by ground truth."""
    rest, test = leave_one_terrain_out(data, cfg.test_terrain)
    if len(rest) == 0:
        raise DatasetError(
            f"Holding out {cfg.test_terrain!r} leaves nothing to train on: it is the dataset's only terrain; "
            "build the dataset from several terrains (train on the others, test on this one)."
        )
    return split_given_test(rest, test, cfg)


def split_given_test(rest: Dataset, test: Dataset, cfg: ProtocolConfig) -> Split:
    """Balance ``rest`` (if ``cfg.balance``) and split it stratified into train/validation; ``test`` as given.

    Used by :func:`split` and to test on recordings of terrains outside the dataset (e.g. terrain files).
    """
    summary = ""
    if cfg.balance:
        rest, report = balance_speeds(rest, np.random.default_rng(cfg.seed))
        summary = report.summary()
    tr, va = stratified_split(rest.y, cfg.val_fraction, cfg.n_bins, rng=np.random.default_rng(cfg.seed + 1))
    return Split(train=_take(rest, tr), val=_take(rest, va), test=test, balance_summary=summary)


def _take(data: Dataset, idx: np.ndarray) -> Dataset:
    mask = np.zeros(len(data), bool)
    mask[idx] = True
    return data.subset(mask)


def without_velocity(X: np.ndarray) -> np.ndarray:
    """A copy of (N, 8, 200) windows with vx, vy set to 0 (the ablation's input, :data:`NO_VELOCITY`)."""
    return NO_VELOCITY.apply(X)


def train_estimator(
    parts: Split,
    cfg: ProtocolConfig,
    pretrained: Pretrained = None,
    *,
    zero_velocity: bool = False,
    arch: str = "imunet",
    progress=False,
) -> TrainResult:
    """Fine-tune (or train from scratch) the estimator on the protocol's train/validation split.

    The result records its input transform (zeroed vx, vy with ``zero_velocity``, the training set's velocity
    source, and with ``cfg.train.input_clip_percentile`` the clamp to the training windows' robust range), so
    its checkpoint scores raw windows correctly everywhere.
    """
    source = parts.train.metadata.get("velocity_source")
    transform = InputTransform(
        NO_VELOCITY.zero_channels if zero_velocity else (), None if source is None else str(source)
    )
    X_train = transform.apply(parts.train.X)
    res = finetune_c3(
        pretrained,
        X_train,
        parts.train.y,
        cfg.train,
        X_val=transform.apply(parts.val.X),
        y_val=parts.val.y,
        arch=arch,
        progress=progress,
    )
    return replace(res, input_transform=clamped(transform, X_train, cfg.train.input_clip_percentile))


def clamped(transform: InputTransform, X_train: np.ndarray, percentile: float | None) -> InputTransform:
    """``transform`` with the run-time clamp to :func:`~stability_nav.estimator.train.input_range` of the
    (transformed) training windows ``X_train`` (N, C, L); ``transform`` itself when ``percentile`` is None."""
    if percentile is None:
        return transform
    low, high = input_range(X_train, percentile)
    return replace(transform, clip_low=tuple(low.tolist()), clip_high=tuple(high.tolist()))


def fit_baselines(parts: Split, seed: int = 0) -> dict[str, object]:
    """Every baseline of :data:`~stability_nav.estimator.baselines.BASELINES`, fitted on the training split."""
    X, y = parts.train.X, parts.train.y
    return {name: make(seed).fit(X, y) for name, make in BASELINES.items()}


def evaluate(predictions: dict[str, np.ndarray], test: Dataset) -> dict:
    """Metrics of each model on the test set, overall and per terrain x speed.

    Returns:
        ``{"n_test": N, "metrics": {model: {mse, mae, r2, spearman, bias, ...}},
        "per_group": {model: [rows per terrain x speed]}}``.
    """
    groups = {"terrain": test.terrain, "speed": test.speed}
    return {
        "n_test": int(len(test)),
        "metrics": {k: regression_metrics(test.y, p) for k, p in predictions.items()},
        "per_group": {k: group_table(test.y, p, groups) for k, p in predictions.items()},
    }


def plot_errors(y_true: np.ndarray, y_pred: np.ndarray, path: str | Path, title: str = "") -> Path:
    """The paper's error-distribution figure: histogram of (prediction - ground truth) (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.2))
    ax.hist(np.asarray(y_pred) - np.asarray(y_true), bins=40, color="tab:blue", alpha=0.8)
    ax.axvline(0, color="k", lw=0.8)
    ax.set(xlabel="prediction - ground truth", ylabel="windows", title=title or "Stability score errors")
    return _save(fig, path)


def plot_predictions(
    y_true: np.ndarray, y_pred: np.ndarray, speed: np.ndarray, path: str | Path, title: str = ""
) -> Path:
    """The paper's prediction figure: predicted and ground-truth score per test window, sorted by speed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    order = np.lexsort((np.arange(len(speed)), speed))
    fig, ax = plt.subplots(figsize=(9, 3.2))
    ax.plot(np.asarray(y_true)[order], ".", ms=3, label="ground truth (C3 / C3_max)")
    ax.plot(np.asarray(y_pred)[order], ".", ms=3, label="predicted")
    ax.set(
        xlabel="test window (sorted by commanded speed)",
        ylabel="stability score",
        title=title or "Stability score on the unseen terrain",
    )
    ax.legend(loc="upper left")
    return _save(fig, path)


def _save(fig, path: str | Path) -> Path:
    import matplotlib.pyplot as plt

    fig.tight_layout()
    with atomic_open(path) as fh:
        fig.savefig(fh, format="png", dpi=120)
    plt.close(fig)
    return Path(path)


# --------------------------------------------------------------------------------------------------------
# Train and evaluate from a dataset (what ``stability-nav train`` / ``evaluate`` and the demo run)
# --------------------------------------------------------------------------------------------------------


def train_checkpoint(
    data: Dataset,
    cfg: ProtocolConfig,
    pretrained: Pretrained = None,
    *,
    zero_velocity: bool = False,
    arch: str = "imunet",
    training_data: dict | None = None,
    log: Callable[[str], None] = print,
) -> tuple[Checkpoint, TrainResult]:
    """Split ``data`` by the protocol, train the estimator and return its checkpoint (``c3_max`` of ``data``).

    ``training_data`` is recorded in the checkpoint beside the train terrains, the held-out terrain, the
    architecture, the ablation, the balancing and the dataset's C3 variant (``"c3"``; ``{"method": "paper"}``
    for a dataset that does not record one).
    """
    parts = split(data, cfg)
    log(
        f"train {len(parts.train)} / validation {len(parts.val)} windows from "
        f"{', '.join(sorted(set(parts.train.terrain)))}; held out: {cfg.test_terrain} ({len(parts.test)})"
    )
    res = train_estimator(parts, cfg, pretrained, zero_velocity=zero_velocity, arch=arch, progress=True)
    info = {
        **(training_data or {}),
        "train_terrains": sorted(set(parts.train.terrain)),
        "test_terrain": cfg.test_terrain,
        "arch": res.model.arch,
        "zero_velocity": zero_velocity,
        "balance": parts.balance_summary,
        "c3": dict(data.metadata.get("c3") or {"method": "paper"}),
    }
    return res.to_checkpoint(c3_max=data.c3_max, training_data=info), res


@dataclass(frozen=True)
class Evaluation:
    """An estimator scored on one terrain: the split, the predictions per model and the metrics."""

    terrain: str
    parts: Split
    predictions: dict[str, np.ndarray]
    metrics: dict


def evaluate_estimator(
    est: StabilityEstimator,
    data: Dataset,
    terrain: str,
    *,
    baselines: bool = True,
    seed: int = 0,
    log: Callable[[str], None] = print,
) -> Evaluation:
    """Score ``est`` on ``terrain``'s windows (relabelled with the model's C3_max), beside the baselines.

    Raises:
        DatasetError: The dataset's C3 exceeds the model's C3_max, or ``terrain`` is not in the dataset.
    """
    if est.c3_max is not None and float(data.c3.max()) > est.c3_max * (1 + 1e-9):
        raise DatasetError(
            f"Dataset has C3 up to {float(data.c3.max()):.4g}, above the model's C3_max "
            f"{est.c3_max:.4g}: its labels do not fit the model's [0, 1] scale; train a model that saw such data."
        )
    if est.c3_max is not None and abs(est.c3_max - data.c3_max) > 1e-9 * max(1.0, data.c3_max):
        log(f"note: relabelling the dataset with the model's C3_max {est.c3_max:.4f} (dataset: {data.c3_max:.4f})")
        data = data.with_c3_max(est.c3_max)
    seen = trained_on(est)
    if terrain in seen:
        log(
            f"note: leakage: the checkpoint was trained on {terrain!r} (its training terrains: {', '.join(seen)}); "
            "these scores measure fit, not generalisation to an unseen terrain"
        )
    if baselines and set(data.terrains) == {terrain}:
        raise DatasetError(
            f"{terrain!r} is the dataset's only terrain: the baselines have no other terrain to be fitted on; "
            "pass baselines=False (CLI --no-baselines) or a dataset with more terrains."
        )
    if baselines:
        parts = split(data, ProtocolConfig(test_terrain=terrain, seed=seed))
    else:
        rest, test = leave_one_terrain_out(data, terrain)
        parts = Split(train=rest, val=rest.subset(np.zeros(len(rest), bool)), test=test, balance_summary="")
    preds = {"model": est.predict(parts.test.X)}  # the checkpoint's input transform is applied inside
    if baselines:
        preds.update({k: m.predict(parts.test.X) for k, m in fit_baselines(parts, seed).items()})
    return Evaluation(terrain, parts, preds, {**evaluate(preds, parts.test), "seen_in_training": terrain in seen})


def trained_on(est: StabilityEstimator) -> list[str]:
    """Terrains the estimator's checkpoint was trained on (its ``training_data["train_terrains"]``), or []."""
    ckpt = est.checkpoint
    return [str(t) for t in (ckpt.training_data.get("train_terrains") or [])] if ckpt is not None else []


def write_evaluation(ev: Evaluation, out: str | Path, title: str) -> str:
    """Write ``metrics.md``, ``metrics.json`` and the paper's two figures into ``out``; return the Markdown."""
    from stability_nav.estimator.regression_metrics import format_markdown

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows = [
        {"model": k, **{m: v[m] for m in ("n", "mse", "mae", "r2", "spearman", "bias")}}
        for k, v in ev.metrics["metrics"].items()
    ]
    per = [
        {k: r[k] for k in ("terrain", "speed", "n", "mse", "mae", "mean_true", "mean_pred")}
        for r in ev.metrics["per_group"]["model"]
    ]
    text = f"# {title} on {ev.terrain}\n\n{format_markdown(rows)}\n\n## Per terrain x speed\n\n{format_markdown(per)}\n"
    _write_text(out / "metrics.md", text)
    _write_text(out / "metrics.json", json.dumps({"terrain": ev.terrain, **ev.metrics}, indent=2, default=float))
    test, pred = ev.parts.test, ev.predictions["model"]
    plot_errors(test.y, pred, out / "prediction_errors.png")
    plot_predictions(test.y, pred, test.speed, out / "predictions.png")
    return text


def _write_text(path: Path, text: str) -> None:
    with atomic_open(path, "w") as fh:
        fh.write(text)
