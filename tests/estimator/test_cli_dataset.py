"""``stability-nav dataset`` and ``dataset-stats`` end to end on a small simulated trial and the Husky bag."""

from __future__ import annotations

import contextlib
import csv
import io
import json
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from stability_nav.app.cli import main
from stability_nav.estimator.labels.dataset import load_dataset
from stability_nav.estimator.labels.stats import TABLE1_COLUMNS
from tests.support.cli_bags import HUSKY_BAG, corrupt_bag, first_600ms, nan_imu, rewrite_bag

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def built(sim_bag, tmp_path_factory) -> tuple[Path, str]:
    """The dataset of the trial's folder (expanded to the trial) and the command's printed report."""
    out = tmp_path_factory.mktemp("dataset") / "dataset.npz"
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        assert main(["dataset", str(sim_bag.parent), "--out", str(out)]) == 0
    return out, printed.getvalue()


def run(args: list, capsys) -> tuple[int, str, str]:
    rc = main([str(a) for a in args])
    captured = capsys.readouterr()
    return rc, captured.out, captured.err


def test_dataset_npz_loads_with_normalised_labels(sim_bag, built):
    out, stdout = built
    data = load_dataset(out)
    assert data.X.shape[1:] == (8, 200) and data.X.dtype == np.float32 and len(data) >= 1
    assert np.isfinite(data.y).all() and data.y.min() >= 0 and data.y.max() == pytest.approx(1.0)
    assert set(data.terrain) == {"dirt_rocks"} and set(data.speed) == {1.5}
    assert data.c3_max == pytest.approx(float(data.c3.max()))
    assert data.metadata["velocity_source"] == "gps" and data.metadata["config"]["balance"] is True
    assert [b["run_id"] for b in data.metadata["build"]] == [sim_bag.name]
    # The build report: one table row per recording with every drop rule, then the balance and a total.
    for column in (
        "windows",
        "imu_gap",
        "no_velocity",
        "boot",
        "stationary",
        "alignment",
        "unlabeled",
        "kept",
    ):
        assert column in stdout
    assert sim_bag.name in stdout and "dirt_rocks_1.5:" in stdout and f"wrote {len(data)} windows" in stdout
    assert sorted(p.name for p in out.parent.iterdir()) == ["dataset.npz"]  # no temporary file left


def test_dataset_c3_equals_the_label_windows(sim_bag, tmp_path, capsys):
    """The dataset's windows are ``label``'s IMU windows; their raw C3 agree exactly."""
    assert run(["dataset", sim_bag, "--out", tmp_path / "ds.npz"], capsys)[0] == 0
    assert run(["label", sim_bag, "--out", tmp_path / "l.csv"], capsys)[0] == 0
    with (tmp_path / "l.windows.csv").open() as fh:
        by_start = {int(r["t_start_ns"]): float(r["c3"]) for r in csv.DictReader(fh)}
    data = load_dataset(tmp_path / "ds.npz")
    np.testing.assert_allclose(data.c3, [by_start[int(t)] for t in data.t_start_ns], rtol=1e-9, atol=1e-9)


def _copy_trial(sim_bag: Path, dst: Path, **meta_changes) -> Path:
    shutil.copytree(sim_bag, dst)
    meta = json.loads((dst / "trial.json").read_text())
    (dst / "trial.json").write_text(json.dumps({**meta, "trial_id": dst.name, **meta_changes}))
    return dst


def test_several_trials_in_parallel_and_balanced(sim_bag, tmp_path, capsys):
    """Two runs at 1.5 m/s and one at 1.0 m/s of the same recording: balancing halves the 1.5 m/s frames."""
    trials = tmp_path / "trials"
    shutil.copytree(sim_bag, trials / sim_bag.name)
    _copy_trial(sim_bag, trials / "dirt_rocks_1.5_r001")
    _copy_trial(sim_bag, trials / "dirt_rocks_1.0_r000", speed_mps=1.0)
    rc, stdout, err = run(
        ["dataset", trials, "--out", tmp_path / "ds.npz", "--jobs", "2", "--seed", "3"], capsys
    )
    assert rc == 0, err
    data = load_dataset(tmp_path / "ds.npz")
    assert len(set(data.run_id)) == 3 and len(data.metadata["build"]) == 3
    n = int((data.speed == 1.0).sum())
    assert n >= 1 and (data.speed == 1.5).sum() == n
    assert f"dirt_rocks_1.5: {2 * n} -> {n}" in stdout and f"dirt_rocks_1: {n} -> {n}" in stdout
    assert data.metadata["balance"] == {"dirt_rocks_1": [n, n], "dirt_rocks_1.5": [2 * n, n]}


def test_a_bad_recording_among_several_is_skipped(sim_bag, tmp_path, capsys):
    bad = corrupt_bag(sim_bag, tmp_path / "broken")
    rc, stdout, err = run(["dataset", sim_bag, bad, "--out", tmp_path / "ds.npz", "--no-balance"], capsys)
    assert rc == 0, err
    assert f"skipped {bad}: " in stdout and "from 1 of 2 recording(s)" in stdout
    data = load_dataset(tmp_path / "ds.npz")
    assert data.metadata["skipped"][0]["source"] == str(bad) and data.metadata["balance"] is None


def test_stats_print_table1_and_write_the_figure(built, tmp_path, capsys):
    path, _ = built
    rc, stdout, err = run(["dataset-stats", path], capsys)
    assert rc == 0, err
    header = stdout.splitlines()[0].split()
    assert header[0] == TABLE1_COLUMNS[0] and "Std" in header and "median" in header
    row = next(line for line in stdout.splitlines() if line.startswith("dirt_rocks_1.5"))
    data = load_dataset(path)
    assert int(row.split()[1]) == len(data)
    assert float(row.split()[-1]) == pytest.approx(data.y.max(), abs=1e-6)
    figure = path.with_name("dataset_gt.png")
    assert figure.read_bytes()[:8] == PNG_MAGIC


def test_stats_refuse_to_replace_a_figure_without_overwrite(built, tmp_path, capsys):
    path, _ = built
    figure = tmp_path / "gt.png"
    figure.write_bytes(b"a user's figure")
    rc, _, err = run(["dataset-stats", path, "--figure", figure], capsys)
    assert rc == 2 and "--overwrite" in err and figure.read_bytes() == b"a user's figure"
    rc, _, err = run(["dataset-stats", path, "--figure", figure, "--overwrite"], capsys)
    assert rc == 0, err
    assert figure.read_bytes()[:8] == PNG_MAGIC


def test_stats_markdown_and_figure_path(built, tmp_path, capsys):
    path, _ = built
    figure = tmp_path / "figs" / "gt.png"
    rc, stdout, err = run(["dataset-stats", path, "--markdown", "--figure", figure], capsys)
    assert rc == 0, err
    assert stdout.startswith("| " + " | ".join(TABLE1_COLUMNS) + " |")
    assert "| dirt_rocks_1.5 |" in stdout and figure.read_bytes()[:8] == PNG_MAGIC


def _garbage_npz(tmp: Path) -> Path:
    path = tmp / "broken.npz"
    path.write_bytes(b"PK\x03\x04 definitely not a zip archive")
    return path


#: Case -> (builder of the dataset arguments before --out, fragment the one error line must hold).
BAD_INPUTS: dict[str, tuple[Callable[[Path, Path], list], str]] = {
    "missing_image_topic": (
        lambda b, t: [b, "--image-topic", "/nope"],
        "'/nope' is not in the bag, which has",
    ),
    "marker_never_seen": (
        lambda b, t: [b, "--marker-id", "7"],
        "Marker id 7 of 'DICT_6X6_250' was never detected",
    ),
    "nan_samples": (lambda b, t: [rewrite_bag(b, t / "nan", nan_imu)], "samples with NaN/inf in 'gyro'"),
    "too_short": (lambda b, t: [rewrite_bag(b, t / "short", first_600ms)], "fewer than one window of 200"),
    "corrupt_bag": (lambda b, t: [corrupt_bag(b, t / "corrupt")], "not a readable ROS bag"),
    "velocity_source": (
        lambda b, t: [b, "--velocity-source", "lidar"],
        "--velocity-source 'lidar' is not known",
    ),
    "empty_folder": (lambda b, t: [t], "holds no recording"),
}


@pytest.mark.parametrize("case", list(BAD_INPUTS))
def test_bad_input_is_one_error_line_and_no_file(case, sim_bag, tmp_path, capsys):
    build, fragment = BAD_INPUTS[case]
    args = build(sim_bag, tmp_path)
    out = tmp_path / "out" / "ds.npz"
    rc, _, err = run(["dataset", *args, "--out", out], capsys)
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1 and lines[0].startswith("ERROR: "), err
    assert fragment in lines[0]
    assert not out.exists() and not (out.parent.exists() and list(out.parent.iterdir()))


def test_husky_bag_at_30hz_needs_resample(testdata, tmp_path, capsys):
    out = tmp_path / "husky.npz"
    rc, _, err = run(["dataset", testdata / HUSKY_BAG, "--out", out], capsys)
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1 and lines[0].startswith("ERROR: ")
    assert "runs at 30.0" in lines[0] and "expected 200 Hz" in lines[0] and "--resample" in lines[0]
    assert not out.exists()


@pytest.mark.parametrize(
    "make, fragment",
    [(lambda t: t / "missing.npz", "does not exist"), (_garbage_npz, "is corrupt or not an .npz")],
)
def test_stats_of_a_bad_file_is_one_error_line(make, fragment, tmp_path, capsys):
    path = make(tmp_path)
    rc, _, err = run(["dataset-stats", path], capsys)
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1 and lines[0].startswith("ERROR: ") and fragment in lines[0]
    assert not list(tmp_path.glob("*.png"))


def test_stats_unknown_test_terrain(built, capsys):
    rc, _, err = run(["dataset-stats", built[0], "--test-terrain", "ice", "--overwrite"], capsys)
    assert rc == 2 and "--test-terrain 'ice' is not in the dataset; terrains present: dirt_rocks" in err
