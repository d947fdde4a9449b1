"""The paper's evaluation protocol: train on all terrains but one, test on the unseen one.

Train set: every terrain except ``test_terrain``, balanced to equal dataframes per speed level within each
terrain (paper IV-D), then split 85/15 into train/validation, stratified by binned ground truth. Test set: all
windows of ``test_terrain`` (all speeds, unbalanced). Models: the IMUNet estimator (pretrained on velocity
regression or from scratch; optionally with the velocity channels zeroed as an ablation) and the baselines of
``stability_nav.estimator.baselines``, all fitted on the same train split only.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from stability_nav.estimator.baselines import BandPowerBaseline, ConstantBaseline, FeatureBaseline
from stability_nav.estimator.checkpoint import NO_VELOCITY, InputTransform
from stability_nav.estimator.labels.dataset import Dataset, balance_speeds, leave_one_terrain_out, stratified_split
from stability_nav.estimator.metrics import group_table, regression_metrics
from stability_nav.estimator.train import Pretrained, TrainConfig, TrainResult, finetune_c3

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

    The result records its input transform (zeroed vx, vy with ``zero_velocity``, and the training set's
    velocity source), so its checkpoint scores raw windows correctly everywhere.
    """
    source = parts.train.metadata.get("velocity_source")
    transform = InputTransform(
        NO_VELOCITY.zero_channels if zero_velocity else (), None if source is None else str(source)
    )
    res = finetune_c3(
        pretrained,
        transform.apply(parts.train.X),
        parts.train.y,
        cfg.train,
        X_val=transform.apply(parts.val.X),
        y_val=parts.val.y,
        arch=arch,
        progress=progress,
    )
    return replace(res, input_transform=transform)


def fit_baselines(parts: Split, seed: int = 0) -> dict[str, object]:
    """The baselines, fitted on the training split: constant, band power (Castro et al.), IMU features."""
    X, y = parts.train.X, parts.train.y
    return {
        "constant": ConstantBaseline().fit(X, y),
        "bandpower": BandPowerBaseline().fit(X, y),
        "features": FeatureBaseline(seed=seed).fit(X, y),
    }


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
    ax.set(xlabel="prediction - ground truth", ylabel="dataframes", title=title or "Stability score errors")
    return _save(fig, path)


def plot_predictions(
    y_true: np.ndarray, y_pred: np.ndarray, speed: np.ndarray, path: str | Path, title: str = ""
) -> Path:
    """The paper's prediction figure: predicted and ground-truth score per test dataframe, sorted by speed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    order = np.lexsort((np.arange(len(speed)), speed))
    fig, ax = plt.subplots(figsize=(9, 3.2))
    ax.plot(np.asarray(y_true)[order], ".", ms=3, label="ground truth (C3 / C3_max)")
    ax.plot(np.asarray(y_pred)[order], ".", ms=3, label="predicted")
    ax.set(
        xlabel="test dataframe (sorted by commanded speed)",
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
