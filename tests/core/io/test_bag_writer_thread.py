"""BagSink writes on a writer thread: the same bag bytes as writing in line, and writer errors surface."""

from __future__ import annotations

import hashlib

import pytest

from stability_nav.envs.trial import TrialConfig, run_trial
from stability_nav.io.bag_writer import BagSink
from stability_nav.marker import MarkerSpec
from stability_nav.terrain import TERRAIN_CLASSES


def _digest(folder) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())}


def test_threaded_bag_is_byte_identical_to_inline(tmp_path):
    cfg = TrialConfig(terrain=TERRAIN_CLASSES["dirt"], marker=MarkerSpec(distance_m=3.0), render=False)
    for name, threaded in (("thread", True), ("inline", False)):
        sink = BagSink(tmp_path / name / "trial", threaded=threaded)
        run_trial(cfg, sink)
        sink.close()
    assert _digest(tmp_path / "thread" / "trial") == _digest(tmp_path / "inline" / "trial")


def test_a_writer_thread_error_is_raised_in_the_caller(tmp_path):
    sink = BagSink(tmp_path / "trial")
    sink.gps(1, 0.0, 0.0, 0.0, [1.0, 2.0])  # a covariance of 2 values cannot be serialised as float64[9]
    with pytest.raises(Exception):  # noqa: B017 - whatever the serialiser raises, the caller sees it
        sink.close()


class _JpegOnly:
    """Forwards to a BagSink but has no ``image_rgb``: the simulator encodes the JPEG in its own thread."""

    def __init__(self, sink: BagSink) -> None:
        self.imu, self.gps, self.odom, self.image = sink.imu, sink.gps, sink.odom, sink.image


def test_frames_encoded_on_the_writer_thread_give_the_same_bag(tmp_path):
    from stability_nav.envs.world import CameraSpec

    cam = CameraSpec(width=160, height=120)
    cfg = TrialConfig(
        terrain=TERRAIN_CLASSES["dirt"], marker=MarkerSpec(distance_m=3.2), camera=cam, idle_s=0.2, stop_s=0.2
    )
    for name in ("writer_thread", "sim_thread"):
        sink = BagSink(tmp_path / name / "trial")
        run_trial(cfg, sink if name == "writer_thread" else _JpegOnly(sink))
        sink.close()
    assert hasattr(BagSink, "image_rgb") and not hasattr(_JpegOnly, "image_rgb")
    assert _digest(tmp_path / "writer_thread" / "trial") == _digest(tmp_path / "sim_thread" / "trial")
    from stability_nav.io.bag import read_bag

    rec = read_bag(tmp_path / "writer_thread" / "trial")
    assert rec.images is not None and len(rec.images) > 30  # frames were recorded (60 Hz over > 0.5 s)
