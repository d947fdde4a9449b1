"""Benchmark of the stability estimator networks (issue: estimator models, runtime and export).

Measures, in one run on this machine, per architecture (8 x 200 windows, 1 output):
1. Parameters and Conv1d/Linear multiply-accumulates per window.
2. Inference latency per call at batch 1 and 64 on 1 and 2 threads, PyTorch (eval, inference_mode, the
   normalisation inside) vs ONNX Runtime (the exported graph), as the median of repeated calls.
3. The compute floor: ``2 * MACs * batch / peak``, where ``peak`` is the FLOP rate of a large float32
   ``torch.matmul`` measured in this run at the same thread count; the table prints latency / floor.
4. Training time per epoch (Adam, MSE, batch 32) on synthetic windows, 1 and 2 threads.

Usage: ``python benchmarks/bench_inference.py [--archs imunet,imunet2022,resnet1d] [--train-windows 1000]
[--repeats 30] [--out benchmarks/results/inference.md]``
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from stability_nav.estimator.export import INPUT_NAME, export_onnx, onnx_session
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


def _timed(fn) -> float:  # noqa: ANN001
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def _median_latency(fn, repeats: int) -> float:  # noqa: ANN001
    for _ in range(3):
        fn()
    return float(np.median([_timed(fn) for _ in range(repeats)]))


def latency_rows(arch: str, repeats: int, peaks: dict[int, float], tmp: Path) -> list[dict]:
    torch.manual_seed(0)
    model = build_model(arch).eval()
    est = StabilityEstimator(model, np.zeros(8, np.float32), np.ones(8, np.float32))
    macs = count_macs(model, WINDOW_SPEC.shape)
    onnx_path = export_onnx(est, tmp / f"{arch}.onnx")
    rows = []
    for threads in (1, 2):
        torch.set_num_threads(threads)
        session = onnx_session(onnx_path, num_threads=threads)
        for batch in (1, 64):
            x = np.random.default_rng(0).normal(size=(batch, *WINDOW_SPEC.shape)).astype(np.float32)
            t_torch = _median_latency(lambda x=x: est.predict(x), repeats)
            t_ort = _median_latency(lambda x=x, s=session: s.run(None, {INPUT_NAME: x}), repeats)
            floor = 2.0 * macs * batch / peaks[threads]
            rows.append(
                {
                    "arch": arch,
                    "threads": threads,
                    "batch": batch,
                    "torch_ms": 1e3 * t_torch,
                    "ort_ms": 1e3 * t_ort,
                    "floor_ms": 1e3 * floor,
                    "torch/floor": t_torch / floor,
                    "ort/floor": t_ort / floor,
                    "torch/ort": t_torch / t_ort,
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
    "ort_ms",
    "floor_ms",
    "torch/floor",
    "ort/floor",
    "torch/ort",
]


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


def run(archs: list[str], repeats: int, n_train_windows: int) -> str:
    """All measurements as markdown."""
    peaks = {t: peak_gemm_flops(t) for t in (1, 2)}
    with tempfile.TemporaryDirectory() as tmp:
        lat_rows = [row for a in archs for row in latency_rows(a, repeats, peaks, Path(tmp))]
    header = (
        f"Machine: {os.cpu_count()} CPUs, torch {torch.__version__}; peak float32 GEMM "
        f"{peaks[1] / 1e9:.1f} GFLOP/s (1 thread), {peaks[2] / 1e9:.1f} GFLOP/s (2 threads); "
        f"load average {os.getloadavg()[0]:.1f} after the latency runs "
        "(other processes share the CPUs: 2-thread rows suffer most)."
    )
    tables = [
        _markdown(size_rows(archs), ["arch", "params_M", "MMACs/window"]),
        _markdown(lat_rows, LATENCY_COLS),
        _markdown(train_rows(archs, n_train_windows), ["arch", "threads", "windows", "batch", "s/epoch"]),
    ]
    return "\n\n".join([header, *tables])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--archs", default=",".join(ARCHITECTURES))
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--train-windows", type=int, default=1000)
    parser.add_argument("--out", type=Path, default=None, help="also write the tables to this markdown file")
    args = parser.parse_args()
    text = run(args.archs.split(","), args.repeats, args.train_windows)
    print(text)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")


if __name__ == "__main__":
    main()
