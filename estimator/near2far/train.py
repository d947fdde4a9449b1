"""Training the near-to-far model on paired samples: seeded, mean squared error, the square's symmetries.

:func:`fit_near2far` trains a :class:`~stability_nav.estimator.near2far.model.Near2FarNet` on
:class:`~stability_nav.estimator.near2far.samples.Near2FarSamples` with Adam on the mean squared error of the
label, starting from the output bias that predicts the mean label (labels are mostly small: from 0.5 a first
step pushes the network into saturation). Patches are axis-aligned while the robot crosses a cell in any
direction, so each mini-batch is turned by one of the eight rotations and reflections of the square
(``augment``), drawn from the seeded generator. ``slope_scale`` is the standard deviation of the training
patches' slopes (so the network sees them near unit scale); the unknown rule (``min_known_fraction``) and the
speed levels come from the samples' meta.

Fine-tuning (``init=``, e.g. on the drives of a new map): training starts from a trained model's weights and keeps
its input contract (:class:`~stability_nav.estimator.near2far.model.InputSpec`: cell size, slope scale, unknown
rule, speed levels), so its predictions stay on the scale it was trained on; the network's width comes from
``init`` too (``channels`` and ``hidden`` of the config are not used). The copy is trained; ``init`` is left as it
was.

Determinism: for a given seed, data and thread count the run is repeatable on CPU. ``torch.manual_seed(seed)``
inside :func:`torch.random.fork_rng` draws the initial weights (the caller's global generator is left as it
was) and ``numpy.random.default_rng(seed)`` the order of the samples and the augmentation.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np
import torch

from stability_nav.errors import DatasetError
from stability_nav.estimator.near2far.model import InputSpec, Near2FarModel, Near2FarNet, patch_channels
from stability_nav.estimator.near2far.samples import Near2FarSamples
from stability_nav.limits import check_range, check_seed


@dataclass(frozen=True)
class Near2FarConfig:
    """Network and training settings.

    Attributes:
        channels: Width of the convolutional trunk.
        hidden: Width of the head.
        epochs: Passes over the samples.
        batch_size: Samples per mini-batch.
        lr: Adam learning rate.
        weight_decay: Adam weight decay (L2).
        augment: Turn each mini-batch by one of the square's eight symmetries.
        slope_clip: Normalised slopes are clipped to +-this.
        seed: Seeds the initial weights, the sample order and the augmentation.
        num_threads: torch CPU threads while training (None: as set).
    """

    channels: int = 16
    hidden: int = 32
    epochs: int = 60
    batch_size: int = 64
    lr: float = 3e-3
    weight_decay: float = 1e-4
    augment: bool = True
    slope_clip: float = 10.0
    seed: int = 0
    num_threads: int | None = None

    def __post_init__(self) -> None:
        check_range("Near2FarConfig.channels", self.channels, 1, 512, integer=True)
        check_range("Near2FarConfig.hidden", self.hidden, 1, 1024, integer=True)
        check_range("Near2FarConfig.epochs", self.epochs, 1, 100_000, integer=True)
        check_range("Near2FarConfig.batch_size", self.batch_size, 1, 65_536, integer=True)
        check_range("Near2FarConfig.lr", self.lr, 1e-15, 1.0)
        check_range("Near2FarConfig.weight_decay", self.weight_decay, 0.0, 1.0)
        check_range("Near2FarConfig.slope_clip", self.slope_clip, 1e-3, 1e6)
        check_seed("Near2FarConfig.seed", self.seed)
        if self.num_threads is not None:
            check_range("Near2FarConfig.num_threads", self.num_threads, 1, 256, integer=True)


@contextlib.contextmanager
def _threads(n: int | None) -> Iterator[None]:
    before = torch.get_num_threads()
    if n is not None:
        torch.set_num_threads(int(n))
    try:
        yield
    finally:
        torch.set_num_threads(before)


def symmetry(elevation: torch.Tensor, k: int) -> torch.Tensor:
    """``(B, P, P)`` patches under symmetry ``k`` of the square (0..3: turned by ``k`` quarter turns; 4..7: the
    same after a reflection across the x axis)."""
    e = torch.flip(elevation, dims=(1,)) if k >= 4 else elevation
    return torch.rot90(e, k % 4, dims=(1, 2))


def slope_spread(elevation: np.ndarray, resolution_m: float) -> float:
    """Standard deviation of the sensed slopes (dz / resolution) of (N, P, P) patches; 0.1 where there are none."""
    spec = InputSpec(resolution_m=resolution_m, slope_scale=1.0, slope_clip=1e9)
    ch = patch_channels(torch.from_numpy(np.asarray(elevation[: min(len(elevation), 20_000)], np.float32)), spec)
    vals = torch.cat([ch[:, 0][ch[:, 2] > 0], ch[:, 1][ch[:, 3] > 0]])
    return float(vals.std()) if vals.numel() > 1 and float(vals.std()) > 1e-6 else 0.1


def _input_spec(samples: Near2FarSamples, cfg: Near2FarConfig) -> InputSpec:
    pairing = samples.meta.get("pairing") or {}
    levels = samples.meta.get("speed_levels_mps")
    return InputSpec(
        resolution_m=samples.resolution_m,
        slope_scale=slope_spread(samples.elevation, samples.resolution_m),
        slope_clip=cfg.slope_clip,
        min_known_fraction=float(pairing.get("min_known_fraction", 0.5)),
        **({"speed_levels_mps": tuple(levels)} if levels else {}),
    )


def _check_init(init: Near2FarModel, samples: Near2FarSamples) -> InputSpec:
    """The input contract of the model to fine-tune, if the samples fit it."""
    if samples.patch_cells != init.patch_cells or not math.isclose(
        samples.resolution_m, init.spec.resolution_m, rel_tol=1e-6
    ):
        raise DatasetError(
            f"Samples of {samples.patch_cells}-cell patches at {samples.resolution_m:g} m cannot fine-tune a model of "
            f"{init.patch_cells}-cell patches at {init.spec.resolution_m:g} m; pair the drives as its training was."
        )
    return init.spec


def _start_net(samples: Near2FarSamples, cfg: Near2FarConfig, init: Near2FarModel | None) -> Near2FarNet:
    """A new network starting at the mean label, or a copy of ``init``'s."""
    if init is None:
        net = Near2FarNet(samples.patch_cells, cfg.channels, cfg.hidden)
        net.start_at(float(samples.label.mean()))
        return net
    net = Near2FarNet(**init.net.config())
    net.load_state_dict(init.net.state_dict())
    return net


def training_summary(samples: Near2FarSamples, speed_levels_mps=()) -> dict:
    """What the samples are, for the checkpoint and its card (JSON-ready). ``label_level_means``: the mean label
    of the samples nearest each of ``speed_levels_mps`` (None for a level none is nearest to): the instability to
    expect of ground of unknown kind, the prior of a cost map's unsensed cells."""
    from stability_nav.estimator.near2far.evaluate import level_means

    drives = samples.meta.get("drives") or []
    seeds = sorted({d.get("map_seed") for d in drives if d.get("map_seed") is not None})
    classes = sorted({c for d in drives for c in d.get("classes") or []})
    return {
        "samples": len(samples),
        "drives": len(drives),
        "map_seeds": seeds,
        "classes": classes,
        "label": (samples.meta.get("pairing") or {}).get("label", "instability"),
        "label_source": samples.meta.get("label_source", ""),
        "pairing": samples.meta.get("pairing"),
        "speed_mean_mps": float(samples.speed.mean()),
        "label_mean": float(samples.label.mean()),
        "label_variance": float(samples.label.var()),
        "label_level_means": [
            None if np.isnan(m) else float(m) for m in level_means(samples, speed_levels_mps, strict=False)
        ]
        if len(speed_levels_mps)
        else [],
    }


def fit_near2far(
    samples: Near2FarSamples,
    cfg: Near2FarConfig | None = None,
    *,
    init: Near2FarModel | None = None,
    progress: Callable[[int, float], None] | None = None,
) -> Near2FarModel:
    """Train a near-to-far model, or fine-tune one (see the module docstring).

    Args:
        samples: Training pairs (at least 2).
        cfg: Network and training settings.
        init: A trained model to start from (fine-tuning); None trains from seeded initial weights.
        progress: ``progress(epoch, mean_loss)`` after every epoch.

    Returns:
        The model; ``training["loss_history"]`` holds the mean training MSE of every epoch (with ``init``,
        ``training["fine_tuned_from"]`` what ``init`` was trained on and ``training_data`` these samples).

    Raises:
        DatasetError: fewer than two samples, or samples of another patch size or cell size than ``init``'s.
    """
    cfg = cfg or Near2FarConfig()
    if len(samples) < 2:
        raise DatasetError(f"Near-to-far training needs at least 2 samples, got {len(samples)}; collect more drives.")
    spec = _input_spec(samples, cfg) if init is None else _check_init(init, samples)
    e_all = torch.from_numpy(samples.elevation)
    v_all = torch.from_numpy(samples.speed.astype(np.float32))
    y_all = torch.from_numpy(samples.label.astype(np.float32))
    rng = np.random.default_rng(cfg.seed)
    history: list[float] = []
    t0 = time.perf_counter()
    with _threads(cfg.num_threads), torch.random.fork_rng(devices=[]):
        torch.manual_seed(cfg.seed)
        net = _start_net(samples, cfg, init)
        opt = torch.optim.Adam(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        net.train()
        for epoch in range(cfg.epochs):
            order = rng.permutation(len(samples))
            total = 0.0
            for a in range(0, len(order), cfg.batch_size):
                idx = torch.from_numpy(order[a : a + cfg.batch_size])
                e = symmetry(e_all[idx], int(rng.integers(0, 8))) if cfg.augment else e_all[idx]
                pred = net(patch_channels(e, spec), v_all[idx])
                loss = torch.mean((pred - y_all[idx]) ** 2)
                opt.zero_grad()
                loss.backward()
                opt.step()
                total += float(loss.detach()) * len(idx)
            history.append(total / len(order))
            if progress is not None:
                progress(epoch, history[-1])
    training = {
        **dataclasses.asdict(cfg),
        "loss_history": history,
        "final_loss": history[-1],
        "train_s": time.perf_counter() - t0,
    }
    if init is not None:
        training.update(channels=net.channels, hidden=net.hidden, fine_tuned_from=init.training_data)
    if not all(math.isfinite(x) for x in history):
        raise DatasetError("Near-to-far training diverged (a non-finite loss); lower the learning rate.")
    return Near2FarModel(net.eval(), spec, training, training_summary(samples, spec.speed_levels_mps))
