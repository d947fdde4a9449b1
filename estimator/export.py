"""Export a stability estimator to ONNX and TorchScript with the normalisation inside the graph.

Both exported graphs take raw windows ``windows: (batch, 8, 200) float32`` (WINDOW_SPEC order and units)
and return ``score: (batch, 1)`` (for a stability model, in [0, 1]); the batch axis is dynamic.

ONNX uses PyTorch's TorchScript-based exporter (``dynamo=False``): the torch.export-based default needs
the extra ``onnxscript`` package. Its deprecation warnings are silenced here.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from stability_nav.estimator.models import NormalizedModel
from stability_nav.estimator.runtime import StabilityEstimator
from torch import nn

from stability_nav.errors import ModelError
from stability_nav.io.atomic import atomic_path
from stability_nav.spec import WINDOW_SPEC

#: Input/output names of exported graphs.
INPUT_NAME, OUTPUT_NAME = "windows", "score"
DEFAULT_OPSET = 17


def _as_module(
    obj: StabilityEstimator | nn.Module, mean: np.ndarray | None, std: np.ndarray | None
) -> nn.Module:
    """The module to export: estimator's normalised module, a NormalizedModel, or model + (mean, std)."""
    if isinstance(obj, StabilityEstimator):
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
) -> Path:
    """Write an ONNX model (single file, weights embedded) with a dynamic batch axis.

    Args:
        obj: A :class:`StabilityEstimator`, a :class:`NormalizedModel`, or a bare model plus ``mean``/``std``.
        path: Output ``.onnx`` path (written atomically).
        mean: (C,) normalisation mean for a bare model.
        std: (C,) normalisation std for a bare model.
        opset: ONNX opset.

    Returns:
        The written path.
    """
    module = _as_module(obj, mean, std)
    example = _example_input(module)

    def write(tmp: str) -> None:
        with warnings.catch_warnings(), torch.no_grad():
            warnings.simplefilter("ignore", (DeprecationWarning, UserWarning, FutureWarning))
            torch.onnx.export(
                module,
                (example,),
                tmp,
                dynamo=False,
                input_names=[INPUT_NAME],
                output_names=[OUTPUT_NAME],
                opset_version=opset,
                do_constant_folding=True,
                dynamic_axes={INPUT_NAME: {0: "batch"}, OUTPUT_NAME: {0: "batch"}},
            )

    return _atomic_write(path, write)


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


def onnx_session(path: str | os.PathLike, num_threads: int | None = None) -> object:
    """An ``onnxruntime.InferenceSession`` on CPU for an exported file (``run(None, {"windows": x})``)."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    if num_threads is not None:
        opts.intra_op_num_threads = int(num_threads)
        opts.inter_op_num_threads = 1
    return ort.InferenceSession(str(path), sess_options=opts, providers=["CPUExecutionProvider"])
