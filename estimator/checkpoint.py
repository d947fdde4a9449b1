"""Estimator checkpoints: one ``.pt`` file holding everything needed to run a trained model.

The file is a ``torch.save`` of a dict made only of plain types and tensors, so it loads with
``torch.load(weights_only=True)``. Schema (``schema_version`` 4):

```
{"format": "stability_nav.estimator.checkpoint", "schema_version": 3, "package_version": "0.1.0",
 "architecture": {"name": "imunet", "kwargs": {"in_channels": 8, "n_outputs": 1, ...}},
 "state_dict": {name: tensor}, "task": "stability" | "velocity" | "velocity_stats",
 "window_spec": WINDOW_SPEC.to_dict(), "normalization": {"mean": [C floats], "std": [C floats]},
 "input_transform": {"zero_channels": ["vx", "vy"] | [], "velocity_source": "gps" | "odom" | "wheel" | None,
                     "clip_low": [C floats] | None, "clip_high": [C floats] | None},
 "c3_max": float | None, "training_data": {...}, "metrics": {...}, "members": [member dict, ...]}
```
``input_transform`` also holds, since schema 4, ``"clip_low"`` / ``"clip_high"``: [C floats] or None, the bounds
raw windows are clamped to at run time (:attr:`InputTransform.clip_low`).
``members`` (schema 3; empty for one network) makes the file a deep ensemble (:func:`ensemble_checkpoint`): each
member is a whole checkpoint dict of its own (architecture, weights, normalisation, input transform); the
ensemble's score is the mean of its members' scores. An ensemble's own ``state_dict`` is empty, its
normalisation the identity (mean 0, std 1) and its input transform the identity: each member applies its own.
``input_transform`` says what was done to raw windows before normalisation in training (see
:class:`InputTransform`); every runtime applies it, so callers always pass raw windows. Schema 1 files
(no ``input_transform``) load with the identity transform: they were all written before the field
existed, when the only ablation (zeroed velocity) was re-applied by ``stability-nav evaluate`` alone.
``normalization`` is in input units (rad/s, m/s^2, m/s); the network sees ``(x' - mean) / std`` with
``x'`` the transformed window. ``c3_max`` is the C3 score that maps to 1.0 (``GT = C3 / c3_max``), so
predictions can be turned back into raw C3 units.
"""

from __future__ import annotations

import dataclasses
import os
import pickle
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from stability_nav import __version__
from stability_nav.errors import CheckpointNotFoundError, ModelError
from stability_nav.estimator.models import ARCHITECTURES, EstimatorNet, MeanEnsemble, build_model
from stability_nav.estimator.transform import InputTransform, input_module
from stability_nav.io.atomic import atomic_open
from stability_nav.io.jsonio import to_jsonable
from stability_nav.spec import IMU_CHANNELS, WINDOW_SPEC, WindowSpec

CHECKPOINT_FORMAT = "stability_nav.estimator.checkpoint"
CHECKPOINT_SCHEMA = 4
#: Schemas this version reads (1: before ``input_transform``, read as the identity transform; 2: before
#: ``members``, read as one network; 3: before the input clamp, read as no clamp).
READABLE_SCHEMAS = (1, 2, 3, 4)

#: Spec of 6-channel IMU-only windows used for velocity pretraining (WINDOW_SPEC minus vx, vy).
PRETRAIN_SPEC = dataclasses.replace(WINDOW_SPEC, channels=IMU_CHANNELS)

#: Tasks a checkpoint can be trained for.
TASKS = ("stability", "velocity", "velocity_stats")


@dataclass
class Checkpoint:
    """A trained model with its input contract.

    Attributes:
        arch: Architecture name (key of :data:`~stability_nav.estimator.models.ARCHITECTURES`).
        arch_kwargs: Keyword arguments of :func:`~stability_nav.estimator.models.build_model`.
        state_dict: Model weights.
        mean: (C,) float32 per-channel normalisation mean (input units).
        std: (C,) float32 per-channel normalisation std (input units, > 0).
        spec: Window spec the model was trained on.
        input_transform: What is done to raw windows before normalisation (identity by default).
        task: ``"stability"`` (one score in [0, 1]), ``"velocity"`` (vx, vy in m/s) or ``"velocity_stats"``
            (vx, vy in m/s, then the standardised log IMU statistics of
            :func:`stability_nav.estimator.train.imu_statistics`; a pretraining model).
        c3_max: C3 value that maps to 1.0, or None.
        training_data: Summary of the training data (counts, terrains, source files, the C3 variant of the labels
            under ``"c3"``: the dataset's ``metadata["c3"]``, see :attr:`c3_method`...).
        metrics: Evaluation results (validation loss, test MSE...).
        package_version: stability-nav version that wrote it.
        schema_version: Schema of the file it was read from (files are always written with
            :data:`CHECKPOINT_SCHEMA`).
        members: The networks of a deep ensemble (see :func:`ensemble_checkpoint`); empty for one network.
    """

    arch: str
    arch_kwargs: dict
    state_dict: dict
    mean: np.ndarray
    std: np.ndarray
    spec: WindowSpec = WINDOW_SPEC
    input_transform: InputTransform = field(default_factory=InputTransform)
    task: str = "stability"
    c3_max: float | None = None
    training_data: dict = field(default_factory=dict)
    metrics: dict = field(default_factory=dict)
    package_version: str = __version__
    schema_version: int = CHECKPOINT_SCHEMA
    members: tuple[Checkpoint, ...] = ()

    @property
    def c3_method(self) -> str:
        """How the training labels were counted: ``training_data["c3"]["method"]`` (``"paper"`` or
        ``"compensated"``); ``"paper"`` for files written before the choice was recorded (the only one then)."""
        c3 = self.training_data.get("c3")
        return str(c3.get("method", "paper")) if isinstance(c3, dict) else "paper"

    @property
    def is_ensemble(self) -> bool:
        """True for a deep ensemble (``members`` not empty)."""
        return bool(self.members)

    def build_model(self) -> EstimatorNet | MeanEnsemble:
        """Rebuild the network, load the weights and return it in eval mode.

        For an ensemble, a :class:`~stability_nav.estimator.models.MeanEnsemble` of the members, each on raw
        windows (its own input transform and normalisation inside).

        Raises:
            ModelError: The weights do not fit the architecture.
        """
        if self.members:
            return MeanEnsemble(
                [input_module(m.build_model(), m.mean, m.std, m.input_transform, m.spec) for m in self.members]
            ).eval()
        model = build_model(self.arch, **self.arch_kwargs)
        try:
            model.load_state_dict(self.state_dict, strict=True)
        except RuntimeError as err:
            first = str(err).strip().splitlines()[0]
            raise ModelError(
                f"Checkpoint weights do not fit architecture {self.arch!r} ({first}); "
                "the file was written by another model version, re-train it."
            ) from err
        return model.eval()


def checkpoint_from_model(
    model: EstimatorNet, mean: np.ndarray, std: np.ndarray, spec: WindowSpec | None = None, **extra: object
) -> Checkpoint:
    """Make a :class:`Checkpoint` of a model (weights copied to CPU).

    Args:
        model: A registered architecture.
        mean: (C,) normalisation mean.
        std: (C,) normalisation std.
        spec: Window spec; default WINDOW_SPEC for 8 channels, PRETRAIN_SPEC for 6.
        **extra: Other :class:`Checkpoint` fields (input_transform, task, c3_max, training_data, metrics).
    """
    if spec is None:
        spec = PRETRAIN_SPEC if model.in_channels == PRETRAIN_SPEC.n_channels else WINDOW_SPEC
    state = {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}
    return Checkpoint(
        arch=model.arch,
        arch_kwargs=model.config(),
        state_dict=state,
        mean=np.asarray(mean, np.float32),
        std=np.asarray(std, np.float32),
        spec=spec,
        **extra,
    )


def ensemble_checkpoint(
    members: list[Checkpoint], training_data: dict | None = None, metrics: dict | None = None
) -> Checkpoint:
    """A deep-ensemble checkpoint: the mean score of ``members`` (e.g. one network per training seed).

    Args:
        members: Two or more single-network checkpoints of one architecture, window spec, task and ``c3_max``
            (the same label scale); each keeps its own normalisation and input transform.
        training_data: Summary of the ensemble (the members keep theirs).
        metrics: Evaluation results of the ensemble.

    Raises:
        ModelError: Fewer than two members, a member that is an ensemble itself, or members that disagree.
    """
    members = list(members)
    if len(members) < 2:
        raise ModelError(f"An ensemble needs at least 2 member checkpoints, got {len(members)}.")
    _check_members(members)
    methods = [m.c3_method for m in members]
    if len(set(methods)) > 1:
        raise ModelError(
            f"Ensemble members were trained on different C3 labels ({', '.join(methods)}); "
            "an ensemble's members must share one label."
        )
    first = members[0]
    n = first.spec.n_channels
    return Checkpoint(
        arch=first.arch,
        arch_kwargs=dict(first.arch_kwargs),
        state_dict={},
        mean=np.zeros(n, np.float32),
        std=np.ones(n, np.float32),
        spec=first.spec,
        task=first.task,
        c3_max=first.c3_max,
        training_data={
            "ensemble_of": len(members),
            "c3": dict(first.training_data.get("c3") or {"method": "paper"}),
            "train_terrains": sorted({str(t) for m in members for t in m.training_data.get("train_terrains") or []}),
            **(training_data or {}),
        },
        metrics=dict(metrics or {}),
        members=tuple(members),
    )


def plain_metadata(value: object) -> object:
    """``value`` as plain types (weights_only-safe): :func:`~stability_nav.io.jsonio.to_jsonable`.

    Raises:
        ModelError: A value that is not a number, string, list, dict, numpy value or Path.
    """
    try:
        return to_jsonable(value)
    except TypeError as err:
        raise ModelError(
            f"Checkpoint metadata holds a value that is not a plain type ({err}); pass numbers, strings, lists "
            "or dicts."
        ) from err


def _to_dict(ckpt: Checkpoint) -> dict:
    return {
        "format": CHECKPOINT_FORMAT,
        "schema_version": CHECKPOINT_SCHEMA,
        "package_version": str(ckpt.package_version),
        "architecture": {"name": ckpt.arch, "kwargs": plain_metadata(ckpt.arch_kwargs)},
        "state_dict": dict(ckpt.state_dict),
        "task": ckpt.task,
        "window_spec": ckpt.spec.to_dict(),
        "normalization": {
            "mean": plain_metadata(np.asarray(ckpt.mean, np.float64)),
            "std": plain_metadata(np.asarray(ckpt.std, np.float64)),
        },
        "input_transform": ckpt.input_transform.to_dict(),
        "c3_max": None if ckpt.c3_max is None else float(ckpt.c3_max),
        "training_data": plain_metadata(ckpt.training_data),
        "metrics": plain_metadata(ckpt.metrics),
        "members": [_to_dict(m) for m in ckpt.members],
    }


def _shared(ckpt: Checkpoint) -> dict[str, object]:
    """What every member of an ensemble, and the ensemble itself, must agree on."""
    return {"architecture": ckpt.arch, "window spec": ckpt.spec, "task": ckpt.task, "c3_max": ckpt.c3_max}


def _check_members(members: list[Checkpoint] | tuple[Checkpoint, ...], ensemble: Checkpoint | None = None) -> None:
    """Raise ModelError if a member is an ensemble itself or disagrees with member 0 (or with ``ensemble``)."""
    expected = _shared(members[0])
    for i, m in enumerate(members):
        if m.is_ensemble:
            raise ModelError(f"Ensemble member {i} is an ensemble itself; pass its members instead.")
        for what, found in _shared(m).items():
            if found != expected[what]:
                raise ModelError(
                    f"Ensemble member {i} has {what} {found!r} but member 0 has {expected[what]!r}; "
                    "an ensemble's members must share architecture, window spec, task and C3 scale."
                )
    for what, found in ({} if ensemble is None else _shared(ensemble)).items():
        if found != expected[what]:
            raise ModelError(
                f"The ensemble has {what} {found!r} but its members {expected[what]!r}; rebuild it with "
                "ensemble_checkpoint."
            )


def _check_consistent(ckpt: Checkpoint) -> None:
    if ckpt.members:
        _check_members(ckpt.members, ckpt)
    for m in ckpt.members:
        _check_consistent(m)
    if ckpt.members and (np.any(ckpt.mean != 0) or np.any(ckpt.std != 1) or not ckpt.input_transform.is_identity):
        raise ModelError(
            "An ensemble checkpoint's own normalisation and input transform must be the identity (each member "
            "has its own); rebuild it with ensemble_checkpoint."
        )
    n = ckpt.spec.n_channels
    for name, vec in (("mean", ckpt.mean), ("std", ckpt.std)):
        if np.shape(vec) != (n,):
            raise ModelError(
                f"Checkpoint normalisation {name} has shape {np.shape(vec)!r}, expected ({n},) "
                "for the window spec's channels; recompute it from the training set."
            )
    if not (np.all(np.isfinite(ckpt.std)) and np.all(np.asarray(ckpt.std) > 0)):
        raise ModelError(f"Checkpoint normalisation std {np.asarray(ckpt.std).tolist()!r} must be finite and > 0.")
    if ckpt.arch_kwargs.get("in_channels") != n:
        raise ModelError(
            f"Checkpoint model takes {ckpt.arch_kwargs.get('in_channels')!r} channels but its "
            f"window spec has {n}; the checkpoint is inconsistent, re-train it."
        )
    if ckpt.task not in TASKS:
        raise ModelError(f"Checkpoint task {ckpt.task!r} is unknown; use one of {list(TASKS)}.")
    ckpt.input_transform.keep_mask(ckpt.spec)
    ckpt.input_transform.clip_bounds(ckpt.spec)


def save_checkpoint(path: str | os.PathLike, ckpt: Checkpoint) -> Path:
    """Write a checkpoint atomically (temp file in the same folder, then ``os.replace``).

    Returns:
        The written path.
    """
    _check_consistent(ckpt)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = _to_dict(ckpt)
    with atomic_open(path) as fh:
        torch.save(payload, fh)
    return path


def read_payload(
    path: Path,
    file_format: str = CHECKPOINT_FORMAT,
    readable: tuple[int, ...] = READABLE_SCHEMAS,
    writer: str = "save_checkpoint",
) -> dict:
    """The dict of a tagged ``.pt`` file, read with ``torch.load(weights_only=True)`` and checked.

    Args:
        path: The file.
        file_format: The ``"format"`` tag it must carry.
        readable: The ``"schema_version"`` values this version reads.
        writer: The function that writes such files, for the message.

    Raises:
        CheckpointNotFoundError: no such file.
        ModelError: a folder, an unreadable file, another tag or an unreadable schema.
    """
    path = Path(path)
    if not path.exists():
        raise CheckpointNotFoundError(f"Checkpoint {str(path)!r} does not exist; pass the path of a trained .pt file.")
    if not path.is_file():
        raise ModelError(f"Checkpoint path {str(path)!r} is a folder; pass the path of a trained .pt file.")
    try:
        raw = torch.load(path, map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, zipfile.BadZipFile, RuntimeError, EOFError, OSError, ValueError) as err:
        raise ModelError(
            f"File {str(path)!r} is not a readable stability-nav checkpoint (torch.load with "
            f"weights_only=True failed: {type(err).__name__}); re-train or re-save it."
        ) from err
    if not isinstance(raw, dict) or raw.get("format") != file_format:
        raise ModelError(
            f"File {str(path)!r} is not a stability-nav checkpoint (no {file_format!r} "
            f"format tag); pass a file written by {writer}."
        )
    if raw.get("schema_version") not in readable:
        raise ModelError(
            f"Checkpoint {str(path)!r} has schema {raw.get('schema_version')!r}, expected one of "
            f"{list(readable)}; re-train it with stability-nav {__version__}."
        )
    return raw


def _from_dict(raw: dict, path: Path) -> Checkpoint:
    try:
        arch = raw["architecture"]
        return Checkpoint(
            arch=str(arch["name"]),
            arch_kwargs=dict(arch["kwargs"]),
            state_dict=dict(raw["state_dict"]),
            mean=np.asarray(raw["normalization"]["mean"], np.float32),
            std=np.asarray(raw["normalization"]["std"], np.float32),
            spec=WindowSpec.from_dict(raw["window_spec"]),
            input_transform=InputTransform.from_dict(raw.get("input_transform")),
            task=str(raw["task"]),
            c3_max=raw.get("c3_max"),
            training_data=dict(raw.get("training_data") or {}),
            metrics=dict(raw.get("metrics") or {}),
            package_version=str(raw.get("package_version")),
            schema_version=int(raw["schema_version"]),
            members=tuple(_from_dict(m, path) for m in raw.get("members") or ()),
        )
    except (KeyError, TypeError, ValueError) as err:
        raise ModelError(f"Checkpoint {str(path)!r} lacks or mangles field {err!s}; re-train it.") from err


def _check_spec(found: WindowSpec, expected: WindowSpec, path: Path) -> None:
    if found.channels != expected.channels:
        raise ModelError(
            f"Checkpoint {str(path)!r} was trained on channels {list(found.channels)!r}, expected "
            f"{list(expected.channels)!r}; use a checkpoint trained for this window spec."
        )
    if (found.rate_hz, found.length) != (expected.rate_hz, expected.length):
        raise ModelError(
            f"Checkpoint {str(path)!r} expects windows of {found.length} samples at {found.rate_hz} Hz, "
            f"expected {expected.length} at {expected.rate_hz} Hz; use a matching checkpoint."
        )


def load_checkpoint(
    path: str | os.PathLike,
    expected_spec: WindowSpec | None = WINDOW_SPEC,
    expected_arch: str | None = None,
    expected_task: str | None = None,
) -> Checkpoint:
    """Read and validate a checkpoint.

    Args:
        path: ``.pt`` file written by :func:`save_checkpoint`.
        expected_spec: Window spec the caller will feed (None skips the check; use
            :data:`PRETRAIN_SPEC` for a 6-channel pretrained model).
        expected_arch: Required architecture name, or None for any registered one.
        expected_task: Required task, or None for any.

    Raises:
        ModelError: Missing/corrupt file, foreign file, schema/spec/channel/architecture/task mismatch.
    """
    path = Path(path)
    ckpt = _from_dict(read_payload(path), path)
    if any(m.arch not in ARCHITECTURES for m in (ckpt, *ckpt.members)):
        raise ModelError(
            f"Checkpoint {str(path)!r} uses architecture {ckpt.arch!r}, which this version does not "
            f"know (known: {sorted(ARCHITECTURES)}); upgrade stability-nav or re-train."
        )
    if expected_arch is not None and ckpt.arch != expected_arch:
        raise ModelError(
            f"Checkpoint {str(path)!r} holds architecture {ckpt.arch!r}, expected {expected_arch!r}; "
            "pass a checkpoint of that architecture."
        )
    if expected_task is not None and ckpt.task != expected_task:
        raise ModelError(f"Checkpoint {str(path)!r} was trained for task {ckpt.task!r}, expected {expected_task!r}.")
    if expected_spec is not None:
        _check_spec(ckpt.spec, expected_spec, path)
    _check_consistent(ckpt)
    return ckpt
