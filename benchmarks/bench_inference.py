"""Benchmark of the stability estimator networks, runtimes and exported graphs.

Measures, in one run on this machine, per architecture (8 x 200 windows, 1 output):
1. Parameters and Conv1d/Linear multiply-accumulates per window.
2. Latency per ``predict`` call at batch 1 and 8 (what an env step asks for; ``--batches``), as the median of
   repeated calls, for the runtime's back ends: ``StabilityEstimator(backend="torch")`` (PyTorch eager, the
   reference), ONNX Runtime on the plain export (``export_onnx``), and ``backend="onnx"`` (ONNX Runtime on
   the fused graph, the runtime's default where onnxruntime is installed).
3. The compute floor ``2 * MACs * batch / peak``, with ``peak`` the FLOP rate of a large float32
   ``torch.matmul`` measured in this run at the same thread count; the table prints latency / floor. Beside it
   a memory floor: the weights' bytes / the read bandwidth of an array of the same size (``numpy.sum``) in
   this run (at batch 1 every weight is used only L <= 50 times, so the call is bound by reading them).
4. Optionally (``--train-windows N``, default 0 = skipped) training time per epoch (Adam, MSE, batch 32).
5. The opt-in int8 back end (``backend="onnx-int8"``: int8 weights, activations quantised per call) beside them,
   with its memory floor (a quarter of the weights' bytes); with ``--int8-windows NPZ[,NPZ]`` also the shipped
   default's float32 and int8 scores on labelled window datasets (MSE, Spearman, largest difference).

The machine's load average is printed before and after: other processes share the CPUs.

Usage: ``python benchmarks/bench_inference.py [--archs imunet] [--batches 1,8] [--threads 1] [--repeats 30]
[--train-windows 0] [--int8-windows NPZ] [--out benchmarks/results/inference.md]``
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time
from pathlib import Path

import numpy as np
import torch

from stability_nav.estimator.export import INPUT_NAME, onnx_bytes, onnx_session
from stability_nav.estimator.models import ARCHITECTURES, build_model, count_macs, count_params
from stability_nav.estimator.runtime import StabilityEstimator
from stability_nav.estimator.train import TrainConfig, fit
from stability_nav.spec import WINDOW_SPEC


def peak_gemm_flops(threads: int, n: int = 2048, repeats: int = 5) -> float:
    """Best FLOP/s of an n x n float32 matmul (2 n^3 FLOPs) at ``threads`` torch threads."""
    torch.set_num_threads(threads)
    a, b = torch.randn(n, n), torch.randn(n, n)
    torch.matmul(a, b)
    best = min(_timed(lambda: torch.matmul(a, b)) for _ in range(repeats))
    return 2.0 * n**3 / best


def _timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def _median_latency(fn, repeats: int) -> float:
    for _ in range(3):
        fn()
    return float(np.median([_timed(fn) for _ in range(repeats)]))


def read_bandwidth(n_bytes: int, repeats: int = 20) -> float:
    """Best bytes/s of ``numpy.sum`` over a float32 array of ``n_bytes`` (read once per call)."""
    a = np.ones(n_bytes // 4, np.float32)
    a.sum()
    return n_bytes / min(_timed(a.sum) for _ in range(repeats))


def latency_rows(arch: str, repeats: int, peaks: dict[int, float], batches: list[int]) -> list[dict]:
    torch.manual_seed(0)
    model = build_model(arch).eval()
    mean, std = np.zeros(8, np.float32), np.ones(8, np.float32)
    macs = count_macs(model, WINDOW_SPEC.shape)
    weight_bytes = 4 * sum(t.numel() for t in model.state_dict().values())
    plain = onnx_bytes(StabilityEstimator(model, mean, std, backend="torch"))
    rows = []
    for threads in peaks:
        ref = StabilityEstimator(model, mean, std, backend="torch", num_threads=threads)
        fast = StabilityEstimator(model, mean, std, backend="onnx", num_threads=threads)
        int8 = StabilityEstimator(model, mean, std, backend="onnx-int8", num_threads=threads)
        session = onnx_session(plain, num_threads=threads)
        bandwidth = read_bandwidth(weight_bytes)
        for batch in batches:
            x = np.random.default_rng(0).normal(size=(batch, *WINDOW_SPEC.shape)).astype(np.float32)
            err = float(np.abs(fast.predict(x) - ref.predict(x)).max())
            t_torch = _median_latency(lambda x=x, e=ref: e.predict(x), repeats)
            t_plain = _median_latency(lambda x=x, s=session: s.run(None, {INPUT_NAME: x}), repeats)
            t_fast = _median_latency(lambda x=x, e=fast: e.predict(x), repeats)
            t_int8 = _median_latency(lambda x=x, e=int8: e.predict(x), repeats)
            floor = 2.0 * macs * batch / peaks[threads]
            rows.append(
                {
                    "arch": arch,
                    "threads": threads,
                    "batch": batch,
                    "torch_ms": 1e3 * t_torch,
                    "ort_plain_ms": 1e3 * t_plain,
                    "runtime_onnx_ms": 1e3 * t_fast,
                    "floor_ms": 1e3 * floor,
                    "mem_floor_ms": 1e3 * weight_bytes / bandwidth,
                    "torch/floor": t_torch / floor,
                    "ort_plain/floor": t_plain / floor,
                    "runtime_onnx/floor": t_fast / floor,
                    "torch/runtime_onnx": t_torch / t_fast,
                    "max_abs_diff": err,
                    "runtime_int8_ms": 1e3 * t_int8,
                    "mem_floor_int8_ms": 1e3 * weight_bytes / 4 / bandwidth,
                    "runtime_int8/floor": t_int8 / floor,
                }
            )
    return rows


def train_epoch_seconds(arch: str, n_windows: int, threads: int) -> float:
    rng = np.random.default_rng(0)
    x = rng.normal(size=(n_windows, *WINDOW_SPEC.shape)).astype(np.float32)
    y = rng.uniform(size=n_windows).astype(np.float32)
    cfg = dataclasses.replace(TrainConfig(), epochs=1, num_threads=threads)
    torch.manual_seed(0)
    result = fit(build_model(arch), x, y, x[:64], y[:64], cfg)
    return result.seconds


def _markdown(rows: list[dict], cols: list[str]) -> str:
    def cell(v: object) -> str:
        return f"{v:.3g}" if isinstance(v, float) else str(v)

    lines = ["| " + " | ".join(cols) + " |", "|" + "|".join("---" for _ in cols) + "|"]
    return "\n".join(lines + ["| " + " | ".join(cell(r[c]) for c in cols) + " |" for r in rows])


LATENCY_COLS = [
    "arch",
    "threads",
    "batch",
    "torch_ms",
    "ort_plain_ms",
    "runtime_onnx_ms",
    "floor_ms",
    "mem_floor_ms",
    "torch/floor",
    "ort_plain/floor",
    "runtime_onnx/floor",
    "torch/runtime_onnx",
    "max_abs_diff",
    "runtime_int8_ms",
    "mem_floor_int8_ms",
    "runtime_int8/floor",
]


def int8_accuracy(dataset: str) -> dict:
    """The shipped default's float32 (``backend="onnx"``) and int8 (``backend="onnx-int8"``) scores on a labelled
    window dataset: MSE and Spearman against its labels, and the largest and mean score difference."""
    from scipy.stats import spearmanr

    from stability_nav.estimator.labels.dataset import load_dataset
    from stability_nav.estimator.runtime import load_default

    data = load_dataset(dataset)
    a = load_default(backend="onnx", num_threads=1).predict(data.X)
    b = load_default(backend="onnx-int8", num_threads=1).predict(data.X)
    return {
        "dataset": dataset,
        "windows": len(data),
        "mse_float32": float(np.mean((a - data.y) ** 2)),
        "mse_int8": float(np.mean((b - data.y) ** 2)),
        "spearman_float32": float(spearmanr(a, data.y)[0]),
        "spearman_int8": float(spearmanr(b, data.y)[0]),
        "max_abs_diff": float(np.abs(a - b).max()),
        "mean_abs_diff": float(np.abs(a - b).mean()),
    }


def size_rows(archs: list[str]) -> list[dict]:
    models = {a: build_model(a) for a in archs}
    return [
        {"arch": a, "params_M": count_params(m) / 1e6, "MMACs/window": count_macs(m, WINDOW_SPEC.shape) / 1e6}
        for a, m in models.items()
    ]


def train_rows(archs: list[str], n_windows: int) -> list[dict]:
    return [
        {
            "arch": a,
            "threads": t,
            "windows": n_windows,
            "batch": 32,
            "s/epoch": train_epoch_seconds(a, n_windows, t),
        }
        for a in archs
        for t in (1, 2)
    ]


def run(
    archs: list[str],
    repeats: int,
    n_train_windows: int,
    batches: list[int],
    threads: list[int],
    int8_windows: list[str] = (),
) -> str:
    """All measurements as markdown."""
    load_before = os.getloadavg()
    peaks = {t: peak_gemm_flops(t) for t in threads}
    lat_rows = [row for a in archs for row in latency_rows(a, repeats, peaks, batches)]
    load_after = os.getloadavg()
    peak_text = ", ".join(f"{peaks[t] / 1e9:.1f} GFLOP/s ({t} thread{'s' if t > 1 else ''})" for t in threads)
    header = (
        f"Machine: {os.cpu_count()} CPUs, torch {torch.__version__}, onnxruntime {_ort_version()}; peak float32 "
        f"GEMM {peak_text}; load average (1, 5, 15 min) {_load(load_before)} before and {_load(load_after)} "
        "after the latency runs (other processes share the CPUs)."
    )
    tables = [
        _markdown(size_rows(archs), ["arch", "params_M", "MMACs/window"]),
        _markdown(lat_rows, LATENCY_COLS),
    ]
    if n_train_windows > 0:
        tables.append(_markdown(train_rows(archs, n_train_windows), ["arch", "threads", "windows", "batch", "s/epoch"]))
    if int8_windows:
        rows = [int8_accuracy(d) for d in int8_windows]
        title = "The shipped default, float32 against int8, on labelled windows:"
        tables.append(title + "\n\n" + _markdown(rows, list(rows[0])))
    return "\n\n".join([header, *tables])


def _load(avg: tuple[float, float, float]) -> str:
    return "(" + ", ".join(f"{v:.1f}" for v in avg) + ")"


def _ort_version() -> str:
    import onnxruntime

    return onnxruntime.__version__


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--archs", default="imunet", help=f"comma-separated, of {','.join(ARCHITECTURES)}")
    parser.add_argument("--batches", default="1,8")
    parser.add_argument("--threads", default="1")
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--train-windows", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None, help="also write the tables to this markdown file")
    parser.add_argument(
        "--int8-windows",
        default="",
        help="comma-separated window datasets (npz) on which to compare the shipped default's float32 and int8 scores",
    )
    args = parser.parse_args()
    batches, threads = ([int(v) for v in text.split(",")] for text in (args.batches, args.threads))
    datasets = [d for d in args.int8_windows.split(",") if d]
    text = run(args.archs.split(","), args.repeats, args.train_windows, batches, threads, datasets)
    print(text)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")


if __name__ == "__main__":
    main()
