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
