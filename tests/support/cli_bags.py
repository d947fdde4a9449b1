"""Recordings for the CLI tests: broken copies of the simulated trial (``sim_bag``), and a marker video.

(A helper module, not a test: ``test_cli_label.py`` and ``test_cli_dataset.py`` import it.)
"""

from __future__ import annotations

import math
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer

from stability_nav.estimator.labels.aruco import render_marker_view
from stability_nav.io.bag_writer import TYPESTORE
from stability_nav.topics import DEFAULT_TOPICS

HUSKY_BAG = Path("rosbag") / "husky_outdoor_gps.bag"

#: ``tweak(topic, [(t_ns, msg), ...]) -> [(t_ns, msg), ...]`` edits one topic's messages.
Tweak = Callable[[str, list[tuple[int, Any]]], list[tuple[int, Any]]]


def rewrite_bag(src: Path, dst: Path, tweak: Tweak) -> Path:
    """Copy the bag folder ``src`` and its ``trial.json`` to ``dst``, each topic passed through ``tweak``."""
    topics: dict[str, tuple[str, list[tuple[int, Any]]]] = {}
    with AnyReader([src], default_typestore=TYPESTORE) as reader:
        for conn, t_ns, raw in reader.messages():
            msgtype, msgs = topics.setdefault(conn.topic, (conn.msgtype, []))
            msgs.append((t_ns, reader.deserialize(raw, conn.msgtype)))
    writer = Writer(dst, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    try:
        for topic, (msgtype, msgs) in topics.items():
            conn = writer.add_connection(topic, msgtype, typestore=TYPESTORE)
            for t_ns, msg in tweak(topic, msgs):
                writer.write(conn, t_ns, TYPESTORE.serialize_cdr(msg, msgtype))
    finally:
        writer.close()
    shutil.copy(src / "trial.json", dst / "trial.json")
    return dst


def nan_imu(topic: str, msgs: list) -> list:
    """One IMU sample with a NaN gyro."""
    if topic == DEFAULT_TOPICS.imu:
        msgs[10][1].angular_velocity.x = math.nan
    return msgs


def duplicate_imu(topic: str, msgs: list) -> list:
    """One IMU message twice (a duplicate stamp)."""
    return msgs[:11] + msgs[10:] if topic == DEFAULT_TOPICS.imu else msgs


def first_600ms(topic: str, msgs: list) -> list:
    """Only the first 0.6 s of every topic (shorter than one 1 s window)."""
    return [(t, m) for t, m in msgs if t < msgs[0][0] + 600_000_000]


def corrupt_bag(src: Path, dst: Path) -> Path:
    """A copy of the bag folder whose storage file is cut to its first 4 kB (an interrupted recording)."""
    shutil.copytree(src, dst)
    for f in dst.glob("*.mcap"):
        data = f.read_bytes()
        f.unlink()
        (dst / f"{dst.name}.mcap").write_bytes(data[:4096])
    meta = (dst / "metadata.yaml").read_text().replace(src.name, dst.name)
    (dst / "metadata.yaml").write_text(meta)
    return dst


def marker_video(path: Path, n_frames: int = 60, fps: float = 30.0, marker_id: int = 23) -> Path:
    """An MJPG .avi of a DICT_6X6_250 marker 3 m ahead, swaying left-right by up to 0.15 m (2 s at 30 fps)."""
    size = (320, 240)
    K = np.array([[200.0, 0, 160], [0, 200.0, 120], [0, 0, 1]])
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, size)
    for i in range(n_frames):
        x = 0.15 * math.sin(2 * math.pi * i / 20)
        grey = render_marker_view(
            "DICT_6X6_250",
            marker_id,
            K,
            np.array([math.pi, 0, 0]),
            np.array([x, 0.0, 3.0]),
            0.8,
            image_size=size,
        )
        writer.write(cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR))
    writer.release()
    return path
