"""Probe: what exposure motion blur of the label camera would do to Table I (issue 11's Table I criterion).

    python experiments/paper_reproduction/probe_exposure.py [--exposure-ms 4,8] [--jobs 2] [--bags DIR]

The simulated label camera renders each frame at one instant, so the marker is as sharp in the most violent
frame of a rock drive as on pavement. A real camera integrates over its exposure: the D455's colour camera of
the paper runs at 60 Hz, so its exposure is at most 16.7 ms, and every pixel of a frame taken while the body
pitches or yaws at rate w is smeared over about ``f * w * exposure`` pixels. The detector then misses the
marker in the most violent frames, those frames get no CC, and windows with less than
:data:`~stability_nav.spec.COVERAGE_MIN` of their frames labelled get no label. That caps the largest window C3,
the normaliser of every cell: the paper's Table I has three cells whose largest window is 0.97-1.00, the
simulated grid has one window 1.41x above every other cell's maximum.

This probe relabels the grid's recorded bags (``runs/paper_reproduction/bags``, the frames as recorded) with
each frame blurred before detection by :func:`~stability_nav.envs.sensors.apply_motion_blur` over an image
motion of ``f * T * (w_z, -w_y)`` px (the image motion at the principal point of a forward-looking camera
rigidly on the body: yaw moves the image sideways, pitch up and down; roll, which turns the image about its
centre, and the camera's translation, at most a few px per second at the marker's distance, are left out),
``w`` the recording's own gyro at mid-exposure, ``f`` its camera_info's focal length. The blur is applied to
the decoded (already JPEG-compressed) frame, not before the compression as in a camera; a grid simulated with
``stability-nav simulate --exposure-ms T`` blurs the rendered frame by the camera's exact rotation instead.
Everything else is the dataset pipeline unchanged (windows, outliers, the real ArUco detector, Algorithm 1,
coverage rule, C3_max over all terrains); the Table I comparison is ``table1_vs_paper.compare``.

Writes ``probe_exposure.md`` beside this file and each exposure's dataset under
``runs/paper_reproduction/exposure/``. A probe of the world, not yet part of it: the simulator renders sharp
frames.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

from stability_nav.envs.sensors import apply_motion_blur
from stability_nav.estimator.labels.build import build_dataset
from stability_nav.estimator.labels.c3 import C3Labeller, image_frames
from stability_nav.estimator.labels.dataset import load_dataset, save_dataset
from stability_nav.estimator.labels.inputs import expand_inputs
from stability_nav.recording import Recording
from stability_nav.spec import COVERAGE_MIN

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
sys.path.insert(0, str(HERE))
from table1_vs_paper import PAPER_TABLE1, compare  # noqa: E402


def _blurred(decode, shift_px: np.ndarray) -> np.ndarray:
    return apply_motion_blur(decode() if callable(decode) else decode, shift_px)


@dataclass
class BlurredImages:
    """An ImageSource whose frames are ``inner``'s, each blurred by the image motion over its exposure.

    Attributes:
        inner: The recording's frames.
        shift_px: (N, 2) blur (du, dv) in px per frame, in frame order.
    """

    inner: object
    shift_px: np.ndarray

    def __len__(self) -> int:
        return len(self.inner)

    def stamps(self) -> np.ndarray:
        return self.inner.stamps()

    def _items(self, grey: bool):
        for i, (t_ns, item) in enumerate(image_frames(self.inner, grey)):
            yield t_ns, functools.partial(_blurred, item, self.shift_px[i])

    def frames(self):
        for t_ns, decode in self._items(grey=False):
            yield t_ns, decode()

    def lazy_frames(self, grey: bool = False):
        return self._items(grey)


def blur_shifts(recording: Recording, exposure_s: float) -> np.ndarray:
    """(N, 2) px the image moved at the principal point over each frame's exposure ``[t - T, t]`` (du right, dv
    down; a pan left, +w_z, moves the scene right; a tilt up, -w_y in the body frame, moves it down)."""
    t_frames = np.asarray(recording.images.stamps(), np.float64)
    imu = recording.imu
    t_mid = t_frames - exposure_s * 1e9 / 2
    t_imu = np.asarray(imu.t_ns, np.float64)
    w_y = np.interp(t_mid, t_imu, imu.gyro[:, 1])
    w_z = np.interp(t_mid, t_imu, imu.gyro[:, 2])
    K = np.asarray(recording.camera_info.K, np.float64)
    return np.stack([K[0, 0] * w_z, -K[1, 1] * w_y], axis=1) * exposure_s


@dataclass(frozen=True)
class ExposureLabeller:
    """A picklable LabelFn: the paper's labeller on frames blurred over an exposure of ``exposure_s``."""

    exposure_s: float
    inner: C3Labeller = field(default_factory=lambda: C3Labeller(coverage_min=COVERAGE_MIN))

    def __call__(self, recording: Recording, t_start_ns: np.ndarray, t_end_ns: np.ndarray):
        shifts = blur_shifts(recording, self.exposure_s)
        return self.inner(replace(recording, images=BlurredImages(recording.images, shifts)), t_start_ns, t_end_ns)


def _cells(data) -> dict[str, tuple[int, float, float]]:
    """terrain_speed -> (windows, largest normalised window, mean coverage)."""
    out = {}
    for key in PAPER_TABLE1:
        terrain, speed = key.rsplit("_", 1)
        m = (data.terrain == terrain) & np.isclose(data.speed, float(speed))
        if m.any():
            out[key] = (int(m.sum()), float(data.y[m].max()), float(np.mean(data.coverage[m])))
    return out


def _summary(name: str, data, seconds: float | None) -> list[str]:
    cells = _cells(data)
    top = sorted((c[1] for c in cells.values()), reverse=True)
    lines = [
        f"### {name}",
        "",
        f"C3_max {data.c3_max:.2f}; windows {len(data.y)}; the three largest cell maxima "
        + ", ".join(f"{v:.2f}" for v in top[:3])
        + (f"; labelling {seconds:.0f} s" if seconds is not None else "")
        + ".",
        "",
        "| cell | windows | largest window | mean coverage |",
        "|---|---:|---:|---:|",
    ]
    lines += [f"| {k} | {n} | {mx:.3f} | {cov:.3f} |" for k, (n, mx, cov) in cells.items()]
    return lines + [""]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--exposure-ms", default="4,8", help="Comma-separated exposures (ms), each 0 < T <= 16.7.")
    ap.add_argument("--bags", type=Path, default=ROOT / "runs" / "paper_reproduction" / "bags")
    ap.add_argument("--baseline", type=Path, default=ROOT / "runs" / "paper_reproduction" / "dataset.npz")
    ap.add_argument("--work", type=Path, default=ROOT / "runs" / "paper_reproduction" / "exposure")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", type=Path, default=HERE / "probe_exposure.md")
    args = ap.parse_args(argv)
    try:
        exposures = [float(v) for v in args.exposure_ms.split(",") if v.strip()]
    except ValueError:
        ap.error(f"--exposure-ms takes numbers in ms, e.g. 4,8; got {args.exposure_ms!r}")
    if not exposures or not all(0 < e <= 16.7 for e in exposures):
        ap.error(f"--exposure-ms: each exposure must lie in (0, 16.7] ms at 60 Hz; got {args.exposure_ms!r}")
    if not args.bags.is_dir():
        ap.error(f"no bags at {args.bags}; run python experiments/paper_reproduction/run.py first")
    bags = expand_inputs([args.bags])
    sections = ["## Sharp frames (the recorded grid's dataset)", "", compare(args.baseline)]
    sections += _summary("sharp frames", load_dataset(args.baseline), None)
    record = {}
    for ms in exposures:
        path = args.work / f"exposure_{ms:g}ms" / "dataset.npz"
        t0 = time.perf_counter()
        if path.is_file():
            seconds = None
        else:
            data, _ = build_dataset(
                bags, label_fn=ExposureLabeller(ms / 1000), jobs=args.jobs, config={"exposure_ms": ms}
            )
            path.parent.mkdir(parents=True, exist_ok=True)
            save_dataset(data, path)
            seconds = time.perf_counter() - t0
        data = load_dataset(path)
        text = compare(path).replace("# Table I: simulated grid vs the paper", f"## Exposure {ms:g} ms")
        sections += [text, *_summary(f"exposure {ms:g} ms", data, seconds)]
        record[f"{ms:g}"] = {"c3_max": data.c3_max, "windows": int(len(data.y)), "cells": _cells(data)}
        print(f"exposure {ms:g} ms: C3_max {data.c3_max:.2f}, {len(data.y)} windows", flush=True)
    head = [
        "# Probe: exposure motion blur of the label camera against Table I",
        "",
        f"`python experiments/paper_reproduction/probe_exposure.py --exposure-ms {args.exposure_ms}` on "
        f"{len(bags)} recorded bags of the band-limited 28-run grid. Method and limits: the module docstring.",
        "",
    ]
    args.out.write_text("\n".join(head + sections))
    args.out.with_suffix(".json").write_text(json.dumps(record, indent=1))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
