"""The stability estimator: ground-truth labels (``labels/``) and the learned model.

Public API (imported lazily, so ``import stability_nav.estimator`` and its submodules do not pull in torch
until one of these names is used):

>>> from stability_nav.estimator import load_default, StabilityEstimator
>>> est = load_default()                      # the shipped weights
>>> scores = est.predict(windows)             # (N, 8, 200) raw windows -> (N,) float32 in [0, 1]

- :class:`StabilityEstimator`, :class:`StreamingEstimator`, :func:`load_default`, :func:`default_weights_path`,
  :func:`resolve_estimator`: running a model, the shipped weights and what an ``estimator=`` argument names
  (:mod:`stability_nav.estimator.runtime`).
- :class:`Checkpoint`, :func:`load_checkpoint`, :func:`save_checkpoint`: the checkpoint file
  (:mod:`stability_nav.estimator.checkpoint`); :class:`InputTransform`, its input contract
  (:mod:`stability_nav.estimator.transform`).
- :func:`export_onnx`, :func:`export_torchscript`: exported graphs (:mod:`stability_nav.estimator.export`).
"""

from __future__ import annotations

from stability_nav.lazy import attach

#: Public name -> the submodule that defines it.
_EXPORTS: dict[str, str] = {
    "StabilityEstimator": "runtime",
    "StreamingEstimator": "runtime",
    "load_default": "runtime",
    "default_weights_path": "runtime",
    "resolve_estimator": "runtime",
    "Checkpoint": "checkpoint",
    "InputTransform": "transform",
    "load_checkpoint": "checkpoint",
    "save_checkpoint": "checkpoint",
    "export_onnx": "export",
    "export_torchscript": "export",
}

__getattr__, __dir__, __all__ = attach(__name__, _EXPORTS)
