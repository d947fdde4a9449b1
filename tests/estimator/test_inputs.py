"""Tests of stability_nav.estimator.labels.inputs: which recordings a path stands for."""

from __future__ import annotations

from pathlib import Path

import pytest

from stability_nav.errors import RecordingError
from stability_nav.estimator.labels.inputs import expand_inputs, expand_one


def _bag(folder: Path) -> Path:
    folder.mkdir(parents=True)
    (folder / "metadata.yaml").write_text("rosbag2_bagfile_information: {}\n")
    (folder / "data_0.mcap").write_bytes(b"")
    return folder


def test_folders_are_searched_at_any_depth(tmp_path):
    """A folder of `simulate` output folders is a folder of bags; bag folders are not searched inside."""
    a = _bag(tmp_path / "runs" / "grid_a" / "dirt_1.0_r000")
    b = _bag(tmp_path / "runs" / "grid_a" / "grass_1.0_r000")
    c = _bag(tmp_path / "runs" / "grid_b" / "deeper" / "pavement_0.5_r000")
    video = tmp_path / "runs" / "grid_b" / "cam.avi"
    video.write_bytes(b"")
    csv_run = tmp_path / "runs" / "husky" / "run1"
    csv_run.mkdir(parents=True)
    (csv_run / "imu_01.csv").write_text("t\n")
    (tmp_path / "runs" / ".hidden").mkdir()
    _bag(tmp_path / "runs" / ".hidden" / "skipped_bag")
    (tmp_path / "runs" / "notes.txt").write_text("not a recording")
    assert expand_one(tmp_path / "runs") == [a, b, video, c, csv_run]
    assert expand_inputs([tmp_path / "runs" / "grid_a", a]) == [a, b]  # each once, in order
    assert expand_one(a) == [a]


def test_folder_without_recordings_is_an_error(tmp_path):
    (tmp_path / "empty" / "sub").mkdir(parents=True)
    with pytest.raises(RecordingError, match="holds no recording .* at any depth"):
        expand_one(tmp_path / "empty")
    with pytest.raises(RecordingError, match="does not exist"):
        expand_one(tmp_path / "missing")
