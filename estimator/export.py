"""Export a stability estimator to ONNX and TorchScript with its input transform and normalisation inside.

Both exported graphs take raw windows ``windows: (batch, 8, 200) float32`` (WINDOW_SPEC order and units)
and return ``score: (batch, 1)`` (for a stability model, in [0, 1]); the batch axis is dynamic.

ONNX uses PyTorch's TorchScript-based exporter (``dynamo=False``): the torch.export-based default needs
the extra ``onnxscript`` package. Its deprecation warnings are silenced here.

Fused inference graph (``fused=True``, IMUNet only, used by the runtime's ONNX backend): the same function
rewritten for fast small-batch CPU inference, equal to the reference to float32 rounding (about 1e-7):
BatchNorms folded into the convolutions, channels-last activations ``(batch, L, C)`` so that every
pointwise convolution is one ``MatMul`` with a constant (pre-packed) weight, the depthwise convolutions as
three shifted multiply-adds, the stem as one im2col ``MatMul``, and ELU as ``max(x, exp(min(x, 0)) - 1)``
(ONNX Runtime's own Elu kernel is scalar: it was about 4x slower than that vectorised form).
"""

from __future__ import annotations

import io
import logging
import os
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from stability_nav.errors import ConfigError, ModelError
from stability_nav.estimator.models import DSBlock, IMUNet, MeanEnsemble, NormalizedModel
from stability_nav.io.atomic import atomic_path
from stability_nav.spec import WINDOW_SPEC

if TYPE_CHECKING:
    from stability_nav.estimator.runtime import StabilityEstimator

#: Input/output names of exported graphs.
INPUT_NAME, OUTPUT_NAME = "windows", "score"
DEFAULT_OPSET = 17


def _as_module(obj: StabilityEstimator | nn.Module, mean: np.ndarray | None, std: np.ndarray | None) -> nn.Module:
    """The module to export: estimator's normalised module, a NormalizedModel, or model + (mean, std)."""
    if isinstance(getattr(obj, "module", None), NormalizedModel):  # a StabilityEstimator
        return obj.module.eval()
    if isinstance(obj, NormalizedModel):
        return obj.eval()
    if isinstance(obj, nn.Module):
        if mean is None or std is None:
            raise ModelError(
                "Exporting a bare model needs its normalisation: pass mean= and std= (C,), or a "
                "StabilityEstimator / NormalizedModel."
            )
        return NormalizedModel(obj, mean, std).eval()
    raise ModelError(f"Cannot export {type(obj).__name__!r}; pass a StabilityEstimator or an nn.Module.")


def _example_input(module: nn.Module, batch: int = 2) -> torch.Tensor:
    n_ch = int(module.mean.shape[1])
    length = int(getattr(module.model, "window_length", WINDOW_SPEC.length))
    return torch.zeros(batch, n_ch, length)


def _atomic_write(path: str | os.PathLike, write: Callable[[str], None]) -> Path:
    """Call ``write(tmp_path)`` for a temp file beside ``path``, then move it into place."""
    path = Path(path)
    with atomic_path(path) as tmp:
        write(str(tmp))
    return path


def export_onnx(
    obj: StabilityEstimator | nn.Module,
    path: str | os.PathLike,
    *,
    mean: np.ndarray | None = None,
    std: np.ndarray | None = None,
    opset: int = DEFAULT_OPSET,
    fused: bool = False,
) -> Path:
    """Write an ONNX model (single file, weights embedded) with a dynamic batch axis.

    Args:
        obj: A :class:`StabilityEstimator`, a :class:`NormalizedModel`, or a bare model plus ``mean``/``std``.
        path: Output ``.onnx`` path (written atomically).
        mean: (C,) normalisation mean for a bare model.
        std: (C,) normalisation std for a bare model.
        opset: ONNX opset.
        fused: Write the fused inference graph (IMUNet; see the module docstring).

    Returns:
        The written path.
    """
    data = onnx_bytes(obj, mean=mean, std=std, opset=opset, fused=fused)

    def write(tmp: str) -> None:
        Path(tmp).write_bytes(data)

    return _atomic_write(path, write)


def onnx_bytes(
    obj: StabilityEstimator | nn.Module,
    *,
    mean: np.ndarray | None = None,
    std: np.ndarray | None = None,
    opset: int = DEFAULT_OPSET,
    fused: bool = False,
) -> bytes:
    """The serialised ONNX model (in memory) of :func:`export_onnx`.

    Args:
        fused: Export the fused inference graph (module docstring) when the model is an IMUNet; other
            architectures are exported as they are.
    """
    module = _as_module(obj, mean, std)
    example = _example_input(module)
    if fused:
        module = fused_module(module)
    buf = io.BytesIO()
    with warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore", (DeprecationWarning, UserWarning, FutureWarning))
        torch.onnx.export(
            module,
            (example,),
            buf,
            dynamo=False,
            input_names=[INPUT_NAME],
            output_names=[OUTPUT_NAME],
            opset_version=opset,
            do_constant_folding=True,
            dynamic_axes={INPUT_NAME: {0: "batch"}, OUTPUT_NAME: {0: "batch"}},
        )
    return buf.getvalue()


def quantized_onnx_bytes(data: bytes) -> bytes:
    """The ONNX graph ``data`` with its MatMul / Gemm weights stored as int8 (per output channel) and the
    activations quantised on the fly at each call (``onnxruntime.quantization.quantize_dynamic``).

    At batch 1 a call of the fused IMUNet graph is bound by reading its 13 MB of float32 weights, not by its
    arithmetic; int8 weights read a quarter of that. Scores move by up to a few hundredths (measured against the
    float32 graph in ``benchmarks/results/inference.md``), so it is an opt-in back end
    (``StabilityEstimator(backend="onnx-int8")``), never the default.

    Raises:
        ConfigError: onnxruntime's quantization tools are not installed.
    """
    import tempfile

    try:
        from onnxruntime.quantization import QuantType, quantize_dynamic
    except ImportError as err:  # pragma: no cover - onnxruntime ships them
        raise ConfigError("The int8 back end needs onnxruntime's quantization tools: pip install onnxruntime.") from err
    with tempfile.TemporaryDirectory() as tmp:
        src, dst = Path(tmp) / "fp32.onnx", Path(tmp) / "int8.onnx"
        src.write_bytes(data)
        previous = logging.root.manager.disable
        logging.disable(logging.WARNING)  # the quantizer logs every tensor it leaves in float on the root logger
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                quantize_dynamic(src, dst, weight_type=QuantType.QInt8, per_channel=True)
        finally:
            logging.disable(previous)
        return dst.read_bytes()


def export_torchscript(
    obj: StabilityEstimator | nn.Module,
    path: str | os.PathLike,
    *,
    mean: np.ndarray | None = None,
    std: np.ndarray | None = None,
) -> Path:
    """Write a scripted TorchScript module (load with ``torch.jit.load``).

    Arguments as :func:`export_onnx`; the module holds the normalisation and takes raw windows.
    """
    module = _as_module(obj, mean, std)

    def write(tmp: str) -> None:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", (DeprecationWarning, UserWarning, FutureWarning))
            scripted = torch.jit.script(module)
            torch.jit.save(scripted, tmp)

    return _atomic_write(path, write)


def onnx_session(model: str | os.PathLike | bytes, num_threads: int | None = None) -> object:
    """An ``onnxruntime.InferenceSession`` on CPU (``run(None, {"windows": x})``).

    Args:
        model: An exported ``.onnx`` file or the bytes of :func:`onnx_bytes`.
        num_threads: Intra-op threads (None: ONNX Runtime's default, one per core). Sessions run
            sequentially with every graph optimisation; idle threads do not spin (spinning threads slow
            down other processes on a shared CPU).
    """
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    opts.inter_op_num_threads = 1
    opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
    if num_threads is not None:
        opts.intra_op_num_threads = int(num_threads)
    source = model if isinstance(model, bytes) else str(model)
    return ort.InferenceSession(source, sess_options=opts, providers=["CPUExecutionProvider"])


# ------------------------------------------------------------------------------ fused inference graph


def _folded_bn(bn: nn.BatchNorm1d) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-channel ``(scale, shift)`` of an eval-mode BatchNorm: ``bn(x) = x * scale + shift``."""
    scale = bn.weight.detach() / torch.sqrt(bn.running_var + bn.eps)
    return scale, bn.bias.detach() - bn.running_mean * scale


def _pointwise(conv: nn.Conv1d, bn: nn.BatchNorm1d) -> tuple[torch.Tensor, torch.Tensor]:
    """A k1 conv + BN as ``(W (C_in, C_out), b (C_out,))`` for channels-last ``x @ W + b``."""
    scale, shift = _folded_bn(bn)
    bias = shift if conv.bias is None else conv.bias.detach() * scale + shift
    return (conv.weight.detach()[:, :, 0] * scale[:, None]).T.contiguous(), bias.clone()


def _elu(x: torch.Tensor) -> torch.Tensor:
    """ELU (alpha 1) as ``max(x, exp(min(x, 0)) - 1)`` (``exp(x) - 1 >= x``): vectorised ops only."""
    return torch.maximum(x, torch.exp(torch.clamp(x, max=0.0)) - 1.0)


class _FusedDSBlock(nn.Module):
    """:class:`~stability_nav.estimator.models.DSBlock` on channels-last ``(B, L, C)`` with folded BNs."""

    def __init__(self, block: DSBlock, length: int) -> None:
        super().__init__()
        self.stride = int(block.depthwise.stride[0])
        self.length_out = (length - 1) // self.stride + 1
        self.end = self.stride * (self.length_out - 1) + 1  # static slice bounds (no shape ops in the graph)
        scale, shift = _folded_bn(block.bn1)
        taps = block.depthwise.weight.detach()[:, 0, :] * scale[:, None]  # (C, 3)
        self.register_buffer("w0", taps[:, 0].clone())
        self.register_buffer("w1", taps[:, 1].clone())
        self.register_buffer("w2", taps[:, 2].clone())
        self.register_buffer("b_dw", shift.clone())
        w_pw, b_pw = _pointwise(block.pointwise, block.bn2)
        self.register_buffer("w_pw", w_pw)
        self.register_buffer("b_pw", b_pw)
        self.project = not isinstance(block.shortcut, nn.Identity)
        if self.project:
            w_sc, b_sc = _pointwise(block.shortcut[0], block.shortcut[1])
            self.register_buffer("w_sc", w_sc)
            self.register_buffer("b_sc", b_sc)

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        s, e = self.stride, self.end
        hp = F.pad(h, (0, 0, 1, 1))
        d = hp[:, 0:e:s] * self.w0 + hp[:, 1 : e + 1 : s] * self.w1 + (hp[:, 2 : e + 2 : s] * self.w2 + self.b_dw)
        out = _elu(torch.matmul(_elu(d), self.w_pw) + self.b_pw)
        shortcut = torch.matmul(h[:, 0:e:s], self.w_sc) + self.b_sc if self.project else h
        return _elu(out + shortcut)


class FusedIMUNet(nn.Module):
    """An eval-mode IMUNet with its input transform and normalisation, rewritten for fast inference.

    Same function as the :class:`NormalizedModel` it is built from (to float32 rounding); see the module
    docstring. ``(B, C, L)`` raw windows -> ``(B, n_outputs)``.
    """

    def __init__(self, module: NormalizedModel) -> None:
        super().__init__()
        net: IMUNet = module.model
        keep = getattr(module, "keep", torch.ones_like(module.mean))
        self.clips = bool(getattr(module, "clips", False))
        if self.clips:  # clamp(x * keep, low, high) first; else keep folds into the scale
            for name in ("keep", "low", "high"):
                self.register_buffer(name, getattr(module, name).clone())
            keep = torch.ones_like(module.mean)
        self.register_buffer("scale", (keep / module.std).reshape(1, 1, -1).clone())
        self.register_buffer("shift", (-module.mean / module.std).reshape(1, 1, -1).clone())
        conv, (scale, shift) = net.stem[0], _folded_bn(net.stem[1])
        k = int(conv.kernel_size[0])
        w = conv.weight.detach() * scale[:, None, None]  # (64, C, k)
        self.register_buffer("w_stem", w.permute(2, 1, 0).reshape(-1, w.shape[0]).contiguous())  # row k*C + c
        self.register_buffer("b_stem", shift.clone())
        self.stem_length = (net.window_length - 1) // 2 + 1
        idx = torch.arange(self.stem_length)[:, None] * 2 + torch.arange(k)[None]
        self.register_buffer("stem_idx", idx.reshape(-1))
        self.pad_stem = int(conv.padding[0])
        self.pool_end = 2 * ((self.stem_length - 1) // 2) + 1
        length, blocks = (self.stem_length - 1) // 2 + 1, []
        for block in net.body:
            blocks.append(_FusedDSBlock(block, length))
            length = blocks[-1].length_out
        self.blocks = nn.ModuleList(blocks)
        w_neck, b_neck = _pointwise(net.neck[0], net.neck[1])
        self.register_buffer("w_neck", w_neck)
        self.register_buffer("b_neck", b_neck)
        c_neck, lin = w_neck.shape[1], net.head.weight.detach()  # Linear input index c * T + t
        w_head = lin.reshape(lin.shape[0], c_neck, -1).permute(0, 2, 1).reshape(lin.shape[0], -1)  # t * C + c
        self.register_buffer("w_head", w_head.T.contiguous())
        self.register_buffer("b_head", net.head.bias.detach().clone())
        self.sigmoid = net.output_activation == "sigmoid"

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.clips:
            x = torch.minimum(torch.maximum(x * self.keep, self.low), self.high)
        h = x.transpose(1, 2) * self.scale + self.shift  # (B, L, C), transformed and normalised
        cols = F.pad(h, (0, 0, self.pad_stem, self.pad_stem))[:, self.stem_idx]
        h = torch.relu(
            torch.matmul(cols.reshape(-1, self.stem_length, self.w_stem.shape[0]), self.w_stem) + self.b_stem
        )
        hp, e = F.pad(h, (0, 0, 1, 1)), self.pool_end  # max pool k3 s2 p1: zero padding is exact after ReLU
        h = torch.maximum(torch.maximum(hp[:, 0:e:2], hp[:, 1 : e + 1 : 2]), hp[:, 2 : e + 2 : 2])
        for block in self.blocks:
            h = block(h)
        h = _elu(torch.matmul(h, self.w_neck) + self.b_neck)
        out = torch.matmul(h.reshape(-1, self.w_head.shape[0]), self.w_head) + self.b_head
        return torch.sigmoid(out) if self.sigmoid else out


def fused_module(module: NormalizedModel) -> nn.Module:
    """:class:`FusedIMUNet` of an IMUNet's module; any other architecture's module unchanged; an ensemble's
    (:class:`~stability_nav.estimator.models.MeanEnsemble`) with each member fused.

    Raises:
        ModelError: The IMUNet layout differs from the one the fused graph knows (e.g. ``head_kernel`` != 1).
    """
    net = getattr(module, "model", None)
    if isinstance(net, MeanEnsemble):
        members = MeanEnsemble([fused_module(m) for m in net.members])
        return NormalizedModel(members, module.mean.reshape(-1).numpy(), module.std.reshape(-1).numpy()).eval()
    if not isinstance(net, IMUNet):
        return module
    if net.head_kernel != 1 or net.training or module.training:
        raise ModelError(
            f"The fused graph needs an eval-mode IMUNet with head_kernel 1 (got {net.head_kernel!r}); "
            "export with fused=False."
        )
    return FusedIMUNet(module).eval()
