"""Estimator networks: IMUNet (2024 layout, adapted), IMUNet 2022 and RoNIN ResNet1D-18.

All models take channels-first windows ``(B, in_channels, 200)`` (see
:data:`stability_nav.spec.WINDOW_SPEC`) and return ``(B, n_outputs)``. They share one layout so that
:func:`widen_stem`, :func:`replace_head` and the checkpoint code can treat them alike:

``x -> stem (stem[0] is the input Conv1d) -> body -> neck -> head (nn.Linear) -> out_act``

Output activation (``output_activation``):
    * ``"sigmoid"`` (default when ``n_outputs == 1``, the stability score): the C3 target lies in [0, 1],
      and a sigmoid keeps the prediction inside that range with a non-zero gradient everywhere (a clamp
      would stop all learning for samples pushed outside the range).
    * ``"identity"`` (default otherwise, e.g. (vx, vy) velocity pretraining): unbounded regression.

Architectures (registered in :data:`ARCHITECTURES`, built by :func:`build_model`):
    * ``"imunet"``: IMUNet 2024 (Zeinali et al.) as the stability paper adapts it: the noise block removed,
      a k1 head conv (1024 -> 400, 400 x 4 = 1600 features), ELU, dropout 0.5, Linear -> n_outputs.
    * ``"imunet2022"``: the older IMUNet: RoNIN ResNet-18 layout with one depthwise-separable unit per
      residual block, planes 64/128/256/512, FC head 512-512 with dropout 0.5.
    * ``"resnet1d"``: RoNIN ResNet1D-18 (BasicBlock1D with two k3 convs), same FC head.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch
from torch import nn

from stability_nav.errors import ModelError

#: Output activations by name.
OUTPUT_ACTIVATIONS: dict[str, Callable[[], nn.Module]] = {"sigmoid": nn.Sigmoid, "identity": nn.Identity}


def default_output_activation(n_outputs: int) -> str:
    """``"sigmoid"`` for a single score in [0, 1], ``"identity"`` for anything else."""
    return "sigmoid" if n_outputs == 1 else "identity"


def _make_activation(name: str) -> nn.Module:
    if name not in OUTPUT_ACTIVATIONS:
        raise ModelError(f"Unknown output activation {name!r}; use one of {sorted(OUTPUT_ACTIVATIONS)}.")
    return OUTPUT_ACTIVATIONS[name]()


def _stem(in_channels: int) -> nn.Sequential:
    """Conv1d(k7, s2) -> BN -> ReLU -> MaxPool(k3, s2): ``(B, C, 200) -> (B, 64, 50)``."""
    return nn.Sequential(
        nn.Conv1d(in_channels, 64, kernel_size=7, stride=2, padding=3, bias=False),
        nn.BatchNorm1d(64),
        nn.ReLU(inplace=True),
        nn.MaxPool1d(kernel_size=3, stride=2, padding=1),
    )


def _projection(c_in: int, c_out: int, stride: int) -> nn.Module:
    """1x1 conv + BN shortcut."""
    return nn.Sequential(nn.Conv1d(c_in, c_out, 1, stride=stride, bias=False), nn.BatchNorm1d(c_out))


class DSBlock(nn.Module):
    """Depthwise-separable residual unit of IMUNet.

    depthwise Conv1d(k3, stride s) -> BN -> ELU -> pointwise Conv1d(k1) -> BN -> ELU, plus the shortcut
    (identity, or 1x1 conv with stride s + BN), then ELU. ``(B, c_in, L) -> (B, c_out, ceil(L / s))``.
    """

    def __init__(self, c_in: int, c_out: int, stride: int = 1, project: bool | None = None) -> None:
        super().__init__()
        if project is None:
            project = stride != 1 or c_in != c_out
        self.depthwise = nn.Conv1d(c_in, c_in, 3, stride=stride, padding=1, groups=c_in, bias=False)
        self.bn1 = nn.BatchNorm1d(c_in)
        self.pointwise = nn.Conv1d(c_in, c_out, 1, bias=False)
        self.bn2 = nn.BatchNorm1d(c_out)
        self.act = nn.ELU(inplace=False)
        self.shortcut = _projection(c_in, c_out, stride) if project else nn.Identity()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.act(self.bn1(self.depthwise(x)))
        out = self.act(self.bn2(self.pointwise(out)))
        return self.act(out + self.shortcut(x))


class BasicBlock1D(nn.Module):
    """RoNIN ResNet basic block: two k3 convs with BN, ReLU, residual shortcut."""

    def __init__(self, c_in: int, c_out: int, stride: int = 1) -> None:
        super().__init__()
        self.conv1 = nn.Conv1d(c_in, c_out, 3, stride=stride, padding=1, bias=False)
        self.bn1 = nn.BatchNorm1d(c_out)
        self.conv2 = nn.Conv1d(c_out, c_out, 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm1d(c_out)
        self.relu = nn.ReLU(inplace=False)
        self.shortcut = _projection(c_in, c_out, stride) if stride != 1 or c_in != c_out else nn.Identity()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + self.shortcut(x))


class EstimatorNet(nn.Module):
    """Common layout ``stem -> body -> neck -> head -> out_act`` (see module docstring).

    Attributes:
        arch: Registry name of the architecture.
        in_channels: Input channels C.
        n_outputs: Output size.
        output_activation: Name in :data:`OUTPUT_ACTIVATIONS`.
        window_length: Window length L the flatten size was built for.
    """

    arch: str = ""

    def __init__(self, in_channels: int, n_outputs: int, output_activation: str | None, window_length: int) -> None:
        super().__init__()
        if in_channels < 1 or n_outputs < 1:
            raise ModelError(f"in_channels and n_outputs must be >= 1, got {in_channels!r}, {n_outputs!r}.")
        self.in_channels = int(in_channels)
        self.n_outputs = int(n_outputs)
        self.output_activation = output_activation or default_output_activation(n_outputs)
        self.window_length = int(window_length)
        self.out_act = _make_activation(self.output_activation)
        self.stem = _stem(in_channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``(B, in_channels, window_length) -> (B, n_outputs)``."""
        return self.out_act(self.head(self.neck(self.body(self.stem(x)))))

    def config(self) -> dict:
        """Keyword arguments that rebuild this model with :func:`build_model` (plain types)."""
        return {
            "in_channels": self.in_channels,
            "n_outputs": self.n_outputs,
            "output_activation": self.output_activation,
            "window_length": self.window_length,
        }


def _dummy_body_output(stem: nn.Module, body: nn.Module, in_channels: int, length: int) -> torch.Size:
    with torch.no_grad():
        return body(stem(torch.zeros(1, in_channels, length))).shape


class IMUNet(EstimatorNet):
    """IMUNet 2024 backbone, adapted for stability (noise block removed, k1 head conv, dropout).

    Shapes for a 200-sample window: stem 64 x 50 -> 64 x 50 -> 64 x 50 -> 128 x 25 -> 256 x 13 ->
    512 x 7 -> 1024 x 4 -> head conv 400 x 4 -> flatten 1600 -> ELU -> dropout -> Linear(1600, n_outputs).

    Args:
        in_channels: 8 (IMU + vx, vy) for stability, 6 for velocity pretraining.
        n_outputs: 1 (stability score) or 2 (vx, vy).
        output_activation: See module docstring; None picks by ``n_outputs``.
        window_length: Window length (samples).
        dropout: Dropout probability before the final Linear.
        head_kernel: Head conv kernel size (1 as the paper adapts it; 2 is the original layout).
    """

    arch = "imunet"

    def __init__(
        self,
        in_channels: int = 8,
        n_outputs: int = 1,
        output_activation: str | None = None,
        window_length: int = 200,
        dropout: float = 0.5,
        head_kernel: int = 1,
    ) -> None:
        super().__init__(in_channels, n_outputs, output_activation, window_length)
        self.dropout = float(dropout)
        self.head_kernel = int(head_kernel)
        self.body = nn.Sequential(
            DSBlock(64, 64),
            DSBlock(64, 64),  # 64 x 50
            DSBlock(64, 64, project=True),
            DSBlock(64, 64),  # 64 x 50
            DSBlock(64, 128, 2),
            DSBlock(128, 128),  # 128 x 25
            DSBlock(128, 256, 2),
            DSBlock(256, 256),  # 256 x 13
            DSBlock(256, 512, 2),
            DSBlock(512, 512),  # 512 x 7
            DSBlock(512, 1024, 2),
            DSBlock(1024, 1024),  # 1024 x 4
        )
        c, length = _dummy_body_output(self.stem, self.body, in_channels, window_length)[1:]
        out_len = length - self.head_kernel + 1
        self.neck = nn.Sequential(
            nn.Conv1d(c, 400, self.head_kernel, bias=True),
            nn.BatchNorm1d(400),  # 400 x 4
            nn.Flatten(1),
            nn.ELU(),
            nn.Dropout(self.dropout),  # 1600
        )
        self.head = nn.Linear(400 * out_len, n_outputs)

    def config(self) -> dict:
        return {**super().config(), "dropout": self.dropout, "head_kernel": self.head_kernel}


def _fc_neck(c_in: int, length: int, dropout: float) -> nn.Sequential:
    """RoNIN FC output module minus its last Linear: 1x1 conv to 128 + BN, flatten, 512-512 with dropout."""
    return nn.Sequential(
        nn.Conv1d(c_in, 128, 1, bias=False),
        nn.BatchNorm1d(128),
        nn.Flatten(1),  # 128 x 7 = 896
        nn.Linear(128 * length, 512),
        nn.ReLU(),
        nn.Dropout(dropout),
        nn.Linear(512, 512),
        nn.ReLU(),
        nn.Dropout(dropout),
    )


class _ResNetLayout(EstimatorNet):
    """RoNIN ResNet-18 layout: stages 64/128/256/512 with strides 1/2/2/2, two blocks each, FC head."""

    def __init__(
        self,
        block: Callable[[int, int, int], nn.Module],
        in_channels: int,
        n_outputs: int,
        output_activation: str | None,
        window_length: int,
        dropout: float,
    ) -> None:
        super().__init__(in_channels, n_outputs, output_activation, window_length)
        self.dropout = float(dropout)
        layers: list[nn.Module] = []
        c_prev = 64
        for planes, stride in ((64, 1), (128, 2), (256, 2), (512, 2)):
            layers += [block(c_prev, planes, stride), block(planes, planes, 1)]
            c_prev = planes
        self.body = nn.Sequential(*layers)  # 512 x 7
        c, length = _dummy_body_output(self.stem, self.body, in_channels, window_length)[1:]
        self.neck = _fc_neck(c, length, self.dropout)
        self.head = nn.Linear(512, n_outputs)

    def config(self) -> dict:
        return {**super().config(), "dropout": self.dropout}


class IMUNet2022(_ResNetLayout):
    """IMUNet 2022: ResNet-18 layout with one :class:`DSBlock` per residual block (about 1.5 M params)."""

    arch = "imunet2022"

    def __init__(
        self,
        in_channels: int = 8,
        n_outputs: int = 1,
        output_activation: str | None = None,
        window_length: int = 200,
        dropout: float = 0.5,
    ) -> None:
        super().__init__(DSBlock, in_channels, n_outputs, output_activation, window_length, dropout)


class ResNet1D(_ResNetLayout):
    """RoNIN ResNet1D-18 with :class:`BasicBlock1D` (about 4.6 M params)."""

    arch = "resnet1d"

    def __init__(
        self,
        in_channels: int = 8,
        n_outputs: int = 1,
        output_activation: str | None = None,
        window_length: int = 200,
        dropout: float = 0.5,
    ) -> None:
        super().__init__(BasicBlock1D, in_channels, n_outputs, output_activation, window_length, dropout)


#: Architecture registry: name -> class. Extra keyword arguments of :func:`build_model` go to the class.
ARCHITECTURES: dict[str, type[EstimatorNet]] = {
    "imunet": IMUNet,
    "imunet2022": IMUNet2022,
    "resnet1d": ResNet1D,
}


def build_model(arch: str, in_channels: int = 8, n_outputs: int = 1, **kwargs: object) -> EstimatorNet:
    """Build a registered architecture with PyTorch default initialisation.

    Args:
        arch: Key of :data:`ARCHITECTURES`.
        in_channels: Input channels (8 for stability windows, 6 for IMU-only pretraining).
        n_outputs: Output size (1 stability score, 2 velocity).
        **kwargs: Architecture keyword arguments (``output_activation``, ``window_length``, ``dropout``...).

    Returns:
        The model, in training mode.

    Raises:
        ModelError: Unknown architecture or bad keyword arguments.
    """
    if arch not in ARCHITECTURES:
        raise ModelError(f"Unknown architecture {arch!r}; use one of {sorted(ARCHITECTURES)}.")
    try:
        return ARCHITECTURES[arch](in_channels=in_channels, n_outputs=n_outputs, **kwargs)
    except TypeError as err:
        raise ModelError(f"Bad arguments for architecture {arch!r}: {err}; see its class docstring.") from err


def widen_stem(model: EstimatorNet, new_in_channels: int, init_std: float = 1e-3, seed: int = 0) -> EstimatorNet:
    """Widen the input conv in place so a pretrained model accepts more channels.

    The trained weights of the existing input channels are copied; the new channels' weights are drawn
    from N(0, init_std^2) (seeded; ``init_std=0`` makes the widened model compute exactly the same output
    as before whenever the new channels hold anything, since they are ignored).

    Args:
        model: Model whose ``stem[0]`` is the input Conv1d.
        new_in_channels: New channel count (> current ``in_channels``), e.g. 8 after 6-channel pretraining.
        init_std: Standard deviation of the new channels' weights.
        seed: Seed of the local generator for the new weights.

    Returns:
        The same model object, widened.
    """
    old: nn.Conv1d = model.stem[0]
    if new_in_channels <= old.in_channels:
        raise ModelError(
            f"widen_stem needs more channels than the current {old.in_channels}, got "
            f"{new_in_channels!r}; use a fresh model for fewer channels."
        )
    new = nn.Conv1d(
        new_in_channels,
        old.out_channels,
        old.kernel_size,
        stride=old.stride,
        padding=old.padding,
        bias=old.bias is not None,
    ).to(old.weight.device, old.weight.dtype)
    gen = torch.Generator(device="cpu").manual_seed(seed)
    extra = torch.randn((old.out_channels, new_in_channels - old.in_channels, old.kernel_size[0]), generator=gen)
    with torch.no_grad():
        new.weight[:, : old.in_channels] = old.weight
        new.weight[:, old.in_channels :] = extra.to(new.weight) * init_std
        if old.bias is not None:
            new.bias.copy_(old.bias)
    model.stem[0] = new
    model.in_channels = int(new_in_channels)
    return model


def replace_head(
    model: EstimatorNet, n_outputs: int, output_activation: str | None = None, seed: int = 0
) -> EstimatorNet:
    """Replace the final Linear (freshly initialised, seeded) and the output activation, in place.

    Args:
        model: Model with a ``head`` Linear.
        n_outputs: New output size.
        output_activation: None picks by ``n_outputs`` (sigmoid for 1).
        seed: Seed for the new layer's initialisation.

    Returns:
        The same model object.
    """
    old: nn.Linear = model.head
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        head = nn.Linear(old.in_features, n_outputs)
    model.head = head.to(old.weight.device, old.weight.dtype)
    model.n_outputs = int(n_outputs)
    model.output_activation = output_activation or default_output_activation(n_outputs)
    model.out_act = _make_activation(model.output_activation)
    return model


class NormalizedModel(nn.Module):
    """``model((x - mean) / std)``: puts per-channel normalisation inside the graph (runtime, export).

    Args:
        model: Network on normalised windows.
        mean: (C,) per-channel mean in input units.
        std: (C,) per-channel std (> 0) in input units.
    """

    def __init__(self, model: nn.Module, mean: np.ndarray, std: np.ndarray) -> None:
        super().__init__()
        self.model = model
        self.register_buffer("mean", torch.as_tensor(np.asarray(mean, np.float32)).reshape(1, -1, 1).clone())
        self.register_buffer("std", torch.as_tensor(np.asarray(std, np.float32)).reshape(1, -1, 1).clone())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``(B, C, L)`` raw windows -> ``(B, n_outputs)``."""
        return self.model((x - self.mean) / self.std)


class MeanEnsemble(nn.Module):
    """Mean of several models' outputs, each clipped to [0, 1] first: a deep ensemble on raw windows.

    Args:
        members: Modules on raw windows ``(B, C, L) -> (B, n_outputs)`` (e.g. :class:`NormalizedModel`), all with
            the same number of outputs.
    """

    #: Python-side metadata, not part of the TorchScript graph (``export_torchscript`` of an ensemble).
    __jit_unused_properties__ = ["n_outputs"]

    def __init__(self, members: list[nn.Module]) -> None:
        super().__init__()
        if len(members) < 1:
            raise ValueError("MeanEnsemble needs at least one member.")
        self.members = nn.ModuleList(members)

    @property
    def n_outputs(self) -> int:
        """Outputs per window (those of the members)."""
        first = self.members[0]
        return int(getattr(first, "n_outputs", None) or getattr(getattr(first, "model", None), "n_outputs", 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``(B, C, L)`` raw windows -> ``(B, n_outputs)``, the mean of the members' clipped outputs."""
        return torch.stack([m(x).clamp(0.0, 1.0) for m in self.members]).mean(dim=0)


def count_params(model: nn.Module, trainable_only: bool = False) -> int:
    """Number of parameters (BatchNorm running statistics excluded: they are buffers)."""
    return int(sum(p.numel() for p in model.parameters() if p.requires_grad or not trainable_only))


def _conv_macs(mod: nn.Conv1d, out: torch.Tensor) -> int:
    per_output = (mod.in_channels // mod.groups) * mod.kernel_size[0]
    return int(out.numel() // out.shape[0]) * per_output


def count_macs(model: nn.Module, input_shape: tuple[int, int]) -> int:
    """Multiply-accumulates of all Conv1d and Linear layers for one window (forward hooks).

    BatchNorm, activations, pooling and additions are not counted (they are O(activations), small).

    Args:
        model: Any module containing Conv1d / Linear layers.
        input_shape: ``(C, L)`` of one window.

    Returns:
        MACs per window.
    """
    total = [0]

    def hook(mod: nn.Module, _inp: tuple, out: torch.Tensor) -> None:
        if isinstance(mod, nn.Conv1d):
            total[0] += _conv_macs(mod, out)
        else:
            total[0] += int(out.numel() // out.shape[0]) * mod.in_features

    handles = [m.register_forward_hook(hook) for m in model.modules() if isinstance(m, (nn.Conv1d, nn.Linear))]
    was_training = model.training
    try:
        model.eval()
        with torch.no_grad():
            model(torch.zeros(1, *input_shape))
    finally:
        for h in handles:
            h.remove()
        model.train(was_training)
    return total[0]


def validate_windows(
    x: np.ndarray, shape: tuple[int, int], error: type[Exception] = ModelError, name: str = "windows"
) -> np.ndarray:
    """Check an ``(N, C, L)`` window batch and return it as C-contiguous float32.

    Args:
        x: Array-like of windows.
        shape: Expected ``(C, L)``.
        error: Exception type to raise (ModelError at inference, DatasetError when training).
        name: What the array is, for the message.

    Raises:
        error: Wrong rank/shape, empty batch, or non-finite values.
    """
    arr = np.asarray(x)
    if arr.ndim != 3 or tuple(arr.shape[1:]) != tuple(shape):
        raise error(
            f"{name} must have shape (N, {shape[0]}, {shape[1]}) (channels first, WINDOW_SPEC), "
            f"found {arr.shape!r}; transpose/resample to the window spec."
        )
    if arr.shape[0] == 0:
        raise error(f"{name} is empty (shape {arr.shape!r}); pass at least one window.")
    arr = np.ascontiguousarray(arr, dtype=np.float32)
    if not np.isfinite(arr).all():
        bad = int((~np.isfinite(arr)).any(axis=(1, 2)).sum())
        raise error(f"{name} contains NaN/inf in {bad!r} of {arr.shape[0]} windows; drop or repair them first.")
    return arr
