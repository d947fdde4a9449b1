"""Running a trained stability estimator: batch prediction and 200 Hz streaming.

>>> est = StabilityEstimator.from_checkpoint("model.pt", num_threads=1)
>>> scores = est.predict(windows)            # (N, 8, 200) raw windows -> (N,) float32 in [0, 1]
>>> stream = est.stream(hop=10)
>>> for sample in imu_and_velocity:          # (8,) per 200 Hz tick, WINDOW_SPEC channel order
...     score = stream.push(sample)          # None until the first full window

Inputs are raw windows in WINDOW_SPEC units and order; the checkpoint's input transform (e.g. the zeroed
velocity channels of the no-velocity ablation, :class:`~stability_nav.estimator.transform.InputTransform`)
and its normalisation are applied inside, by every method and by the exported graphs.
Back ends (``backend=``): ``"torch"`` runs the PyTorch module (the reference); ``"onnx"`` exports it once,
in memory, to the fused graph of :mod:`stability_nav.estimator.export` and runs ONNX Runtime (same scores to
1e-5; several times faster at batch 1-8, see ``benchmarks/results/inference.md``); ``"auto"`` (default) is
``"onnx"`` where onnxruntime is installed; ``"onnx-int8"`` (opt-in, for latency-bound deployment) runs that graph
with int8 weights (about half the batch-1 latency; scores within a few hundredths). ``predict`` on (N, 8, 200) is
one forward pass for N <= ``batch_size``, so vector environments score all sub-envs in one call.

``torch.set_num_threads`` is process-wide, so ``num_threads`` / :meth:`StabilityEstimator.set_num_threads`
affect every torch user in the process; the ONNX session uses the same count. On a small shared CPU pass
``num_threads=1``: two intra-op threads competing with other processes were 5-100x slower than one in
``benchmarks/bench_inference.py``.
"""

from __future__ import annotations

import functools
import importlib.resources
import importlib.util
import os
from pathlib import Path

import numpy as np
import torch
from torch import nn

from stability_nav.errors import ConfigError, ModelError
from stability_nav.estimator.checkpoint import Checkpoint, load_checkpoint
from stability_nav.estimator.models import validate_windows
from stability_nav.estimator.transform import InputTransform, input_module
from stability_nav.spec import CHANNEL_LIMITS, WINDOW_SPEC, WindowSpec

#: Shipped weights, relative to the ``stability_nav.estimator`` package.
DEFAULT_WEIGHTS = "weights/default.pt"

#: Inference back ends: ``"torch"`` (PyTorch eager, the reference), ``"onnx"`` (ONNX Runtime on the fused
#: graph of :mod:`stability_nav.estimator.export`), ``"auto"`` (``"onnx"`` where onnxruntime is installed).
#: ``"onnx-int8"`` (opt-in): the same graph with int8 weights and dynamically quantised activations
#: (:func:`~stability_nav.estimator.export.quantized_onnx_bytes`): about half the batch-1 latency, scores within a
#: few hundredths of the float32 graph's.
BACKENDS: tuple[str, ...] = ("auto", "torch", "onnx", "onnx-int8")


class StabilityEstimator:
    """A stability model with its normalisation and window spec.

    Args:
        model: Network on normalised windows, 1 output in [0, 1].
        mean: (C,) channel mean (input units).
        std: (C,) channel std (input units).
        spec: Window spec the model expects.
        batch_size: Windows per forward pass in :meth:`predict`.
        checkpoint: The checkpoint it came from, if any (metadata: c3_max, training data, metrics).
        input_transform: What to do to raw windows before normalisation; None takes the checkpoint's
            (identity without a checkpoint).
        backend: One of :data:`BACKENDS`. ``"onnx"`` exports the model once, in memory, to the fused graph
            (same scores as ``"torch"`` to 1e-5; for a checkpoint file the export is cached per file), and
            runs it with ONNX Runtime on as many intra-op threads as torch uses
            (``torch.get_num_threads()``, or ``num_threads``).
        num_threads: If given, set torch's (process-wide) intra-op thread count and the ONNX session's.

    Raises:
        ConfigError: Unknown backend, ``"onnx"`` without onnxruntime installed, or a bad batch size.
    """

    def __init__(
        self,
        model: nn.Module,
        mean: np.ndarray,
        std: np.ndarray,
        spec: WindowSpec = WINDOW_SPEC,
        batch_size: int = 256,
        checkpoint: Checkpoint | None = None,
        input_transform: InputTransform | None = None,
        backend: str = "auto",
        num_threads: int | None = None,
    ) -> None:
        if batch_size < 1:
            raise ConfigError(f"batch_size must be >= 1, got {batch_size!r}.")
        self.backend = _resolve_backend(backend)
        if getattr(model, "n_outputs", 1) != 1:
            raise ModelError(
                f"A stability estimator needs a 1-output model, got n_outputs={model.n_outputs!r}; "
                "fine-tune it with finetune_c3 first."
            )
        self.spec = spec
        self.batch_size = int(batch_size)
        self.checkpoint = checkpoint
        if input_transform is None:
            input_transform = checkpoint.input_transform if checkpoint is not None else InputTransform()
        self.input_transform = input_transform
        self.module = input_module(model, mean, std, input_transform, spec)
        self._onnx_source: tuple[str, int, int] | None = None  # checkpoint file identity, for the export cache
        self._session: object | None = None
        self._threads = num_threads
        if num_threads is not None:
            self.set_num_threads(num_threads)

    @classmethod
    def from_checkpoint(
        cls,
        path: str | os.PathLike,
        num_threads: int | None = None,
        batch_size: int = 256,
        backend: str = "auto",
    ) -> StabilityEstimator:
        """Load a stability checkpoint (validated against WINDOW_SPEC): one network, or a deep ensemble
        (:func:`~stability_nav.estimator.checkpoint.ensemble_checkpoint`) that scores the mean of its members.

        Args:
            path: Checkpoint written by :func:`~stability_nav.estimator.checkpoint.save_checkpoint`.
            num_threads: If given, set torch's (process-wide) intra-op thread count and the ONNX session's.
            batch_size: Windows per forward pass.
            backend: One of :data:`BACKENDS` (see the class).

        Raises:
            ModelError: Missing/corrupt file or a checkpoint for another spec or task.
        """
        ckpt = load_checkpoint(path, expected_spec=WINDOW_SPEC, expected_task="stability")
        est = cls(
            ckpt.build_model(),
            ckpt.mean,
            ckpt.std,
            ckpt.spec,
            batch_size,
            ckpt,
            backend=backend,
            num_threads=num_threads,
        )
        stat = Path(path).stat()
        est._onnx_source = (str(Path(path).resolve()), stat.st_mtime_ns, stat.st_size)
        return est

    def __getstate__(self) -> dict:
        """Pickle without the ONNX session (rebuilt on first use; e.g. for subprocess vector envs)."""
        return {**self.__dict__, "_session": None}

    @property
    def c3_max(self) -> float | None:
        """C3 value that a score of 1.0 stands for, if the checkpoint recorded it."""
        return None if self.checkpoint is None else self.checkpoint.c3_max

    def set_num_threads(self, n: int) -> None:
        """Set torch's intra-op thread count (process-wide) and this estimator's ONNX session's."""
        if int(n) < 1:
            raise ConfigError(f"num_threads must be >= 1, got {n!r}.")
        torch.set_num_threads(int(n))
        if self._threads != int(n):
            self._threads, self._session = int(n), None

    def _forward(self, x: np.ndarray) -> np.ndarray:
        """(B, C, L) float32 raw windows -> (B,) float32 raw outputs, one forward pass."""
        if self.backend in ("onnx", "onnx-int8"):
            if self._session is None:
                self._session = self._make_session()
            return self._session.run(None, {"windows": x})[0][:, 0]
        with torch.inference_mode():
            return self.module(torch.from_numpy(x))[:, 0].numpy()

    def _make_session(self) -> object:
        from stability_nav.estimator import export

        threads = self._threads if self._threads is not None else torch.get_num_threads()
        int8 = self.backend == "onnx-int8"
        if self._onnx_source is not None and self.input_transform == self.checkpoint.input_transform:
            data = _cached_onnx(*self._onnx_source, int8=int8)
        else:
            data = export.onnx_bytes(self.module, fused=True)
            data = export.quantized_onnx_bytes(data) if int8 else data
        return export.onnx_session(data, num_threads=threads)

    def predict(self, windows: np.ndarray) -> np.ndarray:
        """Stability scores of raw windows.

        Args:
            windows: (N, 8, 200) float array in WINDOW_SPEC channel order and units.

        Returns:
            (N,) float32 scores in [0, 1].

        Raises:
            ModelError: Wrong shape/channel count (the message gives the spec), complex, NaN/inf values, or
                values beyond :data:`~stability_nav.spec.CHANNEL_LIMITS` (not a physical IMU reading).
        """
        x = check_physical(windows, self.spec)
        if len(x) <= self.batch_size:
            return np.clip(self._forward(x), 0.0, 1.0)
        out = np.empty(len(x), np.float32)
        for i in range(0, len(x), self.batch_size):
            out[i : i + self.batch_size] = self._forward(x[i : i + self.batch_size])
        return np.clip(out, 0.0, 1.0)

    def predict_one(self, window: np.ndarray) -> float:
        """Score of one (8, 200) window."""
        w = np.asarray(window)
        if w.shape != self.spec.shape:
            raise ModelError(
                f"window must have shape {self.spec.shape!r} (channels {list(self.spec.channels)}), found {w.shape!r}."
            )
        return float(self.predict(w[None])[0])

    def stream(self, hop: int = 10) -> StreamingEstimator:
        """A :class:`StreamingEstimator` that predicts every ``hop`` samples."""
        return StreamingEstimator(self, hop)


class StreamingEstimator:
    """Sample-by-sample scoring at the spec rate with a ring buffer of one window.

    The first score comes when ``spec.length`` samples have been pushed; after that a new window (the
    latest ``spec.length`` samples) is scored every ``hop`` samples. Between predictions the last score
    is returned. ``push_batch(k samples)`` gives the same result as ``k`` calls of ``push`` but scores
    only the last window due inside the batch.

    Args:
        estimator: The model.
        hop: Samples between predictions (10 = 20 Hz at 200 Hz).
    """

    def __init__(self, estimator: StabilityEstimator, hop: int = 10) -> None:
        if hop < 1:
            raise ConfigError(f"hop must be >= 1 sample, got {hop!r}.")
        self.estimator = estimator
        self.hop = int(hop)
        n_ch, self._length = estimator.spec.shape
        self._buf = np.zeros((self._length, n_ch), np.float32)
        self._count = 0
        self.latest: float | None = None

    @property
    def n_samples(self) -> int:
        """Samples pushed since creation or :meth:`reset`."""
        return self._count

    def reset(self) -> None:
        """Forget all samples and the last score."""
        self._buf[:] = 0.0
        self._count = 0
        self.latest = None

    def _due(self, n: int) -> bool:
        return n >= self._length and (n - self._length) % self.hop == 0

    def _last_due(self, start: int, stop: int) -> int | None:
        """Largest sample count in ``(start, stop]`` at which a prediction is due."""
        if stop < self._length:
            return None
        last = stop - (stop - self._length) % self.hop
        return last if last > start else None

    def _window_ending_at(self, count: int) -> np.ndarray:
        """(C, L) window of the ``length`` samples ending at sample ``count`` (must be in the buffer)."""
        idx = (np.arange(count - self._length, count)) % self._length
        return self._buf[idx].T

    def push(self, sample: np.ndarray) -> float | None:
        """Add one (8,) sample; return the latest score (None before the first full window)."""
        s = np.asarray(sample, np.float32)
        if s.shape != (self._buf.shape[1],):
            raise ModelError(
                f"sample must have shape ({self._buf.shape[1]},) in channel order "
                f"{list(self.estimator.spec.channels)}, found {s.shape!r}."
            )
        return self.push_batch(s[None])

    def push_batch(self, samples: np.ndarray) -> float | None:
        """Add (k, 8) samples in time order; return the latest score (None before the first full window)."""
        s = np.asarray(samples, np.float32)
        n_ch = self._buf.shape[1]
        if s.ndim != 2 or s.shape[1] != n_ch:
            raise ModelError(
                f"samples must have shape (k, {n_ch}) in channel order "
                f"{list(self.estimator.spec.channels)}, found {s.shape!r}."
            )
        if not np.isfinite(s).all():
            raise ModelError("samples contain NaN/inf; repair or skip them before pushing.")
        start, stop = self._count, self._count + len(s)
        due = self._last_due(start, stop)
        if due is not None:
            # Write only the samples up to `due`, score, then write the rest.
            self._write(s[: due - start], start)
            self.latest = float(self.estimator.predict(self._window_ending_at(due)[None])[0])
            self._write(s[due - start :], due)
        else:
            self._write(s, start)
        self._count = stop
        return self.latest

    def _write(self, s: np.ndarray, start: int) -> None:
        if len(s) > self._length:
            s, start = s[-self._length :], start + len(s) - self._length
        self._buf[np.arange(start, start + len(s)) % self._length] = s


def check_physical(windows: np.ndarray, spec: WindowSpec = WINDOW_SPEC) -> np.ndarray:
    """A real, finite ``(N, C, L)`` float32 batch within :data:`~stability_nav.spec.CHANNEL_LIMITS`.

    Raises:
        ModelError: Complex input, wrong shape, NaN/inf, or a value no ground robot's IMU reads.
    """
    arr = np.asarray(windows)
    if np.iscomplexobj(arr):
        raise ModelError(f"windows are complex ({arr.dtype}); pass real float windows (N, 8, 200).")
    x = validate_windows(arr, spec.shape, ModelError, "windows")
    if spec.channels == WINDOW_SPEC.channels:
        over = np.abs(x).max(axis=(0, 2)) > np.asarray(CHANNEL_LIMITS, np.float32)
        if over.any():
            c = int(np.argmax(over))
            raise ModelError(
                f"windows hold {spec.channels[c]} values up to {float(np.abs(x[:, c]).max()):.3g}, beyond the "
                f"physically possible {CHANNEL_LIMITS[c]:g} (CHANNEL_LIMITS, SI units): not an IMU reading of "
                "a ground robot; check the units (rad/s, m/s^2, m/s) and the channel order."
            )
    return x


def _resolve_backend(backend: str) -> str:
    if backend not in BACKENDS:
        raise ConfigError(f"Unknown backend {backend!r}; use one of {list(BACKENDS)}.")
    has_ort = importlib.util.find_spec("onnxruntime") is not None
    if backend in ("onnx", "onnx-int8") and not has_ort:
        raise ConfigError(f"backend={backend!r} needs onnxruntime: pip install onnxruntime (or use backend='torch').")
    return "onnx" if backend == "auto" and has_ort else ("torch" if backend == "auto" else backend)


@functools.lru_cache(maxsize=8)
def _cached_onnx(path: str, mtime_ns: int, size: int, int8: bool = False) -> bytes:
    """The fused ONNX graph of a checkpoint file (``int8``: with int8 weights), exported once per file version
    (path, mtime, size)."""
    from stability_nav.estimator import export

    if int8:
        return export.quantized_onnx_bytes(_cached_onnx(path, mtime_ns, size))
    ckpt = load_checkpoint(path, expected_spec=WINDOW_SPEC, expected_task="stability")
    module = input_module(ckpt.build_model(), ckpt.mean, ckpt.std, ckpt.input_transform, ckpt.spec)
    return export.onnx_bytes(module, fused=True)


def default_weights_path(must_exist: bool = True) -> Path:
    """The file of the shipped weights, ``stability_nav/estimator/weights/default.pt`` (:data:`DEFAULT_WEIGHTS` in
    the installed package folder; the package installs as files, not as a zip).

    Args:
        must_exist: Refuse a package without the file (False: where it goes, for shipping).

    Raises:
        ModelError: The package ships no trained weights yet (with ``must_exist``).
    """
    ref = importlib.resources.files("stability_nav.estimator").joinpath(DEFAULT_WEIGHTS)
    if must_exist and not ref.is_file():
        raise ModelError(
            f"No default weights at {str(ref)!r}: they have not been trained yet; run the "
            "training pipeline (stability-nav train) or pass a checkpoint path."
        )
    return Path(str(ref))


def load_default(num_threads: int | None = None, backend: str = "auto") -> StabilityEstimator:
    """Load the shipped weights (:func:`default_weights_path`).

    Raises:
        ModelError: The package ships no trained weights yet (or they are invalid).
    """
    return StabilityEstimator.from_checkpoint(default_weights_path(), num_threads=num_threads, backend=backend)


def load_near2far(path: str | os.PathLike):
    """A near-to-far checkpoint, loaded (:class:`~stability_nav.estimator.near2far.model.Near2FarModel`): the
    runtime's door to the near-to-far model for the env's sensed observation and the planners' cost maps, as
    :func:`resolve_estimator` is the stability estimator's.

    Raises:
        CheckpointNotFoundError: no such file.
        ModelError: not a near-to-far checkpoint, or weights that do not fit.
    """
    from stability_nav.estimator.near2far.model import load_near2far as load

    return load(path)


def check_window_spec(spec: WindowSpec, expected: WindowSpec = WINDOW_SPEC, where: str = "the simulated IMU") -> None:
    """Refuse an estimator whose window spec (rate, channels) differs from the windows ``where`` gives.

    Raises:
        ConfigError: A different rate or channel list.
    """
    if abs(spec.rate_hz - expected.rate_hz) > 1e-9 or tuple(spec.channels) != tuple(expected.channels):
        raise ConfigError(
            f"Estimator expects windows at {spec.rate_hz} Hz with channels {list(spec.channels)}; {where} "
            f"gives {expected.rate_hz} Hz windows of {list(expected.channels)}: use a checkpoint trained on "
            "WINDOW_SPEC."
        )


def resolve_estimator(estimator, num_threads: int | None = 1, expected_spec: WindowSpec | None = WINDOW_SPEC):
    """The estimator an ``estimator=`` argument names: ``"default"`` (the shipped weights), a checkpoint path, an
    object with ``predict((N, 8, 200)) -> (N,)`` and ``spec`` (returned as it is), or None (None).

    Args:
        estimator: What the caller was given.
        num_threads: Torch threads of a loaded estimator.
        expected_spec: The window spec the caller feeds it; None skips the check.

    Raises:
        ConfigError: Anything else, or an estimator for another window spec.
        ModelError: A missing or corrupt checkpoint.
    """
    if estimator is None:
        return None
    if isinstance(estimator, str) and estimator == "default":
        est = load_default(num_threads=num_threads)
    elif isinstance(estimator, str | os.PathLike):
        est = StabilityEstimator.from_checkpoint(estimator, num_threads=num_threads)
    elif hasattr(estimator, "predict") and hasattr(estimator, "spec"):
        est = estimator
    else:
        raise ConfigError(
            f"estimator must be 'default', a checkpoint path, a StabilityEstimator or None, got {estimator!r}."
        )
    if expected_spec is not None:
        check_window_spec(est.spec, expected_spec)
    return est
