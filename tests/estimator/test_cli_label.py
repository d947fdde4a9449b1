"""``stability-nav label`` end to end on a small simulated trial, a marker video and the real Husky bag."""

from __future__ import annotations

import csv
import json
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from stability_nav.app.cli import main
from stability_nav.errors import ConfigError
from stability_nav.estimator.labels.inputs import expand_inputs
from stability_nav.estimator.labels.tables import FRAME_COLUMNS, WINDOW_COLUMNS, label_outputs
from tests.support.cli_bags import (
    HUSKY_BAG,
    corrupt_bag,
    duplicate_imu,
    first_600ms,
    marker_video,
    nan_imu,
    rewrite_bag,
)


def read_csv(path: Path) -> tuple[list[str], dict[str, np.ndarray]]:
    """Header and columns of a CSV file: ``*_ns`` exact int64, ``skip_reason`` text, the rest float64."""
    with path.open() as fh:
        rows = list(csv.DictReader(fh))
    header = list(rows[0].keys())
    cols = {k: np.array([r[k] for r in rows]) for k in header}
    types = {k: str if k == "skip_reason" else np.int64 if k.endswith("_ns") else np.float64 for k in header}
    return header, {k: v.astype(types[k]) for k, v in cols.items()}


def run(args: list[str], capsys) -> tuple[int, str, str]:
    rc = main([str(a) for a in args])
    captured = capsys.readouterr()
    return rc, captured.out, captured.err


def test_label_writes_frame_and_window_tables(sim_bag, tmp_path, capsys):
    out = tmp_path / "labels.csv"
    rc, stdout, err = run(["label", sim_bag, "--out", out], capsys)
    assert rc == 0, err
    assert "scaled by distance from odom" in stdout and "IMU windows" in stdout and err == ""
    header, frames = read_csv(out)
    assert header == list(FRAME_COLUMNS)
    scale = frames["scale"][np.isfinite(frames["scale"])]
    assert scale.size > 100 and (scale > 0).all() and (scale <= 1).all() and scale.max() == 1.0
    assert set(np.unique(frames["detected"])) <= {0.0, 1.0}
    header_w, windows = read_csv(tmp_path / "labels.windows.csv")
    assert header_w == list(WINDOW_COLUMNS)
    n_imu = json.loads((sim_bag / "trial.json").read_text())["summary"]["n_imu"]
    assert len(windows["c3"]) == (n_imu - 200) // 100 + 1  # 200-sample windows every 100 samples
    np.testing.assert_allclose(windows["t_end"] - windows["t_start"], 0.995, atol=1e-6)
    labelled = windows["labelled"] == 1
    assert labelled.any() and np.nanmax(windows["c3"]) > 0 and np.isfinite(windows["c3"][labelled]).all()
    assert np.isnan(windows["c3"][~labelled]).all()
    for lo, hi, c3 in zip(
        windows["t_start_ns"][labelled], windows["t_end_ns"][labelled], windows["c3"][labelled], strict=True
    ):
        inside = (frames["t_ns"] >= lo) & (frames["t_ns"] <= hi)  # both ends inclusive
        assert np.nansum(frames["cc_scaled"][inside]) == pytest.approx(c3, rel=1e-9, abs=1e-9)


def test_detecting_while_the_streams_are_read_changes_no_byte(sim_bag, tmp_path, capsys, monkeypatch):
    """label_one detects a bag's frames on a thread while it reads the IMU/odometry/GPS; without that head start
    (the detection after the read, as for videos) the CSVs are the same, byte for byte."""
    from stability_nav.estimator.labels import tables

    calls = []
    real = tables._detect_early
    monkeypatch.setattr(tables, "_detect_early", lambda *a: calls.append(1) or real(*a))
    assert run(["label", sim_bag, "--out", tmp_path / "early.csv"], capsys)[0] == 0
    assert calls == [1]
    monkeypatch.setattr(tables, "_detect_early", lambda *a: None)  # what a failed head start falls back to
    assert run(["label", sim_bag, "--out", tmp_path / "late.csv"], capsys)[0] == 0
    for name in ("{}.csv", "{}.windows.csv"):
        early, late = (tmp_path / name.format(k) for k in ("early", "late"))
        assert early.read_bytes() == late.read_bytes()


def test_low_coverage_windows_are_reported_not_scored(sim_bag, tmp_path, capsys):
    rc, stdout, err = run(["label", sim_bag, "--out", tmp_path / "strict.csv", "--coverage-min", "1.0"], capsys)
    assert rc == 0, err
    _, windows = read_csv(tmp_path / "strict.windows.csv")
    skipped = windows["labelled"] == 0
    assert skipped.any() and np.isnan(windows["c3"][skipped]).all()
    assert all(r.startswith("coverage") for r in windows["skip_reason"][skipped])
    assert f"{int(skipped.sum())} skipped ({int(skipped.sum())} coverage below --coverage-min)" in stdout


def test_several_inputs_go_to_one_folder_in_parallel(sim_bag, tmp_path, capsys):
    trials = tmp_path / "trials"
    shutil.copytree(sim_bag, trials / sim_bag.name)
    shutil.copytree(sim_bag, trials / "second_run")
    rc, stdout, err = run(["label", trials, "--out", tmp_path / "labels", "--jobs", "2"], capsys)
    assert rc == 0, err
    assert sorted(p.name for p in (tmp_path / "labels").iterdir()) == sorted(
        [f"{sim_bag.name}.csv", f"{sim_bag.name}.windows.csv", "second_run.csv", "second_run.windows.csv"]
    )
    a, b = (
        (tmp_path / "labels" / f"{sim_bag.name}.csv").read_text(),
        (tmp_path / "labels" / "second_run.csv").read_text(),
    )
    assert a == b and "labelled 2 of 2" in stdout


def test_a_bad_input_among_several_is_skipped_and_reported(sim_bag, tmp_path, capsys):
    bad = corrupt_bag(sim_bag, tmp_path / "broken")
    rc, stdout, err = run(["label", sim_bag, bad, "--out", tmp_path / "out"], capsys)
    assert rc == 0, err
    assert f"skipped {bad}: " in stdout and "not a readable ROS bag" in stdout
    assert (tmp_path / "out" / f"{sim_bag.name}.csv").is_file()
    assert not (tmp_path / "out" / "broken.csv").exists()
    assert "labelled 1 of 2" in stdout


def test_strict_turns_a_skip_into_an_error(sim_bag, tmp_path, capsys):
    bad = corrupt_bag(sim_bag, tmp_path / "broken")
    rc, _, err = run(["label", sim_bag, bad, "--out", tmp_path / "out", "--strict"], capsys)
    assert rc == 2 and err.startswith("ERROR: ") and "not a readable ROS bag" in err


def test_video_without_pose_source_is_unscaled_and_says_so(tmp_path, capsys):
    video = marker_video(tmp_path / "marker.avi")
    out = tmp_path / "video.csv"
    rc, stdout, err = run(["label", video, "--out", out, "--marker-id", "23"], capsys)
    assert rc == 0, err
    assert "not distance-scaled" in stdout and "note:" in stdout and "frame-time windows" in stdout
    _, frames = read_csv(out)
    assert (frames["scale"] == 1.0).all() and (frames["detected"] == 1).all()
    assert np.nanmax(frames["cc"]) >= 1  # the marker sways, so circles are crossed
    _, windows = read_csv(tmp_path / "video.windows.csv")
    # 60 frames at 30 fps span 1.967 s: 200-sample windows on a 200 Hz clock start at 0 and 0.5 s.
    np.testing.assert_allclose(windows["t_start"], [0.0, 0.5], atol=1e-6)
    assert (windows["labelled"] == 1).all()


def test_video_with_a_pose_source_is_scaled_by_pnp_on_the_bag_clock(sim_bag, tmp_path, capsys):
    """The bag gives IMU windows and camera intrinsics; the 2 s video covers only the first windows."""
    video = marker_video(tmp_path / "marker.avi")
    args = ["label", video, "--pose-source", sim_bag, "--marker-id", "23", "--marker-size", "0.8"]
    rc, stdout, err = run([*args, "--out", tmp_path / "v.csv"], capsys)
    assert rc == 0, err
    assert "scaled by distance from pnp" in stdout and "assuming its first frame" in stdout
    _, frames = read_csv(tmp_path / "v.csv")
    assert (frames["scale"] > 0).all() and frames["scale"].max() == 1.0
    _, windows = read_csv(tmp_path / "v.windows.csv")
    assert windows["labelled"][0] == 1 and windows["skip_reason"][-1] == "no camera frames in window"


def test_output_naming_rules(tmp_path):
    one = [tmp_path / "a_1.5_r000"]
    assert label_outputs(one, tmp_path / "l.csv") == [(tmp_path / "l.csv", tmp_path / "l.windows.csv")]
    assert label_outputs(one, tmp_path / "o") == [
        (tmp_path / "o" / "a_1.5_r000.csv", tmp_path / "o" / "a_1.5_r000.windows.csv")
    ]
    with pytest.raises(ConfigError, match="names one CSV file"):
        label_outputs(one * 2 + [tmp_path / "b"], tmp_path / "l.csv")
    with pytest.raises(ConfigError, match="share the output name"):
        label_outputs([tmp_path / "x" / "v.avi", tmp_path / "y" / "v.mp4"], tmp_path / "o")


def test_folder_of_trials_expands_to_them(sim_bag, tmp_path):
    assert expand_inputs([sim_bag.parent]) == [sim_bag]
    assert expand_inputs([sim_bag, sim_bag.parent]) == [sim_bag]
    (tmp_path / "empty").mkdir()
    with pytest.raises(Exception, match="holds no recording"):
        expand_inputs([tmp_path / "empty"])


def _garbage_video(tmp: Path) -> Path:
    path = tmp / "garbage.avi"
    path.write_bytes(b"\x00not a video" * 200)
    return path


#: Case -> (builder of the label arguments before --out, fragment the one error line must hold).
BAD_INPUTS: dict[str, tuple[Callable[[Path, Path], list], str]] = {
    "missing_topic": (
        lambda b, t: [b, "--imu-topic", "/nope"],
        "'/nope' is not in the bag, which has sensor_msgs/msg/Imu topic(s) '/imu/data'",
    ),
    "marker_never_seen": (
        lambda b, t: [b, "--marker-id", "7"],
        "Marker id 7 of 'DICT_6X6_250' was never detected",
    ),
    "nan_samples": (lambda b, t: [rewrite_bag(b, t / "nan", nan_imu)], "samples with NaN/inf in 'gyro'"),
    "duplicate_stamps": (lambda b, t: [rewrite_bag(b, t / "dup", duplicate_imu)], "1 duplicates"),
    "too_short": (lambda b, t: [rewrite_bag(b, t / "short", first_600ms)], "too short for one window"),
    "corrupt_bag": (lambda b, t: [corrupt_bag(b, t / "corrupt")], "not a readable ROS bag"),
    "corrupt_video": (lambda b, t: [_garbage_video(t)], "cannot be opened as a video"),
    "unknown_dictionary": (
        lambda b, t: [b, "--dictionary", "DICT_9X9"],
        "Unknown ArUco dictionary 'DICT_9X9'",
    ),
    "missing_input": (lambda b, t: [t / "nothing_here"], "does not exist"),
    "bad_mounting": (lambda b, t: [b, "--imu-to-body", "x,q,z"], "IMU axis mapping 'x,q,z' is malformed"),
}


@pytest.mark.parametrize("case", list(BAD_INPUTS))
def test_bad_input_is_one_error_line_and_no_file(case, sim_bag, tmp_path, capsys):
    build, fragment = BAD_INPUTS[case]
    out = tmp_path / "labels.csv"
    rc, _, err = run(["label", *build(sim_bag, tmp_path), "--out", out], capsys)
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1 and lines[0].startswith("ERROR: "), err
    assert fragment in lines[0]
    assert not out.exists() and not (tmp_path / "labels.windows.csv").exists()
    assert not list(tmp_path.glob(".labels*"))  # no temporary file left behind


def test_existing_output_needs_overwrite(sim_bag, tmp_path, capsys):
    out = tmp_path / "labels.csv"
    out.write_text("keep me")
    rc, _, err = run(["label", sim_bag, "--out", out], capsys)
    assert rc == 2 and err.startswith("ERROR: --out would replace 1 earlier result") and "--overwrite" in err
    assert out.read_text() == "keep me"
    assert run(["label", sim_bag, "--out", out, "--overwrite"], capsys)[0] == 0
    assert out.read_text().startswith("t,t_ns,")


def test_husky_bag_has_no_image_topic_and_the_error_lists_its_topics(testdata, tmp_path, capsys):
    out = tmp_path / "husky.csv"
    rc, _, err = run(["label", testdata / HUSKY_BAG, "--out", out], capsys)
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1 and lines[0].startswith("ERROR: ")
    for topic in ("/imu/data", "/husky_velocity_controller/odom", "/fix"):
        assert f"'{topic}'" in lines[0]
    assert "--image-topic" in lines[0] and not out.exists()
