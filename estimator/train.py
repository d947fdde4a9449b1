"""Training: velocity pretraining on 6-channel IMU windows, then C3 fine-tuning on 8-channel windows.

The paper's settings are :class:`TrainConfig`'s defaults: 100 epochs, batch 32, Adam with lr 1e-4, MSE
loss, dropout 0.5 (in the model), 15 % validation. ``TrainConfig(mirror=True)`` adds each training window's
left-right mirror image (:func:`mirror_windows`; the label is unchanged, since terrain has no handedness);
``TrainConfig(time_shift=True)`` then adds a copy of every such window rolled circularly along time by a random
quarter to three quarters of its length (:func:`time_shift_windows`; a window's C3 does not depend on where in it
a bump falls). Both keep the normalisation statistics of the real windows, the ones the runtime sees.
:func:`fit` keeps the weights of the epoch with the lowest validation loss (in memory) and restores them at the end.

Normalisation: per-channel mean/std over all samples and time steps of the *training* windows only
(:func:`channel_stats`); the network is trained on ``(x - mean) / std`` and the statistics travel with
the model in :class:`TrainResult` and the checkpoint.

Determinism: for a given seed, data and thread count the run is repeatable on CPU: the seed drives
``torch.manual_seed`` (initialisation, dropout) inside :func:`torch.random.fork_rng`, so the caller's
global RNG state is left untouched, and a seeded ``torch.Generator`` drives the DataLoader shuffling.

Validation split: pass explicit ``X_val, y_val`` (e.g. from
:func:`stability_nav.estimator.labels.dataset.stratified_split`, or a held-out run set). When none is passed,
:func:`finetune_c3` splits off ``cfg.val_fraction`` with that same stratified split (seeded by
``cfg.seed``) and :func:`pretrain_velocity` with :func:`random_split` (velocity targets are 2-D).
"""

from __future__ import annotations

import contextlib
import copy
import os
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn
from torch.utils.data import DataLoader, TensorDataset
from tqdm.auto import tqdm

from stability_nav.errors import ConfigError, DatasetError
from stability_nav.estimator.baselines import FEATURE_NAMES, window_features
from stability_nav.estimator.checkpoint import (
    PRETRAIN_SPEC,
    Checkpoint,
    checkpoint_from_model,
    load_checkpoint,
)
from stability_nav.estimator.models import (
    OUTPUT_ACTIVATIONS,
    EstimatorNet,
    build_model,
    replace_head,
    validate_windows,
    widen_stem,
)
from stability_nav.estimator.transform import InputTransform
from stability_nav.limits import check_setting
from stability_nav.spec import MIRROR_CHANNELS, WINDOW_SPEC

#: Channel std below this is treated as constant: the channel is only centred (std set to 1).
MIN_STD = 1e-6


def mirror_windows(X: np.ndarray, channels: tuple[str, ...] = WINDOW_SPEC.channels) -> np.ndarray:
    """A copy of windows ``(N, C, L)`` reflected left-right (body frame y -> -y).

    The channels of :data:`~stability_nav.spec.MIRROR_CHANNELS` present in ``channels`` change sign: driving
    the mirror image of a terrain gives these readings, and the same stability.
    """
    out = np.array(X, copy=True)
    flip = [i for i, c in enumerate(channels) if c in MIRROR_CHANNELS]
    out[:, flip] *= -1
    return out


#: Circular time shifts of :func:`time_shift_windows`, as fractions of the window length (both ends included).
TIME_SHIFT_RANGE = (0.25, 0.75)


def time_shift_windows(
    X: np.ndarray, rng: np.random.Generator, shift_range: tuple[float, float] = TIME_SHIFT_RANGE
) -> np.ndarray:
    """A copy of windows ``(N, C, L)``, each rolled circularly along time by its own random number of samples.

    Shifts are drawn uniformly from ``round(shift_range[0] * L) .. round(shift_range[1] * L)`` samples (50..150
    for the 200-sample window, 0.25-0.75 s); every channel of a window moves together.

    Args:
        X: (N, C, L) windows.
        rng: Seeded generator for the shifts (one draw of N integers).
        shift_range: (low, high) fractions of L, 0 <= low <= high <= 1.
    """
    X = np.asarray(X)
    n, length = X.shape[0], X.shape[-1]
    low, high = (round(f * length) for f in shift_range)
    shift = rng.integers(low, high + 1, n)
    idx = (np.arange(length)[None, :] - shift[:, None]) % length
    return np.take_along_axis(X, idx[:, None, :], axis=-1)


@dataclass
class TrainConfig:
    """Training settings (defaults: the paper's).

    Attributes:
        epochs: Passes over the training set.
        batch_size: Mini-batch size.
        lr: Adam learning rate.
        weight_decay: Adam weight decay (L2), 0 in the paper.
        val_fraction: Validation share, used only when no explicit validation set is passed.
        seed: Seeds initialisation, dropout, shuffling and the fallback split.
        num_threads: torch intra-op threads during training (None: leave as is).
        device: torch device, e.g. ``"cpu"`` or ``"cuda"``.
        eval_batch_size: Batch size for validation passes.
        mirror: Train on the training windows plus their left-right mirror images (:func:`mirror_windows`),
            with the normalisation of the original windows (C3 fine-tuning only; ``n_train`` counts the
            original windows); validation windows are left as they are.
        time_shift: Also add a circularly time-shifted copy of every training window (after mirroring, when
            ``mirror``), shifts drawn by ``numpy.random.default_rng(seed)`` (:func:`time_shift_windows`); same
            normalisation and ``n_train`` rule as ``mirror``.
        time_shift_copies: How many shifted copies of every window ``time_shift`` adds (each with its own shifts,
            drawn one after the other from the same generator; 1 is the shipped recipe).
        output_activation: Output of the C3 head during fine-tuning (a key of
            :data:`~stability_nav.estimator.models.OUTPUT_ACTIVATIONS`): ``"sigmoid"`` (the paper's range) or
            ``"identity"`` (plain regression; the runtime clips scores to [0, 1]). The sigmoid's gradient vanishes
            as a prediction nears 0, where many C3 labels lie, so the identity head learns the zeros faster.
        average_from_epoch: If given (1-based), the result is the equal-weight average of the weights at the end
            of this epoch and of every later one (stochastic weight averaging, Izmailov et al. 2018; averaging
            over a training run is what SWAD, Cha et al. 2021, found to generalise to unseen domains), with the
            BatchNorm statistics recomputed on the training set, instead of the best-validation epoch. The
            validation loss of single epochs is noisy (a few hundred windows): it can pick an early epoch.
        input_clip_percentile: If given (in [50, 100] %), the checkpoint clamps run-time windows to the training
            windows' per-channel ``100 - p`` .. ``p`` percentiles (:func:`input_range`, recorded in its
            :class:`~stability_nav.estimator.transform.InputTransform`); None (the paper's) clamps nothing.
            Training itself is unchanged. A network that learned "more shaking, higher C3" on grass and dirt
            extrapolates that line to the 2-3x larger accelerations of rock impacts; clamped at 99.9 % it
            over-predicts held-out dirt with rocks far less (``experiments/generalisation``).
    """

    epochs: int = 100
    batch_size: int = 32
    lr: float = 1e-4
    weight_decay: float = 0.0
    val_fraction: float = 0.15
    seed: int = 0
    num_threads: int | None = None
    device: str = "cpu"
    eval_batch_size: int = 256
    mirror: bool = False
    time_shift: bool = False
    time_shift_copies: int = 1
    output_activation: str = "sigmoid"
    average_from_epoch: int | None = None
    input_clip_percentile: float | None = None

    def validate(self) -> None:
        """Raise ConfigError on an unusable setting."""
        if self.average_from_epoch is not None and self.average_from_epoch > self.epochs:
            raise ConfigError(
                f"TrainConfig.average_from_epoch = {self.average_from_epoch} is after the last epoch "
                f"({self.epochs}); average from an epoch <= epochs."
            )
        if self.output_activation not in OUTPUT_ACTIVATIONS:
            raise ConfigError(
                f"TrainConfig.output_activation = {self.output_activation!r}; use one of {sorted(OUTPUT_ACTIVATIONS)}."
            )
        ranges = {
            "epochs": "epochs",
            "batch_size": "batch_size",
            "lr": "lr",
            "weight_decay": "weight_decay",
            "val_fraction": "val_fraction",
            "seed": "seed",
            "eval_batch_size": "batch_size",
            "num_threads": "threads",
            "time_shift_copies": "time_shift_copies",
            "average_from_epoch": "epochs",
            "input_clip_percentile": "clip_percentile",
        }
        for name, key in ranges.items():
            if getattr(self, name) is not None:
                check_setting(f"TrainConfig.{name}", getattr(self, name), key)
        if self.device.startswith("cuda") and not torch.cuda.is_available():
            raise ConfigError(f"TrainConfig.device = {self.device!r} but no CUDA device is available; use 'cpu'.")


@dataclass(frozen=True)
class EpochLog:
    """What :func:`fit` reports after each epoch (``epoch`` is 0-based)."""

    epoch: int
    train_loss: float
    val_loss: float
    best_val_loss: float
    is_best: bool
    seconds: float


@dataclass
class TrainResult:
    """Outcome of :func:`fit`.

    Attributes:
        model: The network with the best-validation weights, in eval mode, on CPU.
        mean: (C,) float32 training-set channel mean (input units).
        std: (C,) float32 training-set channel std.
        train_losses: Mean training MSE per epoch (train mode, with dropout).
        val_losses: Validation MSE per epoch (eval mode).
        best_epoch: 0-based index of the restored epoch (``argmin(val_losses)``; the last one when
            ``average_from_epoch`` averages the weights).
        best_val_loss: ``val_losses[best_epoch]`` (the averaged weights' validation loss when averaging).
        n_train: Training windows.
        n_val: Validation windows.
        seconds: Wall time of the whole fit (s).
        config: The settings used.
        input_transform: What was done to the raw windows before normalisation (recorded in the checkpoint).
    """

    model: EstimatorNet
    mean: np.ndarray
    std: np.ndarray
    train_losses: list[float] = field(default_factory=list)
    val_losses: list[float] = field(default_factory=list)
    best_epoch: int = -1
    best_val_loss: float = float("inf")
    n_train: int = 0
    n_val: int = 0
    seconds: float = 0.0
    config: TrainConfig = field(default_factory=TrainConfig)
    input_transform: InputTransform = field(default_factory=InputTransform)

    def to_checkpoint(
        self,
        task: str = "stability",
        c3_max: float | None = None,
        training_data: dict | None = None,
        metrics: dict | None = None,
    ) -> Checkpoint:
        """A :class:`Checkpoint` of the best model with its normalisation and training summary."""
        summary = {
            "n_train": self.n_train,
            "n_val": self.n_val,
            "epochs": len(self.val_losses),
            "best_epoch": self.best_epoch,
            "seed": self.config.seed,
            "lr": self.config.lr,
            "batch_size": self.config.batch_size,
            "augmentation": [a for a in ("mirror", "time_shift") if getattr(self.config, a)],
            **({"time_shift_copies": self.config.time_shift_copies} if self.config.time_shift_copies != 1 else {}),
            **({"average_from_epoch": a} if (a := self.config.average_from_epoch) is not None else {}),
            **({"input_clip_percentile": c} if (c := self.config.input_clip_percentile) is not None else {}),
            **(training_data or {}),
        }
        scores = {
            "best_val_mse": self.best_val_loss,
            "train_losses": self.train_losses,
            "val_losses": self.val_losses,
            **(metrics or {}),
        }
        return checkpoint_from_model(
            self.model,
            self.mean,
            self.std,
            input_transform=self.input_transform,
            task=task,
            c3_max=c3_max,
            training_data=summary,
            metrics=scores,
        )


Progress = bool | Callable[[EpochLog], None]


def channel_stats(X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-channel mean and std of windows ``(N, C, L)`` over N and L (float64 accumulation).

    Channels with std < :data:`MIN_STD` get std 1 (centred only) so constant channels do not blow up.

    Returns:
        ``(mean, std)``, each (C,) float32, in input units.
    """
    x = np.asarray(X, np.float64)
    mean = x.mean(axis=(0, 2))
    std = x.std(axis=(0, 2))
    std = np.where(std < MIN_STD, 1.0, std)
    return mean.astype(np.float32), std.astype(np.float32)


def input_range(X: np.ndarray, percentile: float) -> tuple[np.ndarray, np.ndarray]:
    """Per-channel robust range of windows ``(N, C, L)``: the ``100 - percentile`` and ``percentile``
    percentiles over N and L (``percentile`` 100: the minimum and maximum).

    Returns:
        ``(low, high)``, each (C,) float32, in input units.
    """
    check_setting("percentile", percentile, "clip_percentile")
    x = np.asarray(X, np.float64)
    low, high = np.percentile(x, [100.0 - percentile, percentile], axis=(0, 2))
    return low.astype(np.float32), high.astype(np.float32)


def random_split(n: int, val_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Seeded unstratified split of ``range(n)`` into (train_idx, val_idx); at least one of each."""
    if n < 2:
        raise DatasetError(f"Need at least 2 windows to split into train and validation, got {n!r}.")
    perm = np.random.default_rng(seed).permutation(n)
    n_val = int(np.clip(round(n * val_fraction), 1, n - 1))
    return np.sort(perm[n_val:]), np.sort(perm[:n_val])


def training_summary(
    terrain: np.ndarray,
    speed: np.ndarray,
    y: np.ndarray | None = None,
    run_id: np.ndarray | None = None,
    **extra: object,
) -> dict:
    """A plain-type summary of the training windows for a checkpoint's ``training_data``.

    Args:
        terrain: (N,) terrain name per window.
        speed: (N,) commanded speed per window (m/s).
        y: (N,) labels, for their mean/std/min/max.
        run_id: (N,) run id per window, for the number of runs.
        **extra: Anything else to record (dataset path, c3_max source...), plain types.

    Returns:
        ``{"n_windows", "terrains", "speeds_mps", "counts": {"terrain@speed": n}, ...}``.
    """
    terrain, speed = np.asarray(terrain).astype(str), np.asarray(speed, np.float64)
    keys, counts = np.unique(np.char.add(np.char.add(terrain, "@"), np.round(speed, 3).astype(str)), return_counts=True)
    out: dict = {
        "n_windows": int(terrain.size),
        "terrains": sorted(set(terrain.tolist())),
        "speeds_mps": sorted(set(np.round(speed, 3).tolist())),
        "counts": {str(k): int(c) for k, c in zip(keys, counts, strict=True)},
    }
    if y is not None:
        yy = np.asarray(y, np.float64)
        out["y"] = {
            "mean": float(yy.mean()),
            "std": float(yy.std()),
            "min": float(yy.min()),
            "max": float(yy.max()),
        }
    if run_id is not None:
        out["n_runs"] = len(set(np.asarray(run_id).astype(str).tolist()))
    return {**out, **extra}


def _targets(y: np.ndarray, n: int, n_outputs: int, name: str) -> np.ndarray:
    arr = np.asarray(y, np.float32)
    if arr.ndim == 1 and n_outputs == 1:
        arr = arr[:, None]
    if arr.shape != (n, n_outputs):
        raise DatasetError(
            f"{name} must have shape ({n}, {n_outputs})"
            + (f" or ({n},)" if n_outputs == 1 else "")
            + f" to match the windows, found {arr.shape!r}."
        )
    if not np.isfinite(arr).all():
        raise DatasetError(f"{name} contains NaN/inf; drop those windows first.")
    return arr


@contextlib.contextmanager
def _torch_threads(n: int | None) -> Iterator[None]:
    """Temporarily set torch's intra-op thread count (a process-wide setting)."""
    previous = torch.get_num_threads()
    if n is not None:
        torch.set_num_threads(int(n))
    try:
        yield
    finally:
        torch.set_num_threads(previous)


def _normalised_tensor(X: np.ndarray, mean: np.ndarray, std: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(((X - mean[None, :, None]) / std[None, :, None]).astype(np.float32))


def _train_epoch(model: nn.Module, loader: DataLoader, opt: torch.optim.Optimizer, device: str) -> float:
    model.train()
    total, count = 0.0, 0
    for xb, yb in loader:
        xb, yb = xb.to(device), yb.to(device)
        opt.zero_grad(set_to_none=True)
        loss = nn.functional.mse_loss(model(xb), yb)
        loss.backward()
        opt.step()
        total += float(loss.detach()) * len(xb)
        count += len(xb)
    return total / count


def evaluate_mse(
    model: nn.Module, X: torch.Tensor, y: torch.Tensor, batch_size: int = 256, device: str = "cpu"
) -> float:
    """Mean squared error of ``model`` (eval mode) on normalised windows ``X`` (N, C, L), targets (N, k)."""
    model.eval()
    sq = 0.0
    with torch.inference_mode():
        for i in range(0, len(X), batch_size):
            pred = model(X[i : i + batch_size].to(device))
            sq += float(((pred - y[i : i + batch_size].to(device)) ** 2).sum())
    return sq / y.numel()


def _reporter(progress: Progress, epochs: int) -> tuple[Callable[[EpochLog], None], Callable[[], None]]:
    """(report, close) for a progress setting: tqdm bar, user callback, or nothing."""
    if callable(progress):
        return progress, lambda: None
    if not progress:
        return lambda _log: None, lambda: None
    bar = tqdm(total=epochs, desc="train", unit="epoch")

    def report(log: EpochLog) -> None:
        bar.set_postfix(train=f"{log.train_loss:.4g}", val=f"{log.val_loss:.4g}", best=f"{log.best_val_loss:.4g}")
        bar.update(1)

    return report, bar.close


def _check_fit_inputs(
    model: EstimatorNet, X_train: np.ndarray, y_train: np.ndarray, X_val: np.ndarray, y_val: np.ndarray
) -> tuple[np.ndarray, ...]:
    shape = (model.in_channels, model.window_length)
    Xt = validate_windows(X_train, shape, DatasetError, "X_train")
    Xv = validate_windows(X_val, shape, DatasetError, "X_val")
    yt = _targets(y_train, len(Xt), model.n_outputs, "y_train")
    yv = _targets(y_val, len(Xv), model.n_outputs, "y_val")
    return Xt, yt, Xv, yv


def fit(
    model: EstimatorNet,
    X_train: np.ndarray,
    y_train: np.ndarray,
    X_val: np.ndarray,
    y_val: np.ndarray,
    cfg: TrainConfig | None = None,
    progress: Progress = False,
    norm: tuple[np.ndarray, np.ndarray] | None = None,
) -> TrainResult:
    """Train ``model`` with Adam + MSE, keeping the best-validation weights.

    Args:
        model: Network to train (modified in place, returned in the result with the best weights).
        X_train: (N, C, L) raw training windows (input units), C = ``model.in_channels``.
        y_train: (N,) or (N, n_outputs) targets.
        X_val: (M, C, L) raw validation windows.
        y_val: (M,) or (M, n_outputs) targets.
        cfg: Settings (default :class:`TrainConfig`).
        progress: True for a tqdm bar per epoch, a callable receiving :class:`EpochLog`, or False.
        norm: ``(mean, std)`` to use instead of the training-set statistics.

    Returns:
        :class:`TrainResult`.

    Raises:
        DatasetError: Bad shapes or non-finite data.  ConfigError: bad settings.
    """
    cfg = cfg or TrainConfig()
    cfg.validate()
    Xt, yt, Xv, yv = _check_fit_inputs(model, X_train, y_train, X_val, y_val)
    mean, std = norm if norm is not None else channel_stats(Xt)
    mean, std = np.asarray(mean, np.float32), np.asarray(std, np.float32)
    result = TrainResult(model=model, mean=mean, std=std, n_train=len(Xt), n_val=len(Xv), config=cfg)
    t0 = time.perf_counter()
    with _torch_threads(cfg.num_threads), torch.random.fork_rng(devices=[]):
        torch.manual_seed(cfg.seed)
        _run_epochs(
            result,
            _normalised_tensor(Xt, mean, std),
            torch.from_numpy(yt),
            _normalised_tensor(Xv, mean, std),
            torch.from_numpy(yv),
            progress,
        )
    result.seconds = time.perf_counter() - t0
    return result


def _run_epochs(
    result: TrainResult,
    Xt: torch.Tensor,
    yt: torch.Tensor,
    Xv: torch.Tensor,
    yv: torch.Tensor,
    progress: Progress,
) -> None:
    cfg, model = result.config, result.model.to(result.config.device)
    loader = DataLoader(
        TensorDataset(Xt, yt),
        batch_size=cfg.batch_size,
        shuffle=True,
        generator=torch.Generator().manual_seed(cfg.seed),
    )
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    report, close = _reporter(progress, cfg.epochs)
    best_state: dict[str, torch.Tensor] = {}
    average = None if cfg.average_from_epoch is None else torch.optim.swa_utils.AveragedModel(model)
    try:
        for epoch in range(cfg.epochs):
            t0 = time.perf_counter()
            train_loss = _train_epoch(model, loader, opt, cfg.device)
            val_loss = evaluate_mse(model, Xv, yv, cfg.eval_batch_size, cfg.device)
            if average is not None and epoch + 1 >= cfg.average_from_epoch:
                average.update_parameters(model)
            is_best = val_loss < result.best_val_loss
            if is_best:
                result.best_epoch, result.best_val_loss = epoch, val_loss
                best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
            result.train_losses.append(train_loss)
            result.val_losses.append(val_loss)
            report(EpochLog(epoch, train_loss, val_loss, result.best_val_loss, is_best, time.perf_counter() - t0))
    finally:
        close()
    if average is not None:
        model = average.module
        torch.optim.swa_utils.update_bn(loader, model, device=cfg.device)  # statistics of the averaged weights
        result.best_epoch = cfg.epochs - 1
        result.best_val_loss = evaluate_mse(model, Xv, yv, cfg.eval_batch_size, cfg.device)
    elif best_state:
        model.load_state_dict(best_state)
    result.model = model.cpu().eval()


Splitter = Callable[[np.ndarray, TrainConfig], tuple[np.ndarray, np.ndarray]]


def _random_splitter(y: np.ndarray, cfg: TrainConfig) -> tuple[np.ndarray, np.ndarray]:
    return random_split(len(y), cfg.val_fraction, cfg.seed)


def _stratified_splitter(y: np.ndarray, cfg: TrainConfig) -> tuple[np.ndarray, np.ndarray]:
    """The dataset's stratified split by binned ground truth (paper Sec. IV-D), seeded by ``cfg.seed``."""
    from stability_nav.estimator.labels.dataset import stratified_split

    return stratified_split(y, cfg.val_fraction, rng=np.random.default_rng(cfg.seed))


def _split_or_given(
    X: np.ndarray,
    y: np.ndarray,
    X_val: np.ndarray | None,
    y_val: np.ndarray | None,
    cfg: TrainConfig,
    splitter: Splitter,
) -> tuple[np.ndarray, ...]:
    if (X_val is None) != (y_val is None):
        raise ConfigError("Pass both X_val and y_val, or neither (then cfg.val_fraction is split off).")
    if X_val is not None:
        return X, y, X_val, y_val
    X, y = np.asarray(X), np.asarray(y)
    tr, va = splitter(y, cfg)
    return X[tr], y[tr], X[va], y[va]


#: Per-channel :func:`~stability_nav.estimator.baselines.window_features` whose logarithms are the self-supervised
#: targets of ``pretrain_velocity(statistics=True)``: the window's vibration energy, overall and per frequency band.
STAT_FEATURES: tuple[str, ...] = ("std", *(n for n in FEATURE_NAMES if n.startswith("bp_")))

#: Added to each statistic before its logarithm (a constant channel has std and band power 0).
STAT_EPS = 1e-8


def imu_statistics(X6: np.ndarray, rate_hz: float = PRETRAIN_SPEC.rate_hz) -> np.ndarray:
    """Log vibration statistics of each IMU channel: ``log(s + STAT_EPS)`` for each ``s`` of :data:`STAT_FEATURES`.

    Computed from the window itself (no label), so any unlabelled IMU log can be pretraining data.

    Args:
        X6: (N, 6, L) IMU windows (rad/s, m/s^2), channel order ``IMU_CHANNELS``.
        rate_hz: Sample rate (Hz).

    Returns:
        (N, 6 * len(STAT_FEATURES)) float32, channel-major (log of rad/s, (rad/s)^2, m/s^2, (m/s^2)^2).
    """
    feats = window_features(X6, rate_hz).reshape(len(X6), np.shape(X6)[1], len(FEATURE_NAMES))
    cols = [FEATURE_NAMES.index(n) for n in STAT_FEATURES]
    return np.log(np.maximum(feats[..., cols], 0.0) + STAT_EPS).reshape(len(X6), -1).astype(np.float32)


def pretrain_velocity(
    X6: np.ndarray,
    v_xy: np.ndarray,
    cfg: TrainConfig | None = None,
    *,
    arch: str = "imunet",
    X_val: np.ndarray | None = None,
    v_val: np.ndarray | None = None,
    arch_kwargs: dict | None = None,
    statistics: bool = False,
    progress: Progress = False,
) -> TrainResult:
    """IMUNet's own task: regress mean body-frame (vx, vy) from 6-channel IMU windows.

    Velocity is the target here, so it is not an input (the windows hold gyro xyz and accel xyz only).
    With ``statistics=True`` the network also regresses each window's log vibration statistics
    (:func:`imu_statistics`, each standardised over ``X6``), a self-supervised task that teaches the
    backbone the vibration energy per band that the feature baseline is built on.

    Args:
        X6: (N, 6, L) IMU windows (rad/s, m/s^2), channel order ``IMU_CHANNELS``.
        v_xy: (N, 2) mean body-frame velocity over each window (m/s).
        cfg: Settings.
        arch: Architecture name.
        X_val, v_val: Explicit validation set, or None for a seeded random split of ``cfg.val_fraction``.
        arch_kwargs: Extra :func:`build_model` arguments.
        statistics: Add the :func:`imu_statistics` targets (outputs 2 onwards).
        progress: See :func:`fit`.

    Returns:
        :class:`TrainResult` with a 6-in, unbounded model of 2 outputs (save with ``task="velocity"``) or, with
        ``statistics``, 2 + 6 x len(STAT_FEATURES) outputs (save with ``task="velocity_stats"``).
    """
    cfg = cfg or TrainConfig()
    if statistics:
        X6 = validate_windows(X6, PRETRAIN_SPEC.shape, DatasetError, "X6")
        stats = imu_statistics(X6)
        centre, scale = stats.mean(0), np.maximum(stats.std(0), MIN_STD)
        v_xy = np.concatenate([np.asarray(v_xy, np.float32).reshape(len(X6), -1), (stats - centre) / scale], 1)
        if X_val is not None and v_val is not None:
            X_val = validate_windows(X_val, PRETRAIN_SPEC.shape, DatasetError, "X_val")
            extra = (imu_statistics(X_val) - centre) / scale
            v_val = np.concatenate([np.asarray(v_val, np.float32).reshape(len(X_val), -1), extra], 1)
    Xt, yt, Xv, yv = _split_or_given(X6, v_xy, X_val, v_val, cfg, _random_splitter)
    n_out = 2 + (6 * len(STAT_FEATURES) if statistics else 0)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(cfg.seed)
        model = build_model(arch, PRETRAIN_SPEC.n_channels, n_out, output_activation="identity", **(arch_kwargs or {}))
    return fit(model, Xt, yt, Xv, yv, cfg, progress)


Pretrained = EstimatorNet | TrainResult | Checkpoint | str | os.PathLike | None


def _start_model(
    pretrained: Pretrained, arch: str, arch_kwargs: dict | None, seed: int, activation: str = "sigmoid"
) -> EstimatorNet:
    """A fresh 8-channel stability model, or a copy of a pretrained one widened and re-headed (one output with
    ``activation``; a head with another activation is re-initialised)."""
    if isinstance(pretrained, (str, os.PathLike)):
        pretrained = load_checkpoint(pretrained, expected_spec=None)
    if isinstance(pretrained, Checkpoint):
        # An ensemble starts from its first member: fine-tuning makes one network.
        model = (pretrained.members[0] if pretrained.is_ensemble else pretrained).build_model()
    elif isinstance(pretrained, TrainResult):
        model = copy.deepcopy(pretrained.model)
    elif isinstance(pretrained, EstimatorNet):
        model = copy.deepcopy(pretrained)
    else:
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            return build_model(arch, WINDOW_SPEC.n_channels, 1, output_activation=activation, **(arch_kwargs or {}))
    if model.in_channels < WINDOW_SPEC.n_channels:
        widen_stem(model, WINDOW_SPEC.n_channels, seed=seed)
    if model.n_outputs != 1 or model.output_activation != activation:
        replace_head(model, 1, activation, seed=seed)
    return model.train()


def finetune_c3(
    pretrained: Pretrained,
    X8: np.ndarray,
    y: np.ndarray,
    cfg: TrainConfig | None = None,
    *,
    X_val: np.ndarray | None = None,
    y_val: np.ndarray | None = None,
    arch: str = "imunet",
    arch_kwargs: dict | None = None,
    progress: Progress = False,
) -> TrainResult:
    """Fine-tune (or, with ``pretrained=None``, train from scratch) the stability estimator on C3 labels.

    A pretrained 6-channel velocity model is copied, its stem widened to 8 channels
    (:func:`~stability_nav.estimator.models.widen_stem`) and its head replaced by a 1-output sigmoid
    head; all layers are then trained. Normalisation statistics come from ``X8`` (the fine-tuning
    training set).

    Args:
        pretrained: None, a model, a :class:`TrainResult`, a :class:`Checkpoint` or a checkpoint path.
        X8: (N, 8, 200) training windows in WINDOW_SPEC order.
        y: (N,) C3 labels normalised to [0, 1] (``C3 / c3_max``).
        cfg: Settings.
        X_val, y_val: Explicit validation set, or None to split off ``cfg.val_fraction`` of ``X8`` with
            :func:`stability_nav.estimator.labels.dataset.stratified_split` (binned ground truth, seeded).
        arch: Architecture when training from scratch.
        arch_kwargs: Extra :func:`build_model` arguments when training from scratch.
        progress: See :func:`fit`.

    Raises:
        DatasetError: Labels outside [0, 1] or bad shapes.
    """
    cfg = cfg or TrainConfig()
    for name, labels in (("y", y), ("y_val", y_val)):
        if labels is not None and np.size(labels) and not (np.nanmin(labels) >= 0 and np.nanmax(labels) <= 1):
            raise DatasetError(
                f"{name} must lie in [0, 1] (GT = C3 / c3_max), found range "
                f"[{np.nanmin(labels)!r}, {np.nanmax(labels)!r}]; normalise by c3_max first."
            )
    Xt, yt, Xv, yv = _split_or_given(X8, y, X_val, y_val, cfg, _stratified_splitter)
    cfg.validate()
    model = _start_model(pretrained, arch, arch_kwargs, cfg.seed, cfg.output_activation)
    if not (cfg.mirror or cfg.time_shift):
        return fit(model, Xt, yt, Xv, yv, cfg, progress)
    norm = channel_stats(Xt)  # the statistics of real windows, which the runtime will see
    Xa, ya = augmented(Xt, yt, cfg)
    result = fit(model, Xa, ya, Xv, yv, cfg, progress, norm)
    result.n_train = len(Xt)
    return result


def augmented(X: np.ndarray, y: np.ndarray, cfg: TrainConfig) -> tuple[np.ndarray, np.ndarray]:
    """The training set ``(N, C, L), (N,)`` with ``cfg``'s augmentations: mirror images, then time shifts.

    Returns ``(M, C, L), (M,)`` with M = N x (2 if ``mirror``) x (1 + ``time_shift_copies`` if ``time_shift``);
    the originals come first.
    """
    if cfg.mirror:
        X, y = np.concatenate([X, mirror_windows(X)]), np.concatenate([y, y])
    if cfg.time_shift:
        rng = np.random.default_rng(cfg.seed)
        copies = cfg.time_shift_copies
        X = np.concatenate([X, *(time_shift_windows(X, rng) for _ in range(copies))])
        y = np.tile(y, 1 + copies)
    return X, y
