"""Throughput of C3 labelling against raw ``cv2.aruco`` detection on the same decoded frames.

Frames are made by warping a generated DICT_6X6_250 marker into 640x480 BGR frames at jittered poses (3 to
9 m, a few degrees of tilt, sensor noise) and JPEG-encoding them, as a camera topic would carry them. Then:

(a) JPEG decoding alone (``cv2.imdecode``);
(b) raw ``ArucoDetector.detectMarkers`` on the decoded frames (detector built once);
(c) the labelling path (:func:`stability_nav.estimator.labels.c3.label_frames` with PnP distance scaling) on the
    same decoded frames, each searched whole (the frames are independent poses, so there is no marker to track;
    tracking, the default, is in the bag rows);
(c') the labelling path minus the detection (on cached detections), i.e. the overhead (c) adds to (b);
(d) decode + label in 1 and in 2 worker processes (OpenCV limited to one thread per worker);
(e) on a simulated bag (``--bag``, else a 640x480 trial recorded for the run): raw read + decode +
    ``detectMarkers`` of its camera frames in this process (rosbags ``AnyReader``, ``cv2.imdecode``, one
    detector, every frame searched whole), against (f) the whole ``stability-nav label BAG --out ...`` command
    in a fresh process (start-up, imports, IMU, windows, CSVs included), which tracks the marker
    (``DetectorConfig.search_margin_px``: each frame searched near the previous frame's marker first; the same
    corners, bit for bit). The figure of merit is (e)/(f) (aim >= 0.8), timed
    interleaved, best of ``--bag-repeats``. The command decodes JPEG frames straight to grey (the detector's
    input; about 4x cheaper than a colour decode), so (e') gives the raw pass that decoding too, and (e')/(f)
    is the stricter ratio.

Prints a markdown table and the machine load (``os.getloadavg``); the figures of merit are the ratios
(c)/(b) (aim >= 0.9) and (e)/(f). On a loaded machine (b) and (c) wander by several percent between repeats;
(b)/((b)+(c')) is the steadier estimate.

Usage: ``.venv/bin/python benchmarks/bench_label.py --frames 300 [--bag BAG] [--out benchmarks/results/label.md]``
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from stability_nav.estimator.labels.aruco import DetectorConfig, MarkerDetector, render_marker_view
from stability_nav.estimator.labels.c3 import (
    DistanceInputs,
    FrameDetections,
    detect_frames,
    label_frames,
    labels_from_detections,
)
from stability_nav.marker import DEFAULT_DICTIONARY, DEFAULT_MARKER_ID, get_dictionary
from stability_nav.recording import CameraInfo

K = np.array([[600.0, 0.0, 320.0], [0.0, 600.0, 240.0], [0.0, 0.0, 1.0]])
DICTIONARY = DEFAULT_DICTIONARY
MARKER_ID = DEFAULT_MARKER_ID
DT_NS = 16_666_667  # 60 Hz


@dataclass(frozen=True)
class BenchConfig:
    """Benchmark settings.

    Attributes:
        frames: Number of frames.
        repeats: Timing repeats; the best (shortest) of each is reported.
        quality: JPEG quality (0-100).
        seed: Seed of the pose jitter and sensor noise.
    """

    frames: int = 300
    repeats: int = 5
    quality: int = 90
    seed: int = 0


def make_jpeg_frames(n: int, rng: np.random.Generator, quality: int) -> list[bytes]:
    """``n`` JPEG-encoded 640x480 BGR frames of the marker at jittered poses."""
    z = np.linspace(9.0, 3.0, n) + rng.normal(0.0, 0.05, n)
    out = []
    for i in range(n):
        rvec = np.array([np.pi, 0.0, 0.0]) + rng.normal(0.0, 0.05, 3)
        tvec = np.array([rng.normal(0.0, 0.1), rng.normal(0.0, 0.1), z[i]])
        background = int(rng.integers(60, 160))
        grey = render_marker_view(DICTIONARY, MARKER_ID, K, rvec, tvec, 1.0, background=background)
        noisy = np.clip(grey.astype(np.int16) + rng.normal(0, 3, grey.shape).astype(np.int16), 0, 255)
        ok, buf = cv2.imencode(
            ".jpg",
            cv2.cvtColor(noisy.astype(np.uint8), cv2.COLOR_GRAY2BGR),
            [cv2.IMWRITE_JPEG_QUALITY, quality],
        )
        if not ok:
            raise RuntimeError("cv2.imencode failed")
        out.append(buf.tobytes())
    return out


def decode_all(jpegs: list[bytes]) -> list[np.ndarray]:
    """(a): decode every frame to (H, W, 3) BGR uint8."""
    return [cv2.imdecode(np.frombuffer(b, np.uint8), cv2.IMREAD_COLOR) for b in jpegs]


def best_time(fn: Callable[[], object], repeats: int) -> float:
    """Shortest wall time (s) of ``repeats`` calls of ``fn``."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def raw_detect(detector: cv2.aruco.ArucoDetector, images: list[np.ndarray]) -> int:
    """(b): raw detectMarkers over the frames; returns the number of frames with a detection."""
    return sum(detector.detectMarkers(img)[1] is not None for img in images)


def label_path(images: list[np.ndarray]) -> int:
    """(c): the labelling path (detect, select, CC, PnP distance scaling); frames detected."""
    stamps = np.arange(len(images), dtype=np.int64) * DT_NS
    cam = CameraInfo(640, 480, K, np.zeros(5))
    labels = label_frames(
        zip(stamps.tolist(), images, strict=True),
        MarkerDetector(DICTIONARY, MARKER_ID, DetectorConfig(search_margin_px=None)),
        distance=DistanceInputs(camera=cam, marker_size_m=1.0),
    )
    return int(labels.detected.sum())


def overhead_only(detector: MarkerDetector, raw_results: list[tuple[np.ndarray, np.ndarray]], n: int) -> None:
    """(c) minus the detection: select the id, build the table, CC, PnP scaling (cached detections)."""
    hits = [detector.select(c, i) for c, i in raw_results]
    corners = np.stack([np.full((4, 2), np.nan, np.float32) if h is None else h.corners for h in hits])
    det = FrameDetections(
        np.arange(n, dtype=np.int64) * DT_NS,
        corners.astype(np.float64).mean(axis=1),
        corners,
        np.isfinite(corners[:, 0, 0]),
        (MARKER_ID,),
    )
    cam = CameraInfo(640, 480, K, np.zeros(5))
    labels_from_detections(det, detector, distance=DistanceInputs(camera=cam, marker_size_m=1.0))


def _worker_init() -> None:
    cv2.setNumThreads(1)


def _decode_and_detect(chunk: list[bytes]) -> int:
    detector = MarkerDetector(DICTIONARY, MARKER_ID)
    images = decode_all(chunk)
    det = detect_frames(zip(range(len(images)), images, strict=True), detector)
    return int(det.detected.sum())


def process_throughput(jpegs: list[bytes], processes: int, repeats: int) -> float:
    """(d): frames/s of decode + detection split over ``processes`` spawned workers (1 OpenCV thread each)."""
    chunks = [jpegs[i::processes] for i in range(processes)]
    with mp.get_context("spawn").Pool(processes, initializer=_worker_init) as pool:
        pool.map(_decode_and_detect, [jpegs[:2]] * processes)  # warm-up: imports and first detector
        seconds = best_time(lambda: pool.map(_decode_and_detect, chunks), repeats)
    return len(jpegs) / seconds


def record_bag(folder: Path) -> Path:
    """A 640x480 simulated trial (dirt, 1.5 m/s, marker 7 m ahead) as a bag under ``folder``."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    from stability_nav.envs.trial import TrialConfig
    from stability_nav.envs.trial_bags import record_trial
    from stability_nav.marker import MarkerSpec
    from stability_nav.terrain import TERRAIN_CLASSES

    cfg = TrialConfig(terrain=TERRAIN_CLASSES["dirt"], speed_mps=1.5, marker=MarkerSpec(distance_m=7.0))
    return record_trial(cfg, folder)[0]


def raw_bag_pass(bag: Path, flag: int = cv2.IMREAD_UNCHANGED) -> tuple[float, int, int]:
    """(e): seconds to read, decode (``cv2.imdecode`` with ``flag``) and ``detectMarkers`` every camera frame of
    ``bag``; (s, frames, found). (e') decodes straight to grey (``cv2.IMREAD_GRAYSCALE``), as the command does."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    from stability_nav.topics import DEFAULT_TOPICS

    t0 = time.perf_counter()
    detector = cv2.aruco.ArucoDetector(get_dictionary(DEFAULT_DICTIONARY), cv2.aruco.DetectorParameters())
    n = found = 0
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        conns = [c for c in reader.connections if c.topic == DEFAULT_TOPICS.image]
        for conn, _, raw in reader.messages(conns):
            msg = reader.deserialize(raw, conn.msgtype)
            img = cv2.imdecode(np.frombuffer(msg.data, np.uint8), flag)
            found += detector.detectMarkers(img)[1] is not None
            n += 1
    return time.perf_counter() - t0, n, found


def label_command(bag: Path, out: Path) -> float:
    """(f): wall seconds of ``stability-nav label BAG --out OUT --overwrite`` in a fresh process."""
    exe = Path(sys.executable).with_name("stability-nav")
    t0 = time.perf_counter()
    subprocess.run([str(exe), "label", str(bag), "--out", str(out), "--overwrite"], check=True, capture_output=True)
    return time.perf_counter() - t0


def bag_rows(bag: Path | None, repeats: int) -> list[tuple[str, float, str]]:
    """Rows (e), (e') and (f), timed interleaved on the same bag."""
    with tempfile.TemporaryDirectory() as tmp:
        bag = bag or record_bag(Path(tmp) / "bags")
        raw_bag_pass(bag)  # warm-up: imports, page cache
        t_raw, t_grey, t_cmd = [], [], []
        for _ in range(repeats):
            t, n, found = raw_bag_pass(bag)
            t_raw.append(t)
            t_grey.append(raw_bag_pass(bag, cv2.IMREAD_GRAYSCALE)[0])
            t_cmd.append(label_command(bag, Path(tmp) / "labels"))
    ratio, ratio_grey = min(t_raw) / min(t_cmd), min(t_grey) / min(t_cmd)
    return [
        ("(e) raw read+decode+detect, bag", n / min(t_raw), f"{n} frames of {bag.name}, marker in {found}; in-process"),
        ("(e') the same, JPEG decoded to grey", n / min(t_grey), "`cv2.IMREAD_GRAYSCALE`, as the command decodes"),
        (
            "(f) `stability-nav label` command",
            n / min(t_cmd),
            f"whole command, fresh process; **(e)/(f) = {ratio:.3f}, (e')/(f) = {ratio_grey:.3f}**",
        ),
    ]


def run(cfg: BenchConfig) -> list[tuple[str, float, str]]:
    """Run every measurement; rows of (what, frames/s, note)."""
    jpegs = make_jpeg_frames(cfg.frames, np.random.default_rng(cfg.seed), cfg.quality)
    images = decode_all(jpegs)
    raw = cv2.aruco.ArucoDetector(get_dictionary(DICTIONARY), cv2.aruco.DetectorParameters())
    n_raw, n_lab = raw_detect(raw, images), label_path(images)  # warm-up + sanity
    t_dec = best_time(lambda: decode_all(jpegs), cfg.repeats)
    t_raw, t_lab = [], []
    for _ in range(cfg.repeats):  # interleaved so drift hits both alike
        t_raw.append(best_time(lambda: raw_detect(raw, images), 1))
        t_lab.append(best_time(lambda: label_path(images), 1))
    n = cfg.frames
    ratio = min(t_raw) / min(t_lab)
    detector = MarkerDetector(DICTIONARY, MARKER_ID)
    cached = [detector.detect_all(img) for img in images]
    t_over = best_time(lambda: overhead_only(detector, cached, n), cfg.repeats)
    p1 = process_throughput(jpegs, 1, cfg.repeats)
    p2 = process_throughput(jpegs, 2, cfg.repeats)
    threads = f"{cv2.getNumThreads()} OpenCV threads"
    return [
        ("(a) JPEG decode", n / t_dec, threads),
        ("(b) raw detectMarkers", n / min(t_raw), f"{threads}; marker found in {n_raw}/{n}"),
        ("(c) label_frames (+PnP)", n / min(t_lab), f"found in {n_lab}/{n}; **(c)/(b) = {ratio:.3f}**"),
        (
            "(c') labelling minus detection",
            n / t_over,
            f"{1e6 * t_over / n:.1f} us/frame; (b)/((b)+this) = {min(t_raw) / (min(t_raw) + t_over):.3f}",
        ),
        ("(d) decode+detect, 1 process", p1, "1 OpenCV thread per process"),
        ("(d) decode+detect, 2 processes", p2, f"speed-up {p2 / p1:.2f}x over 1 process"),
    ]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=BenchConfig.frames)
    parser.add_argument("--repeats", type=int, default=BenchConfig.repeats)
    parser.add_argument("--quality", type=int, default=BenchConfig.quality)
    parser.add_argument("--seed", type=int, default=BenchConfig.seed)
    parser.add_argument("--bag", type=Path, default=None, help="Bag for (e)/(f); default: record one.")
    parser.add_argument("--bag-repeats", type=int, default=3)
    parser.add_argument("--out", type=Path, default=None, help="Also write the report here (markdown).")
    args = parser.parse_args(argv)
    cfg = BenchConfig(frames=args.frames, repeats=args.repeats, quality=args.quality, seed=args.seed)
    load0 = os.getloadavg()
    rows = run(cfg) + bag_rows(args.bag, args.bag_repeats)
    load1 = os.getloadavg()
    lines = [
        "# C3 labelling throughput (`python benchmarks/bench_label.py`)",
        "",
        f"{cfg.frames} synthetic JPEG frames 640x480, best of {cfg.repeats}; bag rows best of {args.bag_repeats}. "
        f"Machine: {os.cpu_count()} CPU(s), load average (1, 5, 15 min) {_load(load0)} at the start and "
        f"{_load(load1)} at the end (other agents share the cores).",
        "",
        "| stage | frames/s | note |",
        "|---|---:|---|",
        *[f"| {what} | {fps:.1f} | {note} |" for what, fps, note in rows],
    ]
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out is not None:
        args.out.write_text(text)
    return 0


def _load(avg: tuple[float, float, float]) -> str:
    return ", ".join(f"{x:.1f}" for x in avg)


if __name__ == "__main__":
    raise SystemExit(main())
