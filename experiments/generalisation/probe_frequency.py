"""Does the shipped estimator over-predict on gravel because of high-frequency vibration? A low-pass probe.

    python experiments/generalisation/probe_frequency.py      # needs run.py's unseen.npz and the dataset

The shipped default (the all-classes fold's seed ensemble) scores the terrain files gravel and rock (never trained
on) and, for reference, the training classes (in-sample), once on the raw windows and once with the six IMU
channels low-passed (4th-order Butterworth, zero phase, ``scipy.signal.sosfiltfilt``) at 50, 30 and 15 Hz; the
velocity channels are left as they are. Per terrain and speed: the label mean, the share of gyro power at or above
30 Hz (Welch), and the bias and MSE of each input. Writes ``probe_frequency.md`` here. About 2 min on 2 cores.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import scipy.signal

from stability_nav.estimator.labels.dataset import load_dataset
from stability_nav.estimator.runtime import load_default
from stability_nav.spec import WINDOW_SPEC

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
CUTOFFS_HZ = (50.0, 30.0, 15.0)
IMU = [i for i, c in enumerate(WINDOW_SPEC.channels) if c.startswith(("gyro", "accel"))]
GYRO = [i for i, c in enumerate(WINDOW_SPEC.channels) if c.startswith("gyro")]


def lowpass(X: np.ndarray, cutoff_hz: float) -> np.ndarray:
    """(N, 8, 200) windows with the IMU channels low-passed at ``cutoff_hz``."""
    sos = scipy.signal.butter(4, cutoff_hz, fs=WINDOW_SPEC.rate_hz, output="sos")
    out = np.array(X, np.float64, copy=True)
    out[:, IMU] = scipy.signal.sosfiltfilt(sos, out[:, IMU], axis=-1)
    return out.astype(np.float32)


def high_share(X: np.ndarray, from_hz: float = 30.0) -> np.ndarray:
    """(N,) share of the gyro power (all three axes, above 0 Hz) at or above ``from_hz``."""
    f, p = scipy.signal.welch(X[:, GYRO], fs=WINDOW_SPEC.rate_hz, nperseg=X.shape[-1], axis=-1)
    p = p.sum(1)
    return p[:, f >= from_hz].sum(-1) / p[:, f > 0].sum(-1)


def main() -> int:
    dataset = REPO / "runs" / "paper_reproduction" / "dataset.npz"
    unseen = REPO / "runs" / "generalisation" / "unseen.npz"
    for p in (dataset, unseen):
        if not p.is_file():
            print(f"ERROR: {p} not found; run python experiments/generalisation/run.py first.", file=sys.stderr)
            return 2
    est = load_default(num_threads=2)
    sets = [
        ("unseen file", load_dataset(unseen), ("gravel", "rock")),
        ("trained on", load_dataset(dataset), ("grass", "dirt", "dirt_rocks")),
    ]
    inputs = ["raw", *(f"<= {c:g} Hz" for c in CUTOFFS_HZ)]
    lines = [
        "# The shipped estimator with low-passed IMU input",
        "",
        "`python experiments/generalisation/probe_frequency.py`: bias (prediction - label) and MSE of the shipped",
        "default on raw windows and with the IMU channels low-passed; 'hf' is the share of gyro power at >= 30 Hz.",
        "",
        "| terrain | | speed | n | label mean | hf | " + " | ".join(f"bias {i} | MSE {i}" for i in inputs) + " |",
        "|---|---|---:|---:|---:|---:|" + "---:|---:|" * len(inputs),
    ]
    for kind, data, names in sets:
        for t in names:
            for v in (0.5, 1.0, 1.5):
                m = (data.terrain == t) & (data.speed == v)
                X, y = data.X[m], data.y[m]
                preds = [est.predict(X), *(est.predict(lowpass(X, c)) for c in CUTOFFS_HZ)]
                cells = " | ".join(f"{np.mean(p - y):+.4f} | {np.mean((p - y) ** 2):.2e}" for p in preds)
                lines.append(
                    f"| {t} | {kind} | {v:g} | {m.sum()} | {y.mean():.4f} | {high_share(X).mean():.3f} | {cells} |"
                )
    (HERE / "probe_frequency.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
