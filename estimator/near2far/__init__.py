"""The near-to-far model: sensed elevation around a cell and a speed -> the instability of driving over it.

Data flow: a drive with the range sensor (``stability_nav.envs.sensed_drive``) -> its path labels (the estimator
slid along the drive) -> training pairs of the elevation sensed *ahead* of each labelled cell, its speed and its
label (:mod:`~.samples`) -> a small fully convolutional network (:mod:`~.model`, trained by :mod:`~.train`) ->
``predict_grid`` over a whole elevation map, one layer per speed level -> a ``StabilityCostmap`` over ground not
yet driven, layered under the path labels of ground already driven (``stability_nav.planners.costmap``).

Public API (imported lazily: nothing heavy loads with the package):

- :class:`PairConfig`, :class:`Near2FarSamples`, :func:`pair_drive`, :func:`concat_samples` (:mod:`~.samples`);
- :class:`Near2FarModel`, :class:`InputSpec`, :func:`load_near2far`, :func:`save_near2far` (:mod:`~.model`);
- :class:`Near2FarConfig`, :func:`fit_near2far` (:mod:`~.train`);
- :func:`cell_metrics`, :class:`ConstantPrior`, :class:`RoughnessPrior`, :func:`roughness` (:mod:`~.evaluate`);
- :func:`render_card` (:mod:`~.card`).
"""

from __future__ import annotations

from stability_nav.lazy import attach

#: Public name -> the submodule that defines it.
_EXPORTS: dict[str, str] = {
    "PairConfig": "samples",
    "Near2FarSamples": "samples",
    "pair_drive": "samples",
    "concat_samples": "samples",
    "Near2FarModel": "model",
    "InputSpec": "model",
    "load_near2far": "model",
    "save_near2far": "model",
    "Near2FarConfig": "train",
    "fit_near2far": "train",
    "cell_metrics": "evaluate",
    "ConstantPrior": "evaluate",
    "RoughnessPrior": "evaluate",
    "roughness": "evaluate",
    "render_card": "card",
}

__getattr__, __dir__, __all__ = attach(__name__, _EXPORTS)
